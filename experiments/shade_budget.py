"""How far deferred shading is from the path-traced frame, and why.

    .venv/bin/ssfx render lights --out experiments/out/lights_budget --res 192x144 \\
        --spp 512 --passes 4 --refs beauty,direct --shadow-size 512
    .venv/bin/python -m experiments.shade_budget \\
        experiments/out/lights_budget/lights/frame_0000

On a frame lit by delta lights only (no environment), `ssfx.shade` with the
frame's shadow maps is compared with the path-traced beauty, then with one
stage at a time replaced by its ground truth:

- *shadows*: the shadow maps' visibility replaced by the ray-traced
  visibility of `ref_direct.exr` (`visible_<k>`);
- *shading*: `ssfx.shade` replaced by Mitsuba's own direct light
  (`ref_direct.exr`), which isolates the BRDF and light model;
- what is left is light the pass does not model: interreflections (indirect
  light) and the beauty's Monte Carlo noise, whose share is the noise floor
  `mean(stderr^2)` (the expected MSE of a perfect prediction).

Prints the table and writes `shade_budget.json` next to the frame's folder
(`--out` to choose). MSE over every pixel and channel, linear radiance.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ssfx import frames, shade as S


def budget(folder: str | Path, *, bias: float = 1.5, pcf_radius: float = 1.0) -> dict:
    """The stage-by-stage errors of `folder` (see the module docstring)."""
    frame = frames.read_frame(folder)
    gb, cam = frame.gbuffer, frame.camera
    emitters = frame.emitters()
    lights = S.Lights.from_emitters(emitters)
    mats = S.Materials.from_records(frame.materials())
    index = S.light_index(emitters)
    direct = frame.direct()
    beauty = frame.image("beauty")[..., :3]
    stderr = frame.image("beauty", layer=frames.STDERR_LAYER)[..., :3]
    params = S.ShadowParams(bias=bias, pcf_radius=pcf_radius)
    by_light = S.group_shadow_maps(frame.shadow_maps(), index)
    mapped = {i: S.shadow_visibility(gb, m, params) for i, m in by_light.items()}
    traced = {i: jnp.asarray(direct[f"visible_{k}"]) for k, i in index.items()}

    def mse(x):
        return float(np.mean((np.asarray(x) - beauty) ** 2))

    full = mse(S.shade(gb, cam, lights, mats, visibility=mapped))
    shadows = mse(S.shade(gb, cam, lights, mats, visibility=traced))
    mitsuba = mse(direct[""])
    floor = float(np.mean(stderr**2))
    return {
        "frame": str(folder),
        "shadow_params": {"bias": bias, "pcf_radius": pcf_radius},
        "mse": {
            "ssfx.shade, shadow maps": full,
            "ssfx.shade, ray-traced visibility": shadows,
            "Mitsuba direct light": mitsuba,
            "noise floor (mean stderr^2)": floor,
        },
        "share": {
            "shadow maps": (full - shadows) / full,
            "BRDF and light model": (shadows - mitsuba) / full,
            "indirect light (not modelled)": (mitsuba - floor) / full,
            "reference noise": floor / full,
        },
        "energy": {
            "beauty mean": float(beauty.mean()),
            "direct mean": float(direct[""].mean()),
        },
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m experiments.shade_budget")
    parser.add_argument(
        "frame", type=Path, help="a frame folder with beauty and direct refs"
    )
    parser.add_argument("--bias", type=float, default=1.5, help="shadow bias, texels")
    parser.add_argument(
        "--pcf-radius", type=float, default=1.0, help="PCF radius, texels"
    )
    parser.add_argument(
        "--out", type=Path, help="JSON path (default: beside the frame)"
    )
    args = parser.parse_args(argv)
    result = budget(args.frame, bias=args.bias, pcf_radius=args.pcf_radius)
    for name, value in result["mse"].items():
        print(f"{name:40s} MSE {value:.3g}")
    for name, value in result["share"].items():
        print(f"{name:40s} share {100 * value:5.1f}%")
    out = args.out or args.frame.parent.parent / "shade_budget.json"
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
