"""Regenerate the depth-of-field figures of docs/dof.md.

    .venv/bin/python docs/figures/make_dof_figures.py [--taps-only]

Runs `experiments/dof_study.py` at 128x96, 512 spp (about a minute on two
cores: ten Mitsuba renders and the effect at nine lenses) and writes
`dof_error_vs_lens.png`, `dof_error_maps.png` and `dof_study.json` here; then
`dof_taps.png` (`taps_figure`: the bounded-tap spiral and its error against
the committed thin-lens reference as the tap count grows; no Mitsuba needed,
and all that `--taps-only` runs).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from experiments.dof_study import main  # noqa: E402

TAP_COUNTS = (8, 16, 32, 48, 64, 128)


def taps_figure(out: Path = HERE) -> dict:
    """`dof_taps.png`: left, the 48-tap spiral at the radius 8.5 px (the
    default `max_radius_px` 8 plus half the default rim), with the centre
    pixel's disk; right, MAE and bias^2 against the committed 64x48, 4096-spp
    thin-lens reference vs the tap count, with the exact dense gather, the
    pinhole input and the reference's own noise. Returns the numbers plotted
    (also written to `dof_taps.json`)."""
    import matplotlib

    matplotlib.use("Agg")
    import jax
    import matplotlib.pyplot as plt

    import ssfx.testing
    from data_gen.dof import read_dof_settings
    from ssfx.dof import CENTRE_RADIUS_PX, SPIRAL_TAPS, DoFConfig, DoFParams, dof
    from ssfx.dof._dof import _spiral

    frame = ssfx.testing.load_frame(
        ROOT / "tests" / "references" / "dof_depth_range" / "frame_0000"
    )
    beauty = frame.color("beauty")
    layers = frame.layers("dof")
    target, stderr = layers[""][..., :3], layers["stderr"][..., :3]
    lens = DoFParams(**read_dof_settings(frame.reference_path("dof")))
    noise = float((stderr**2).mean())

    def score(img):
        d = np.asarray(img) - target
        return float(np.abs(d).mean()), float((d**2).mean() - noise)

    def run(config):
        f = jax.jit(lambda g, m, c, p: dof(g, m, c, p, config=config))
        return score(f(frame.gbuffer, frame.camera, beauty, lens))

    result = {
        "frame": "tests/references/dof_depth_range/frame_0000",
        "lens": {"aperture_radius": 0.025, "focus_distance": 3.0},
        "noise_mae": float(np.sqrt(2 / np.pi) * stderr.mean()),
        "noise_mse": noise,
        "pinhole": score(beauty),
        "exact": run(DoFConfig(taps=None)),
        "exact_mip2": run(DoFConfig(taps=None, downsample=2)),
        "taps": {n: run(DoFConfig(taps=n)) for n in TAP_COUNTS},
        "taps_mip2": {n: run(DoFConfig(taps=n, downsample=2)) for n in TAP_COUNTS},
    }
    (out / "dof_taps.json").write_text(json.dumps(result, indent=2) + "\n")

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    cos, sin, u, _ = _spiral(SPIRAL_TAPS)
    radius = 8.5
    r = np.sqrt(CENTRE_RADIUS_PX**2 + (radius**2 - CENTRE_RADIUS_PX**2) * u)
    ax = axes[0]
    ax.scatter(r * cos, r * sin, s=14, c=np.arange(len(r)), cmap="viridis")
    ax.scatter([0], [0], s=30, c="k", marker="s")
    t = np.linspace(0, 2 * np.pi, 200)
    for rr, style in ((radius, "k-"), (CENTRE_RADIUS_PX, "r-")):
        ax.plot(rr * np.cos(t), rr * np.sin(t), style, lw=0.8)
    ax.set_aspect("equal")
    ax.set_title(f"{SPIRAL_TAPS} taps at R = {radius} px (square: the pixel)")
    ax.set_xlabel("dx (px)")
    ax.set_ylabel("dy (px)")
    for ax, k, label in ((axes[1], 0, "MAE"), (axes[2], 1, "MSE - noise")):
        ax.plot(
            TAP_COUNTS,
            [result["taps"][n][k] for n in TAP_COUNTS],
            "C0-o",
            label="spiral",
        )
        ax.plot(
            TAP_COUNTS,
            [result["taps_mip2"][n][k] for n in TAP_COUNTS],
            "C1-s",
            label="spiral, mip 2x",
        )
        ax.axhline(result["exact"][k], color="C2", ls="--", label="exact (361 taps)")
        ax.axhline(result["exact_mip2"][k], color="C3", ls=":", label="exact, mip 2x")
        if k == 0:
            ax.axhline(result["noise_mae"], color="0.5", ls="-.", label="ref. noise")
        ax.set_xscale("log", base=2)
        ax.set_xticks(TAP_COUNTS, [str(n) for n in TAP_COUNTS])
        ax.set_xlabel("taps per pixel")
        ax.set_title(f"{label} (pinhole {result['pinhole'][k]:.2g})", fontsize=10)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "dof_taps.png", dpi=110)
    plt.close(fig)
    return result


if __name__ == "__main__":
    if "--taps-only" not in sys.argv[1:]:
        main(["--out", str(HERE), "--res", "128x96", "--spp", "512"])
    taps_figure()
