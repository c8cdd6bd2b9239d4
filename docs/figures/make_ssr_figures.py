"""Draw the figures of docs/ssr.md into docs/figures/.

    .venv/bin/python docs/figures/make_ssr_figures.py [--frames DIR]

- `ssr_analytic.png`: the analytic mirror floor facing a striped wall
  (`ssfx.ssr.mirror_wall_scene`, 128x96): the colour buffer, SSR's radiance,
  the exact reflection and SSR's confidence.
- `ssr_study_mirror.png`, `ssr_study_ssr.png`: `experiments/ssr_study.py`'s
  panels for the built-in `mirror` and `ssr` scenes at 128x96 (rendered with
  `--refs beauty,ssr` at 64 spp into a temporary folder, or read from
  `--frames DIR/<scene>/frame_0000`), and their table printed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from experiments.ssr_study import markdown, study_frame  # noqa: E402
from ssfx.ssr import SSRParams, mirror_wall_scene, ssr  # noqa: E402


def _tonemap(x):
    x = np.maximum(np.asarray(x), 0.0)
    return np.clip(x ** (1 / 2.2), 0, 1)


def analytic() -> None:
    s = mirror_wall_scene(128, 96)
    out = jax.jit(ssr)(s.gbuffer, s.camera, s.color, SSRParams())
    panels = [
        ("colour buffer", _tonemap(s.color)),
        (
            "SSR radiance (floor)",
            _tonemap(np.where(s.floor[..., None], out.radiance, 0)),
        ),
        ("exact reflection", _tonemap(s.reflection)),
        ("SSR confidence (floor)", np.where(s.floor, out.confidence, 0)),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(12, 2.6))
    for ax, (title, img) in zip(axes, panels, strict=True):
        ax.imshow(img, interpolation="nearest", cmap="gray", vmin=0, vmax=1)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(HERE / "ssr_analytic.png", dpi=90, metadata={"Software": None})
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=Path)
    args = parser.parse_args(argv)
    analytic()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene in ("mirror", "ssr"):
            if args.frames is not None:
                folder = args.frames / scene / "frame_0000"
            else:
                import data_gen

                (folder,) = data_gen.render_scene(
                    scene, tmp, resolution=(128, 96), spp=64, frames=1,
                    progress=False, refs=("beauty", "ssr"),
                )  # fmt: skip
            rows += study_frame(Path(folder), HERE, scene)
    sys.stdout.write(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
