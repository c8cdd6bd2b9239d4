"""Depth of field study: error against Mitsuba's thin lens vs aperture and focus,
and where the error sits (depth discontinuities vs smooth regions).

    .venv/bin/python -m experiments.dof_study [--out DIR] [--res 128x96] [--spp 512]

Renders the `depth_range` scene once through the pinhole camera (G-buffer and
beauty) and once per lens of a small aperture x focus grid through Mitsuba's
`thinlens` (same spp, seed and pass structure as `data_gen`), runs
`ssfx.dof.dof` at each lens (default blend parameters; the 48-tap spiral,
`dof`, at full resolution and with the 2x mip, and the default exact dense
gather, `dof_exact`)
and writes `dof_study.json` plus the figures
`dof_error_vs_lens.png` and `dof_error_maps.png` to `--out`.

"Near a discontinuity" means within 3 px of a pixel whose 4-neighbour differs
in depth by more than 20% (or is sky): the silhouettes where a gather blur
has to guess what the lens sees around an object.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

APERTURES = (0.0125, 0.025, 0.05)
FOCUS = (1.5, 3.0, 6.0)


def _render(res, spp, seed=0, passes=4):
    import data_gen
    from data_gen.camera import make_sensor

    scene, sensor, frame = data_gen.load_frame("depth_range", 0, res)
    gbuffer, camera, _ = data_gen.render_gbuffer(scene, sensor)
    beauty, _ = data_gen.render_reference(
        scene, sensor, spp=spp, seed=seed, passes=passes
    )
    refs = {}
    for a in APERTURES:
        for f in FOCUS:
            thin = make_sensor(
                frame.camera,
                res,
                spp=spp,
                thin_lens={"aperture_radius": a, "focus_distance": f},
            )
            refs[(a, f)], _ = data_gen.render_reference(
                scene, thin, spp=spp, seed=seed, passes=passes, tag="dof"
            )
    return gbuffer, camera, beauty, refs


def _edges(view_z: np.ndarray, sky: np.ndarray, width: int = 3) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    z = np.where(sky, 1e9, view_z)
    edge = np.zeros_like(sky)
    for axis in (0, 1):
        a, b = (
            np.take(z, range(z.shape[axis] - 1), axis),
            np.take(z, range(1, z.shape[axis]), axis),
        )
        jump = np.abs(a - b) > 0.2 * np.minimum(a, b)
        sl = [slice(None)] * 2
        sl[axis] = slice(0, -1)
        edge[tuple(sl)] |= jump
        sl[axis] = slice(1, None)
        edge[tuple(sl)] |= jump
    return binary_dilation(edge, iterations=width)


def run(out: Path, res=(128, 96), spp=512) -> dict:
    import jax

    from ssfx.dof import SPIRAL_TAPS, DoFConfig, DoFParams, dof

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    gbuffer, camera, beauty, refs = _render(res, spp)
    t_render = time.perf_counter() - t0
    sky = np.asarray(gbuffer.sky)
    edges = _edges(np.asarray(gbuffer.view_z), sky)
    configs = {
        "dof": DoFConfig(taps=SPIRAL_TAPS),
        "dof_mip2": DoFConfig(downsample=2, taps=SPIRAL_TAPS),
        "dof_exact": DoFConfig(taps=None),
    }
    runs = {
        k: jax.jit(lambda g, m, c, p, cfg=cfg: dof(g, m, c, p, config=cfg))
        for k, cfg in configs.items()
    }
    rows = []
    maps = {}
    for (a, f), ref in refs.items():
        params = DoFParams(aperture_radius=a, focus_distance=f)
        row = {"aperture_radius": a, "focus_distance": f}
        images = {"pinhole": beauty}
        for name, run_one in runs.items():
            images[name] = np.asarray(run_one(gbuffer, camera, beauty, params))
        for name, img in images.items():
            err = np.abs(img - ref).mean(-1)
            row[name] = {
                "mae": float(err.mean()),
                "mae_edges": float(err[edges].mean()),
                "mae_smooth": float(err[~edges].mean()),
            }
            if (a, f) == (0.05, 3.0):
                maps[name] = err
        maps.setdefault("ref", refs[(0.05, 3.0)])
        rows.append(row)
    result = {
        "scene": "depth_range",
        "resolution": list(res),
        "spp": spp,
        "edge_fraction": float(edges.mean()),
        "render_s": round(t_render, 2),
        "rows": rows,
    }
    (out / "dof_study.json").write_text(json.dumps(result, indent=2) + "\n")
    _figures(out, result, beauty, maps, edges)
    return result


def _figures(out: Path, result: dict, beauty, maps: dict, edges) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ssfx.testing import tonemap

    rows = result["rows"]
    fig, axes = plt.subplots(1, len(FOCUS), figsize=(11, 3.2), sharey=True)
    for ax, f in zip(axes, FOCUS, strict=True):
        sel = [r for r in rows if r["focus_distance"] == f]
        a = [r["aperture_radius"] for r in sel]
        for name, style in (
            ("pinhole", "k--"),
            ("dof", "C0-o"),
            ("dof_mip2", "C1-s"),
            ("dof_exact", "C2-^"),
        ):
            ax.plot(a, [r[name]["mae"] for r in sel], style, label=name)
            if name != "pinhole":
                ax.plot(
                    a, [r[name]["mae_edges"] for r in sel], style[:2] + ":", alpha=0.6
                )
        ax.set_title(f"focus {f:g} m")
        ax.set_xlabel("aperture radius")
        ax.set_xscale("log")
    axes[0].set_ylabel("MAE vs thin lens (dotted: near edges)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "dof_error_vs_lens.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 5, figsize=(14, 2.6))
    vmax = float(np.percentile(maps["pinhole"], 99))
    panels = (
        ("pinhole input", np.clip(tonemap(beauty), 0, 1)),
        ("thin lens (A 0.05, F 3)", np.clip(tonemap(maps["ref"]), 0, 1)),
        ("|pinhole - thin lens|", maps["pinhole"]),
        ("|dof - thin lens|", maps["dof"]),
        ("depth edges (3 px)", edges.astype(float)),
    )
    for ax, (title, img) in zip(axes, panels, strict=True):
        if img.ndim == 3:
            ax.imshow(img)
        else:
            ax.imshow(img, cmap="magma", vmin=0, vmax=vmax if "|" in title else 1)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out / "dof_error_maps.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.dof_study")
    parser.add_argument("--out", type=Path, default=Path("out/dof_study"))
    parser.add_argument("--res", default="128x96")
    parser.add_argument("--spp", type=int, default=512)
    args = parser.parse_args(argv)
    w, h = (int(v) for v in args.res.lower().split("x"))
    result = run(args.out, (w, h), args.spp)
    print(
        f"{'A':>7} {'F':>5} | pinhole  dof    mip2   exact | "
        "edges: pinhole dof    exact"
    )
    for r in result["rows"]:
        print(
            f"{r['aperture_radius']:7.4f} {r['focus_distance']:5.1f} | "
            f"{r['pinhole']['mae']:.4f} {r['dof']['mae']:.4f} "
            f"{r['dof_mip2']['mae']:.4f} {r['dof_exact']['mae']:.4f} | "
            f"{r['pinhole']['mae_edges']:.4f} {r['dof']['mae_edges']:.4f} "
            f"{r['dof_exact']['mae_edges']:.4f}"
        )
    print(f"wrote {args.out}/dof_study.json and figures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
