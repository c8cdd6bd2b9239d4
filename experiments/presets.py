"""Fit the shipped presets (`ssfx.presets`) on a family dataset's train split.

    .venv/bin/python -m experiments.presets [--data out/demo/families]
        [--effects ssao,hbao,gtao,sao] [--max-steps 10] [--patience 2]
        [--out ssfx/presets] [--force]

For every AO effect (the family dataset holds AO references only), its fit
fields are fitted from the defaults with Levenberg-Marquardt on every sample
(frame x reference radius) of the dataset's `train` split, validated after
every step on `val` (early stopping with `--patience`, the best validation
loss kept), and scored on `test` (scenes never fitted or validated on) with
`ssfx.fit.evaluate`: MSE and FLIP at the defaults and fitted, with each
split's noise floor (the references' mean squared standard error over
surface pixels: what an exact effect would score). The check
references (`tests/references/crease` and `mirror`: hand-built scenes, not
family scenes) are scored the same way; `tests/test_presets.py` recomputes
that score from the committed files.

Each preset is written as `OUT/<effect>.json`, a params file with a
`"preset"` object (dataset path, seed, families, resolution, splits and
frame counts; the command, ssfx version and commit; the scores and the fit's
wall time). An existing preset is not replaced without `--force`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import ssfx
import ssfx.fit as F
from ssfx import _task, tasks
from ssfx.fit._report import fit_summary
from ssfx.frames import dataset_frames, read_manifest

AO_EFFECTS = tuple(n for n, t in tasks.TASKS.items() if "radius" in t.options)
ROOT = Path(__file__).resolve().parent.parent
#: Committed references the presets are checked on (every AO radius they hold).
CHECK_FRAMES = ("tests/references/crease", "tests/references/mirror")
METRICS = ("mse", "flip")


def _means(rows: dict[str, dict[str, float]]) -> dict[str, float]:
    return {m: float(np.mean([r[m] for r in rows.values()])) for m in METRICS}


def score(effect: str, params, samples) -> dict[str, float]:
    """Mean MSE and FLIP over `samples` (surface pixels; `ssfx.fit.evaluate`)."""
    return _means(F.evaluate(effect, params, samples, metrics=METRICS))


def noise_floor(folders) -> float:
    """Mean over samples (frame x radius) of the reference's mean squared
    standard error over surface pixels: the MSE an exact effect would score."""
    floors = []
    for folder in folders:
        frame = ssfx.frames.read_frame(folder)
        covered = np.asarray(~frame.gbuffer.sky)
        for r in frame.ao_radii():
            stderr = np.asarray(frame.ao(r)[1])
            floors.append(float(np.mean(stderr[covered] ** 2)))
    return float(np.mean(floors))


def check_samples(effect: str) -> dict[str, F.Sample]:
    """The committed check references as the effect's samples."""
    return F.load_frames(effect, [ROOT / f for f in CHECK_FRAMES])


def _dataset_facts(data: Path) -> dict:
    rows = read_manifest(data)
    plan_path = data / "dataset.json"
    plan = json.loads(plan_path.read_text()) if plan_path.is_file() else {}
    return {
        "path": str(data),
        "seed": plan.get("settings", {}).get("seed", rows[0].get("seed")),
        "families": sorted({r.get("family") or r["scene"] for r in rows}),
        "resolution": rows[0].get("resolution"),
        "spp": rows[0].get("spp"),
        "ao_radii": rows[0].get("ao"),
        "frames": {
            s: sum(r["split"] == s for r in rows) for s in ("train", "val", "test")
        },
    }


def _commit() -> str | None:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
            check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None


def make_preset(effect: str, data: Path, *, max_steps: int, patience: int, log=print):
    """Fit `effect` on `data`'s train split; `(params, extra)` for its file."""
    task = tasks.get_task(effect)
    splits = ("train", "val", "test")
    folders = {s: dataset_frames(data, s) for s in splits}
    split = {s: F.load_frames(effect, folders[s]) for s in splits}
    t0 = time.perf_counter()
    r = F.fit(
        effect, None, split["train"], heldout=split["val"], solver="lm",
        max_steps=max_steps, patience=patience,
    )  # fmt: skip
    seconds = time.perf_counter() - t0
    defaults = task.params()
    scores = {
        s: {
            "defaults": score(effect, defaults, split[s]),
            "fitted": score(effect, r.params, split[s]),
            "noise_floor_mse": noise_floor(folders[s]),
        }
        for s in splits
    }
    check = check_samples(effect)
    checked = {
        "frames": list(CHECK_FRAMES),
        "samples": sorted(check),
        "defaults": score(effect, defaults, check),
        "fitted": score(effect, r.params, check),
        "noise_floor_mse": noise_floor([ROOT / f / "frame_0000" for f in CHECK_FRAMES]),
    }
    test = scores["test"]
    cut = 1 - test["fitted"]["mse"] / test["defaults"]["mse"]
    log(
        f"{effect}: {r.steps} steps ({r.result}, {seconds:.0f} s), test MSE "
        f"{test['defaults']['mse']:.4g} -> {test['fitted']['mse']:.4g} ({cut:+.1%}), "
        f"{r.values}"
    )
    extra = {
        "fit": fit_summary(r),
        "preset": {
            "dataset": _dataset_facts(data),
            "command": "python -m experiments.presets " + " ".join(sys.argv[1:]),
            "ssfx_version": ssfx.__version__,
            "commit": _commit(),
            "solver": f"lm, max_steps {max_steps}, patience {patience} (val)",
            "fit_seconds": seconds,
            "samples": {s: len(v) for s, v in split.items()},
            "scores": scores,
            "test_mse_cut": cut,
            "check": checked,
        },
    }
    return r.params, extra


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.presets")
    ap.add_argument("--data", type=Path, default=Path("out/demo/families"))
    ap.add_argument("--effects", default=",".join(AO_EFFECTS))
    ap.add_argument("--max-steps", type=int, default=10)
    ap.add_argument("--patience", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "ssfx" / "presets")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    effects = [e for e in args.effects.split(",") if e]
    bad = [e for e in effects if e not in AO_EFFECTS]
    if bad:
        ap.error(f"--effects: {bad}: choose among {', '.join(AO_EFFECTS)}")
    if not (args.data / "manifest.jsonl").is_file():
        print(f"error: {args.data} holds no dataset (run `make demo`)", file=sys.stderr)
        return 2
    for e in effects:
        dest = args.out / f"{e}.json"
        if dest.exists() and not args.force:
            print(f"error: {dest} exists (use --force)", file=sys.stderr)
            return 2
    for e in effects:
        params, extra = make_preset(
            e, args.data, max_steps=args.max_steps, patience=args.patience
        )
        _task.save_params(
            args.out / f"{e}.json", tasks.get_task(e), params, extra=extra,
            overwrite=args.force,
        )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
