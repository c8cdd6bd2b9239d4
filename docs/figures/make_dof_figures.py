"""Regenerate the depth-of-field figures of docs/dof.md.

    .venv/bin/python docs/figures/make_dof_figures.py

Runs `experiments/dof_study.py` at 128x96, 512 spp (about a minute on two
cores: ten Mitsuba renders and the effect at nine lenses) and writes
`dof_error_vs_lens.png`, `dof_error_maps.png` and `dof_study.json` here.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from experiments.dof_study import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(["--out", str(HERE), "--res", "128x96", "--spp", "512"]))
