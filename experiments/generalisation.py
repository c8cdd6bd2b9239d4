"""Family hold-out: do fitted AO parameters carry to scene families nobody fitted?

    .venv/bin/python -m experiments.generalisation [--data out/demo/families]
        [--effects ssao,hbao,gtao,sao] [--radius 0.5] [--max-steps 3]
        [--out experiments/out/generalisation] [--force]

The data is a family dataset (`make demo` writes `out/demo/families`: eight
procedural scene families, three scenes each, with ray-traced AO references).
For every AO effect and every family F (one *fold*), the effect's fit fields
are fitted from its defaults (Levenberg-Marquardt, `--max-steps` steps) on
**every frame of the other families, whatever their split**, and tested on
**every frame of F**. The dataset's train / val / test splits are assigned per
scene across all families, so they do not hold a family out; taking all of
the other families' frames gives each fold the most training data and still
never shows it F. One more fit per effect, on every frame of every family, is
the *in-distribution* comparison: its MSE per family is the cut a fit reaches
when the family is in its training set, which bounds what the hold-out can
reach with the same step budget.

Each sample is one (frame, reference radius). The default `--radius 0.5` is
the AO effects' default radius (world units); `--radius all` fits and tests
on every radius of the references (0.25, 0.5 and 1.0 in the demo), so that
the dimensionless `radius_multiplier` must hold at all three, as in
`ssfx fit`, at about twice the run time. A family's MSE is the mean over its
samples of the MSE over surface pixels (the tasks' per-pixel weight is 0 on
sky), scored by `ssfx.fit.evaluate`; the run checks it against the fit
engine's own per-frame loss on the same samples.

**Noise floor.** The references are Monte Carlo estimates with per-pixel
standard errors. A family's floor is the mean over its samples of the mean
squared standard error over surface pixels: the MSE a perfect effect would
score against these references. It comes from the main job's AO evaluation
(`experiments.main._evaluate_ao`, which scores every AO effect at its
defaults per scene and radius); that evaluation's default MSE per family must
equal this run's, which the run checks. Each cell of the results also holds
the cut of the MSE above the floor, `1 - (fitted - floor) / (defaults -
floor)`.

**Cost.** Every fit compiles its objective and Jacobian anew (tens of seconds
on a 2-core CPU, more than its steps cost), so the run time is about the
number of fits (effects x (families + 1)) times that compile time; the step
budget matters less.

**What is not here.** DoF, MLAA, TAA and SSR need references the family
dataset does not hold (a thin-lens render, a supersampled beauty, a
reflection-only render); their family hold-out needs those rendered per family
first.

Writes `results.json` (every fold: train and test samples, fitted values,
per-family MSE before and after, floors, wall times) and `table.md` under
`--out`, atomically; neither is overwritten without `--force`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import ssfx
import ssfx.fit as F
from ssfx import _files, tasks
from ssfx.frames import dataset_frames, read_manifest

#: The AO effects of the task table (the tasks with a `radius` input): the only
#: effects whose references a family dataset holds.
AO_EFFECTS = tuple(n for n, t in tasks.TASKS.items() if "radius" in t.options)
#: Three Levenberg-Marquardt steps: most of the cut on these frames, and the
#: 36 fits of the full run (4 effects x 9) inside ~15 min on a 2-core CPU,
#: where compiling each fit costs more than its steps.
DEFAULT_MAX_STEPS = 3
#: The fold that trains on every family (the in-distribution comparison).
ALL = "(all)"
#: Agreement asked of two computations of one MSE (float32 effects, sums in
#: another order).
CHECK_RTOL = 1e-4
OUTPUTS = ("results.json", "table.md")


class DatasetMissing(FileNotFoundError):
    """The family dataset is not there (it is made by `make demo`)."""


def family_frames(dataset: str | Path) -> dict[str, list[Path]]:
    """Family -> its frame folders (every split), families sorted by name.

    A manifest row's `family` names it; a row without one (a dataset of
    built-in or XML scenes) is its own family, under its scene's name, as
    `ssfx fit --test` groups it.

    **Raises:** `DatasetMissing` when `dataset` holds no manifest;
    `ssfx.frames.FrameError` for a frame of the manifest missing on disk.
    """
    dataset = Path(dataset)
    if not (dataset / "manifest.jsonl").is_file():
        raise DatasetMissing(
            f"{dataset} is not a family dataset (no manifest.jsonl): make it with "
            "`make demo` (experiments/main.py writes out/demo/families), or pass "
            "--data DATASET"
        )
    present = set(dataset_frames(dataset))  # every split; checks the files
    out: dict[str, list[Path]] = {}
    for row in read_manifest(dataset):
        family = row.get("family") or row["scene"]
        path = dataset / row["path"]
        assert path in present, path
        out.setdefault(family, []).append(path)
    return {f: sorted(out[f]) for f in sorted(out)}


def folds(families: list[str]) -> list[tuple[str, list[str]]]:
    """`(held-out family, training families)` for every family, then
    `(ALL, every family)`: the in-distribution fit.

    **Raises:** `ValueError` for fewer than two families (nothing to hold
    out against).
    """
    if len(families) < 2:
        raise ValueError(
            f"a family hold-out needs at least two families, got {families}"
        )
    out = [(f, [g for g in families if g != f]) for f in families]
    return out + [(ALL, list(families))]


def _radius_label(radius: float) -> str:
    return f"@r{radius:g}"  # the AO tasks' sample labels (`ssfx.ao._task`)


def family_samples(
    effect: str, frames: dict[str, list[Path]], radii: list[float] | None
) -> dict[str, dict[str, F.Sample]]:
    """Family -> `{sample name: Sample}` of the effect (`None`: every radius).

    **Raises:** `ValueError` when a frame lacks one of `radii`.
    """
    out = {}
    for family, folders in frames.items():
        samples = F.load_frames(effect, folders)
        if radii is not None:
            picked = {}
            for folder in folders:
                frame = ssfx.frames.read_frame(folder)
                for r in radii:
                    name = frame.name + _radius_label(r)
                    if name not in samples:
                        raise ValueError(
                            f"{folder}: no AO reference at radius {r:g} (it has "
                            f"{', '.join(f'{x:g}' for x in frame.ao_radii())})"
                        )
                    picked[name] = samples[name]
            samples = picked
        out[family] = samples
    return out


def noise_floors(
    frames: dict[str, list[Path]], radii: list[float] | None, effects: list[str]
) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """Per family: the references' noise floor (mean over its samples of the
    mean squared stderr over surface pixels), and per effect the defaults' MSE
    as the main job's AO evaluation scores it (for the cross-check)."""
    from . import main as demo

    family_of = {p: f for f, ps in frames.items() for p in ps}
    rows = demo._evaluate_ao(list(family_of), None)
    by_scene = {p.parent.name: family_of[p] for p in family_of}
    keep = [r for r in rows if radii is None or r["radius"] in radii]
    floors: dict[str, list[float]] = {}
    defaults: dict[str, dict[str, list[float]]] = {}
    for r in keep:
        family = by_scene[r["scene"]]
        if r["method"] == keep[0]["method"]:  # one floor per sample
            floors.setdefault(family, []).append(r["noise_floor"])
        if r["method"] in effects:
            defaults.setdefault(r["method"], {}).setdefault(family, []).append(r["mse"])
    return (
        {f: float(np.mean(v)) for f, v in floors.items()},
        {e: {f: float(np.mean(v)) for f, v in d.items()} for e, d in defaults.items()},
    )


def cut(defaults: float, fitted: float, floor: float = 0.0) -> float | None:
    """`1 - (fitted - floor) / (defaults - floor)` (None when defaults is at
    the floor)."""
    base = defaults - floor
    return None if base <= 0 else 1.0 - (fitted - floor) / base


def _mse(effect: str, params, samples: dict[str, F.Sample]) -> dict[str, float]:
    """MSE over surface pixels per sample (`ssfx.fit.evaluate`: the effect's
    jitted `Task.outputs`, compiled once per effect and image size)."""
    rows = F.evaluate(effect, params, samples, metrics=("mse",))
    return {n: rows[n]["mse"] for n in samples}


def _family_cell(names, mse0, mse, floor) -> dict:
    d = float(np.mean([mse0[n] for n in names]))
    v = float(np.mean([mse[n] for n in names]))
    return {
        "samples": len(names),
        "defaults_mse": d,
        "fitted_mse": v,
        "noise_floor": floor,
        "cut": cut(d, v),
        "cut_above_floor": cut(d, v, floor),
    }


def _max_rel(a: dict[str, float], b: dict[str, float]) -> float:
    return max(abs(a[n] - b[n]) / max(abs(b[n]), 1e-12) for n in a)


def run_effect(
    effect: str,
    samples: dict[str, dict[str, F.Sample]],
    floors: dict[str, float],
    *,
    max_steps: int,
    progress: bool = False,
    log=print,
) -> dict:
    """Every fold of one effect: `{"folds": {held-out: fold}, ...}` (`ALL` last).

    A fold holds its training families and sample names, the test samples,
    the fit's values, steps, outcome and seconds (`fit_seconds`: the solve,
    compilation included; `seconds`: with the test evaluation), the training
    loss before and after, and per tested family the mean test MSE at the
    defaults and fitted, the floor and the cuts.

    The test MSE is `ssfx.fit.evaluate`'s, not the fit's `heldout=`: that
    compiles the effect once per effect instead of once per fold (a fit
    compiles its own batched objective). The two must agree: the fit's
    per-frame training loss at the start and, for the `ALL` fold, at the end
    is checked against `evaluate` on the same samples (`check_max_rel`).
    """
    from ssfx.tasks import get_task

    families = list(samples)
    every = {n: s for f in families for n, s in samples[f].items()}
    mse0 = _mse(effect, get_task(effect).params(), every)
    out: dict = {"folds": {}, "defaults_mse": mse0}
    check = 0.0
    for held, train_families in folds(families):
        test_families = families if held == ALL else [held]
        train = {n: s for f in train_families for n, s in samples[f].items()}
        test = {n: s for f in test_families for n, s in samples[f].items()}
        started = time.perf_counter()
        r = F.fit(
            effect, None, train, solver="lm", max_steps=max_steps, progress=progress
        )
        fit_seconds = time.perf_counter() - started
        mse = _mse(effect, r.params, test)
        seconds = time.perf_counter() - started
        start = dict(zip(r.train_names, map(float, r.train_loss0), strict=True))
        check = max(check, _max_rel(start, mse0))
        if held == ALL:
            end = dict(zip(r.train_names, map(float, r.train_loss), strict=True))
            check = max(check, _max_rel(end, mse))
        tested = {
            f: _family_cell(list(samples[f]), mse0, mse, floors[f])
            for f in test_families
        }
        out["folds"][held] = {
            "train_families": train_families,
            "train_samples": list(r.train_names),
            "test_samples": list(test),
            "values": r.values,
            "values0": r.values0,
            "steps": r.steps,
            "result": r.result,
            "train_loss0": r.loss0,
            "train_loss": r.loss,
            "fit_seconds": fit_seconds,
            "seconds": seconds,
            "test_mse": mse,
            "test": tested,
        }
        shown = (
            f"held out {held}: test cut {tested[held]['cut']:+.1%}"
            if held != ALL
            else f"all families: cut {mean_cut(out['folds'], families, 'all'):+.1%}"
        )
        log(f"{effect} {shown} (train {r.loss0:.4g} -> {r.loss:.4g}, {seconds:.0f} s)")
    out["check_max_rel"] = check
    if check > CHECK_RTOL:
        raise RuntimeError(
            f"{effect}: the fit's per-frame loss and ssfx.fit.evaluate's MSE "
            f"differ by up to {check:.2g} (relative) on the same samples"
        )
    return out


def run(
    frames: dict[str, list[Path]],
    *,
    effects: list[str],
    radii: list[float] | None,
    max_steps: int,
    progress: bool = False,
    log=print,
) -> dict:
    """The experiment on a dataset's frames by family: the `results.json` dict."""
    started = time.perf_counter()
    floors, main_defaults = noise_floors(frames, radii, effects)
    floor_seconds = time.perf_counter() - started
    log(f"noise floors and default MSE per family ({floor_seconds:.0f} s)")
    out: dict = {
        "families": {f: [str(p) for p in ps] for f, ps in frames.items()},
        "radii": radii,
        "max_steps": max_steps,
        "solver": "lm",
        "noise_floor": floors,
        "floor_seconds": floor_seconds,
        "effects": {},
    }
    for effect in effects:
        samples = family_samples(effect, frames, radii)
        result = run_effect(
            effect, samples, floors, max_steps=max_steps, progress=progress, log=log
        )
        # The main job's evaluation scores the same defaults per family.
        fold = result["folds"][ALL]["test"]
        theirs = {f: main_defaults[effect][f] for f in fold}
        ours = {f: fold[f]["defaults_mse"] for f in fold}
        result["main_check_max_rel"] = _max_rel(theirs, ours)
        if result["main_check_max_rel"] > CHECK_RTOL:
            raise RuntimeError(
                f"{effect}: the default MSE per family differs from the main "
                f"job's AO evaluation by up to {result['main_check_max_rel']:.2g}"
            )
        out["effects"][effect] = result
    out["seconds"] = time.perf_counter() - started
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.1f}%"


def mean_cut(folds_: dict, families: list[str], key: str) -> float:
    """The cut of the family-mean MSE: hold-out folds (each family's own
    fold) for `key="holdout"`, the in-distribution fit for `"all"`."""
    if key == "holdout":
        cells = [folds_[f]["test"][f] for f in families]
    else:
        cells = [folds_[ALL]["test"][f] for f in families]
    d = float(np.mean([c["defaults_mse"] for c in cells]))
    v = float(np.mean([c["fitted_mse"] for c in cells]))
    return cut(d, v)


def table(results: dict) -> str:
    """`table.md`: the test-MSE cut per (effect, held-out family), the
    in-distribution row under each effect, the floors and the notes."""
    families = list(results["families"])
    radii = results["radii"]
    head = "| effect | fitted on | " + " | ".join(families) + " | mean |"
    rule = "|---|---|" + "---:|" * (len(families) + 1)
    lines = [
        "# Family hold-out: test-MSE cut vs the defaults",
        "",
        "Cut = 1 - fitted / defaults of the test MSE (surface pixels, mean over "
        "the family's frames and radii). *other families*: fitted on every "
        "frame of the other families, tested on the column's family (never "
        "seen); *all families*: fitted on every frame, the column's family "
        "included (in-distribution). *mean*: the cut of the mean over families "
        f"of the MSE. Levenberg-Marquardt, {results['max_steps']} steps from "
        f"the defaults; radii: {'all' if radii is None else radii}.",
        "",
        head,
        rule,
    ]
    for effect, r in results["effects"].items():
        fo = r["folds"]
        hold = [_pct(fo[f]["test"][f]["cut"]) for f in families]
        ind = [_pct(fo[ALL]["test"][f]["cut"]) for f in families]
        hm, im = mean_cut(fo, families, "holdout"), mean_cut(fo, families, "all")
        lines.append(
            f"| {effect} | other families | " + " | ".join(hold) + f" | {_pct(hm)} |"
        )
        lines.append(
            f"| {effect} | all families | " + " | ".join(ind) + f" | {_pct(im)} |"
        )
    floors = results["noise_floor"]
    lines += [
        "",
        "Test MSE, defaults -> fitted (held-out folds), and the references' "
        "noise floor (the MSE a perfect effect would score):",
        "",
        "| effect | " + " | ".join(families) + " |",
        "|---|" + "---:|" * len(families),
    ]
    for effect, r in results["effects"].items():
        fo = r["folds"]
        cells = [
            f"{fo[f]['test'][f]['defaults_mse']:.5f} -> "
            f"{fo[f]['test'][f]['fitted_mse']:.5f}"
            for f in families
        ]
        lines.append(f"| {effect} | " + " | ".join(cells) + " |")
    lines.append(
        "| noise floor | " + " | ".join(f"{floors[f]:.5f}" for f in families) + " |"
    )
    lines += [
        "",
        "Fitted values and wall time (seconds per fit, compilation included):",
        "",
        "| effect | held out | " + " | ".join(["values", "train loss", "s"]) + " |",
        "|---|---|---|---|---:|",
    ]
    for effect, r in results["effects"].items():
        for held, fold in r["folds"].items():
            values = ", ".join(f"{k} {v:.4g}" for k, v in fold["values"].items())
            lines.append(
                f"| {effect} | {held} | {values} | {fold['train_loss0']:.4g} -> "
                f"{fold['train_loss']:.4g} | {fold['seconds']:.0f} |"
            )
    lines += [
        "",
        f"Total {results['seconds']:.0f} s.",
        "",
        "Not here: DoF, MLAA, TAA and SSR. Their fits need references the "
        "family dataset does not hold (a thin-lens render for DoF, a "
        "supersampled beauty for MLAA and TAA, with jittered sequences for TAA, "
        "a reflection-only render for SSR).",
        "",
    ]
    return "\n".join(lines)


def _machine() -> dict:
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "ssfx"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = None, None
    return {
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "load_average_at_end": load,
        "commit": commit,
        "ssfx_uncommitted_changes": dirty,
        "python": platform.python_version(),
    }


def _parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="python -m experiments.generalisation",
        description=__doc__.split("\n")[0],
    )
    ap.add_argument("--data", type=Path, default=Path("out/demo/families"))
    ap.add_argument(
        "--effects",
        default=",".join(AO_EFFECTS),
        help=f"comma-separated AO effects (default {','.join(AO_EFFECTS)})",
    )
    ap.add_argument(
        "--radius",
        default="0.5",
        help="reference radii to fit and test on, comma-separated, or 'all' "
        "(default 0.5, the effects' default radius)",
    )
    ap.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS, metavar="N")
    ap.add_argument("--out", type=Path, default=Path("experiments/out/generalisation"))
    ap.add_argument("--force", action="store_true", help="overwrite the outputs")
    args = ap.parse_args(argv)
    effects = [e for e in args.effects.split(",") if e]
    unknown = [e for e in effects if e not in AO_EFFECTS]
    if unknown or not effects:
        ap.error(
            f"--effects: {', '.join(unknown) or '(none)'}: the family dataset holds "
            f"AO references only; choose among {', '.join(AO_EFFECTS)}"
        )
    if args.max_steps < 1:
        ap.error("--max-steps must be >= 1")
    if args.radius == "all":
        radii = None
    else:
        try:
            radii = [float(r) for r in args.radius.split(",")]
        except ValueError:
            ap.error(f"--radius: not a list of numbers: {args.radius!r}")
    return args, effects, radii


def main(argv=None) -> int:
    args, effects, radii = _parse_args(argv)
    out = args.out
    try:
        _files.check_output_folder(out)
        existing = [n for n in OUTPUTS if (out / n).exists()]
        if existing and not args.force:
            raise FileExistsError(
                f"{out} already holds {', '.join(existing)} (use --force)"
            )
        frames = family_frames(args.data)
    except (OSError, ssfx.frames.FrameError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"{len(frames)} families, {sum(map(len, frames.values()))} frames; "
        f"{len(effects)} effects x {len(frames) + 1} fits",
        flush=True,
    )
    results = run(
        frames,
        effects=effects,
        radii=radii,
        max_steps=args.max_steps,
        progress=sys.stderr.isatty(),
        log=lambda s: print(s, flush=True),
    )
    results["data"] = str(args.data)
    results["command"] = "python -m experiments.generalisation " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    results["machine"] = _machine()
    out.mkdir(parents=True, exist_ok=True)
    _files.atomic_write(
        out / "results.json",
        (json.dumps(results, indent=1) + "\n").encode(),
        overwrite=args.force,
    )
    text = table(results)
    _files.atomic_write(out / "table.md", text.encode(), overwrite=args.force)
    print(text)
    print(f"wrote {out / 'results.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
