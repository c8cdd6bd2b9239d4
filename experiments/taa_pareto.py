"""TAA fitted over whole sequences: the error-vs-flicker Pareto front.

    .venv/bin/python -m experiments.taa_pareto [--data out/demo/scenes
        --split train --val val | --train DIR... --heldout DIR...]
        [--weights 0,0.01,...] [--boxes variance,minmax] [--warmup 2]
        [--max-steps 15] [--pick WEIGHT] [--out experiments/out/taa_pareto]
        [--figure docs/figures/taa_pareto.png] [--force]

For each neighbourhood box (`TAAConfig.box`: Salvi's variance box, whose
width `gamma` is fitted with `alpha`, and Karis's min-max box, which has no
width, so only `alpha` is fitted) and each flicker weight (ascending), the
`taa_seq` objective (`ssfx.aa._task.taa_seq_task`: MSE of every frame after
the warm-up + weight x flicker over static pixels) is fitted on the training
sequences with `ssfx.fit.fit` (Levenberg-Marquardt). The first weight starts
from the field's defaults (alpha 0.1, gamma 1); each later one from the fit
before it (a continuation along the front). Every fit is scored on the
training and the held-out sequences: MSE against the unjittered supersampled
reference (linear RGB, frames after the warm-up) and `ssfx.aa.flicker` of the
same frames over the references' static pixels. The field's defaults and the
aliased input (alpha = 1) are scored the same way.

The knee of each box's training front is the point farthest from the chord
between its two ends, with both axes scaled to the front's range (`knee`);
`--pick WEIGHT` takes that weight instead. The boxes are compared on the
held-out sequences by the area their fronts dominate (`hypervolume`, up to a
reference point at the worst error and flicker of both fronts and the
defaults; larger is better) and by how many of each front's points the other
front dominates.

Writes `taa_pareto.json`, `taa_pareto.png` and `params_knee_BOX.json` (the
picked point's TAAParams and Config, for `ssfx apply taa --params`) to `--out`
(refusing to replace them without `--force`), prints the tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: What `make demo` renders: its `train` split holds the moving `camera_path`
#: and the static `crease` (8 frames each), `val` the static `thin`.
DEFAULT_DATA = Path("out/demo/scenes")
DEFAULT_OUT = Path("experiments/out/taa_pareto")
#: 0, then a log range: a weight of 1 already fits alpha ~ 0.02 on the demo's
#: training sequences and 3 freezes the history (alpha ~ 4e-4).
DEFAULT_WEIGHTS = (0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0)
BOXES = ("variance", "minmax")
#: Levenberg-Marquardt steps per fit: the loss changed by less than 1e-4
#: (relative) after step 10 on the demo (weight 1, from the defaults).
DEFAULT_STEPS = 15
DEFAULTS = {"alpha": 0.1, "gamma": 1.0}
JSON_NAME = "taa_pareto.json"
FIGURE_NAME = "taa_pareto.png"


# -- the front's geometry (tested in tests/test_taa_pareto.py) --------------------


def knee(points: Sequence[tuple[float, float]]) -> int:
    """Index of the knee of a front of `(error, flicker)` points.

    The points are scaled to `[0, 1]` per axis (by the front's range; an axis
    with no range is left at 0), and the knee is the point farthest from the
    chord between the first and the last point (the largest perpendicular
    distance, on the side of the origin; ties go to the first). Fronts of
    fewer than 3 points, or with no point below the chord, have no interior
    knee: the end nearer the origin (after scaling; the first on a tie) is
    returned.
    """
    p = np.asarray(points, np.float64).reshape(-1, 2)
    if len(p) == 0:
        raise ValueError("`points` must hold at least one point")
    lo, span = p.min(axis=0), np.ptp(p, axis=0)
    q = np.where(span > 0, (p - lo) / np.where(span > 0, span, 1.0), 0.0)
    a, b = q[0], q[-1]
    chord = b - a
    length = float(np.hypot(*chord))
    if len(p) >= 3 and length > 0:
        # Signed distance; positive on the origin's side of the chord.
        d = (chord[0] * (q[:, 1] - a[1]) - chord[1] * (q[:, 0] - a[0])) / length
        origin = chord[0] * (0 - a[1]) - chord[1] * (0 - a[0])
        d = d * (1.0 if origin >= 0 else -1.0)
        best = int(np.argmax(d))
        if d[best] > 0:
            return best
    return 0 if np.hypot(*q[0]) <= np.hypot(*q[-1]) else len(p) - 1


def dominated(point, others) -> bool:
    """Whether some point of `others` is at least as good as `point` on both
    axes and better on one (lower is better)."""
    x, y = point
    return any((a <= x and b <= y) and (a < x or b < y) for a, b in np.asarray(others))


def hypervolume(points, reference) -> float:
    """Area dominated by `points` (lower is better) up to `reference`."""
    rx, ry = reference
    inside = sorted((x, y) for x, y in points if x < rx and y < ry)
    area, best_y = 0.0, ry
    for i, (x, y) in enumerate(inside):
        best_y = min(best_y, y)
        nxt = inside[i + 1][0] if i + 1 < len(inside) else rx
        area += (nxt - x) * (ry - best_y)
    return float(area)


def monotone(values: Sequence[float], *, rtol: float) -> tuple[bool, float]:
    """Whether `values` never increase by more than `rtol` relative to the
    value before; and the largest relative increase seen."""
    v = np.asarray(values, np.float64)
    if len(v) < 2:
        return True, 0.0
    rise = (v[1:] - v[:-1]) / np.maximum(np.abs(v[:-1]), 1e-30)
    worst = float(rise.max())
    return worst <= rtol, worst


def parse_weights(text: str) -> tuple[float, ...]:
    """`"0,0.1,1"` -> ascending distinct finite weights >= 0 (`--weights`)."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(
            f"--weights must be comma-separated numbers, got {text!r}"
        ) from None
    if len(values) < 1 or any(not math.isfinite(v) or v < 0 for v in values):
        raise ValueError(f"--weights must be finite numbers >= 0, got {text!r}")
    if sorted(set(values)) != values:
        raise ValueError(f"--weights must be ascending and distinct, got {text!r}")
    return tuple(values)


def parse_boxes(text: str) -> tuple[str, ...]:
    boxes = tuple(b.strip() for b in text.split(",") if b.strip())
    bad = [b for b in boxes if b not in BOXES]
    if not boxes or bad or len(set(boxes)) != len(boxes):
        raise ValueError(
            f"--boxes must be distinct names among {', '.join(BOXES)}, got {text!r}"
        )
    return boxes


# -- data ---------------------------------------------------------------------------


def load_sequences(folders, warmup: int) -> dict:
    """`{name: (frames, references)}` of every sequence under `folders`."""
    from ssfx.aa._task import taa_seq_task
    from ssfx.fit import load_frames

    samples = load_frames(taa_seq_task(warmup=warmup, flicker_weight=0.0), folders)
    return {n: (s.inputs, s.aux["references"]) for n, s in samples.items()}


def _folders(args) -> tuple[list, list]:
    from ssfx.frames import dataset_frames

    if args.train is not None:
        if not args.heldout:
            raise ValueError("--train needs --heldout DIR... (held-out sequences)")
        return list(args.train), list(args.heldout)
    if args.heldout:
        raise ValueError("--heldout goes with --train (with --data, use --val)")
    return dataset_frames(args.data, args.split), dataset_frames(args.data, args.val)


# -- the sweep ------------------------------------------------------------------------


def _scorer(box: str, warmup: int):
    import jax

    from ssfx.aa import TAAConfig
    from ssfx.aa._task import taa_seq_scores

    config = TAAConfig(box=box)
    return jax.jit(
        lambda p, f, r: taa_seq_scores(p, f, r, warmup=warmup, config=config)
    )


def score(scorer, params, sequences: dict) -> dict:
    """Per sequence and mean: `mse`, `flicker`, `flicker_smooth`."""
    per = {}
    for name, (frames, refs) in sequences.items():
        per[name] = {k: float(v) for k, v in scorer(params, frames, refs).items()}
    mean = {
        k: float(np.mean([p[k] for p in per.values()]))
        for k in next(iter(per.values()))
    }
    return {**mean, "sequences": per}


def sweep(train: dict, heldout: dict, *, weights, boxes, warmup, max_steps, log=print):
    """Fit and score every (box, weight); the defaults and the input too."""
    from ssfx import fit as sfit
    from ssfx.aa import TAAConfig, TAAParams
    from ssfx.aa._task import taa_seq_sample, taa_seq_task

    fronts, defaults, inputs = {}, {}, None
    for box in boxes:
        scorer = _scorer(box, warmup)
        default = TAAParams(**DEFAULTS)
        defaults[box] = {
            **DEFAULTS,
            "train": score(scorer, default, train),
            "heldout": score(scorer, default, heldout),
        }
        if inputs is None:  # alpha = 1: the aliased frames, whatever the box
            aliased = TAAParams(alpha=1.0)
            inputs = {
                "train": score(scorer, aliased, train),
                "heldout": score(scorer, aliased, heldout),
            }
        points, start = [], default
        for weight in weights:
            task = taa_seq_task(
                warmup=warmup, flicker_weight=weight, config=TAAConfig(box=box)
            )
            samples = {
                n: taa_seq_sample(f, r, warmup=warmup, flicker_weight=weight)
                for n, (f, r) in train.items()
            }
            t0 = time.perf_counter()
            res = sfit.fit(task, start, samples, max_steps=max_steps, solver="lm")
            seconds = time.perf_counter() - t0
            start = res.params
            point = {
                "weight": weight,
                "alpha": float(res.params.alpha),
                "gamma": float(res.params.gamma),
                "fitted": list(res.fields),
                # The engine's loss is the objective / (1 + 3 weight).
                "objective": res.loss * (1.0 + 3.0 * weight),
                "objective0": res.loss0 * (1.0 + 3.0 * weight),
                "steps": res.steps,
                "result": res.result,
                "seconds": round(seconds, 1),
                "train": score(scorer, res.params, train),
                "heldout": score(scorer, res.params, heldout),
            }
            points.append(point)
            log(
                f"{box} weight {weight:g}: alpha {point['alpha']:.4g} gamma "
                f"{point['gamma']:.4g}, train MSE {point['train']['mse']:.4e} "
                f"flicker {point['train']['flicker']:.4e}, held-out MSE "
                f"{point['heldout']['mse']:.4e} flicker "
                f"{point['heldout']['flicker']:.4e} ({seconds:.0f} s, {res.result})"
            )
        fronts[box] = points
    return fronts, defaults, inputs


def analyse(fronts: dict, defaults: dict, *, pick: float | None, rtol: float) -> dict:
    """Knees (or the picked weight), monotonicity and the box comparison."""
    knees, checks, held = {}, {}, {}
    for box, points in fronts.items():
        train = [(p["train"]["mse"], p["train"]["flicker"]) for p in points]
        if pick is None:
            index, how = knee(train), "knee"
        else:
            index = [p["weight"] for p in points].index(pick)
            how = "--pick"
        knees[box] = {"index": index, "weight": points[index]["weight"], "how": how}
        ok_s, worst_s = monotone(
            [p["train"]["flicker_smooth"] for p in points], rtol=rtol
        )
        ok, worst = monotone([p["train"]["flicker"] for p in points], rtol=rtol)
        checks[box] = {
            "flicker_smooth_monotone": ok_s,
            "flicker_smooth_worst_rise": worst_s,
            "flicker_monotone": ok,
            "flicker_worst_rise": worst,
            "rtol": rtol,
        }
        held[box] = [(p["heldout"]["mse"], p["heldout"]["flicker"]) for p in points]
    everything = [xy for pts in held.values() for xy in pts] + [
        (d["heldout"]["mse"], d["heldout"]["flicker"]) for d in defaults.values()
    ]
    reference = (max(x for x, _ in everything), max(y for _, y in everything))
    comparison = {"reference": list(reference), "hypervolume": {}, "dominated": {}}
    for box, pts in held.items():
        comparison["hypervolume"][box] = hypervolume(pts, reference)
        others = [xy for b, p in held.items() if b != box for xy in p]
        comparison["dominated"][box] = sum(dominated(xy, others) for xy in pts)
    comparison["winner"] = max(
        comparison["hypervolume"], key=comparison["hypervolume"].get
    )
    return {"knee": knees, "monotone": checks, "comparison": comparison}


# -- output ---------------------------------------------------------------------


def figure(fronts, defaults, inputs, knees) -> bytes:
    """PNG bytes: error vs flicker on the training and held-out sequences."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"variance": "tab:blue", "minmax": "tab:orange"}
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=100)
    for ax, split, title in (
        (axes[0], "train", "training sequences (fitted)"),
        (axes[1], "heldout", "held-out sequences"),
    ):
        for box, points in fronts.items():
            x = [1e3 * p[split]["mse"] for p in points]
            y = [1e3 * p[split]["flicker"] for p in points]
            c = colors.get(box, None)
            ax.plot(x, y, "o-", color=c, ms=4, lw=1.2, label=f"{box} box, fitted")
            for p, xi, yi in zip(points, x, y, strict=True):
                ax.annotate(
                    f"{p['weight']:g}", (xi, yi), textcoords="offset points",
                    xytext=(4, 3), fontsize=7, color=c,
                )  # fmt: skip
            k = knees[box]["index"]
            ax.plot(x[k], y[k], "o", ms=11, mfc="none", mec=c, mew=1.5)
            d = defaults[box][split]
            ax.plot(
                1e3 * d["mse"], 1e3 * d["flicker"], "*", ms=12, color=c, mec="k",
                label=f"{box} box, defaults (alpha 0.1, gamma 1)",
            )  # fmt: skip
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("MSE after the warm-up (x 1e-3, linear RGB)", fontsize=8)
        ax.set_ylabel("flicker, static pixels (x 1e-3)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        i = inputs[split]
        ax.text(
            0.98, 0.98,
            f"aliased input: MSE {1e3 * i['mse']:.3g}, "
            f"flicker {1e3 * i['flicker']:.3g}",
            transform=ax.transAxes, ha="right", va="top", fontsize=7,
        )  # fmt: skip
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        "TAA fitted over sequences: labels are the flicker weight; circles: knee",
        fontsize=9,
    )
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def tables(doc: dict) -> str:
    """The markdown tables of a result document."""
    lines = []
    for box, points in doc["fronts"].items():
        k = doc["knee"][box]["index"]
        lines += [
            f"\n{box} box (fitted: {', '.join(points[0]['fitted'])}); MSE x 1e-3, "
            "flicker x 1e-3:\n",
            "| flicker weight | alpha | gamma | train MSE | train flicker | "
            "held-out MSE | held-out flicker |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        d = doc["defaults"][box]
        rows = [("defaults", d)] + [
            (f"{p['weight']:g}" + (" (knee)" if i == k else ""), p)
            for i, p in enumerate(points)
        ]
        gamma = box != "minmax"
        for label, p in rows:
            lines.append(
                f"| {label} | {p['alpha']:.4g} | "
                f"{format(p['gamma'], '.3g') if gamma else '-'} | "
                f"{1e3 * p['train']['mse']:.4f} | {1e3 * p['train']['flicker']:.3f} | "
                f"{1e3 * p['heldout']['mse']:.3f} | "
                f"{1e3 * p['heldout']['flicker']:.3f} |"
            )
    i = doc["inputs"]
    lines.append(
        f"\naliased input (alpha = 1): train MSE {1e3 * i['train']['mse']:.4f}, "
        f"flicker {1e3 * i['train']['flicker']:.3f}; held-out MSE "
        f"{1e3 * i['heldout']['mse']:.3f}, flicker {1e3 * i['heldout']['flicker']:.3f}"
    )
    c = doc["comparison"]
    lines.append(
        "\nheld-out hypervolume (x 1e-6; larger is better): "
        + ", ".join(f"{b} {1e6 * v:.4g}" for b, v in c["hypervolume"].items())
        + "; points dominated by the other box's front: "
        + ", ".join(
            f"{b} {v}/{len(doc['fronts'][b])}" for b, v in c["dominated"].items()
        )
        + f"; winner: {c['winner']}"
    )
    return "\n".join(lines)


def _outputs(out: Path, boxes, figure_path: Path | None) -> list[Path]:
    paths = [out / JSON_NAME, out / FIGURE_NAME]
    paths += [out / f"params_knee_{b}.json" for b in boxes]
    if figure_path is not None:
        paths.append(figure_path)
    return paths


def _check_outputs(paths: list[Path], force: bool) -> None:
    from ssfx._files import check_output_folder

    for folder in sorted({p.parent for p in paths}):
        check_output_folder(folder)
    existing = [str(p) for p in paths if p.exists()]
    if existing and not force:
        raise ValueError(f"{', '.join(existing)} already exist (use --force)")


def run(args) -> dict:
    """The whole experiment for parsed arguments; returns the result document."""
    from ssfx._files import atomic_write
    from ssfx._task import save_params
    from ssfx.aa import TAAConfig, TAAParams
    from ssfx.aa._task import TAA_SEQ_SMOOTHING, TAA_TASK

    weights = parse_weights(args.weights)
    boxes = parse_boxes(args.boxes)
    if args.warmup < 0:
        raise ValueError(f"--warmup must be >= 0, got {args.warmup}")
    if args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.pick is not None and args.pick not in weights:
        raise ValueError(f"--pick {args.pick:g} is not one of --weights {weights}")
    out = Path(args.out)
    paths = _outputs(out, boxes, args.figure)
    _check_outputs(paths, args.force)  # before any work

    train_folders, held_folders = _folders(args)
    train = load_sequences(train_folders, args.warmup)
    heldout = load_sequences(held_folders, args.warmup)
    print(f"train: {', '.join(train)}; held-out: {', '.join(heldout)}", flush=True)
    fronts, defaults, inputs = sweep(
        train, heldout, weights=weights, boxes=boxes, warmup=args.warmup,
        max_steps=args.max_steps, log=lambda s: print(s, flush=True),
    )  # fmt: skip
    doc = {
        "command": " ".join(
            shlex.quote(a)
            for a in ["python", "-m", "experiments.taa_pareto", *args.argv]
        ),
        "settings": {
            "weights": list(weights),
            "boxes": list(boxes),
            "warmup": args.warmup,
            "max_steps": args.max_steps,
            "solver": "lm",
            "smoothing": TAA_SEQ_SMOOTHING,
            "start": "defaults for the first weight, then the previous fit",
            "knee": "max distance to the chord of the training front (axes "
            "scaled to its range)",
        },
        "train": list(train),
        "heldout": list(heldout),
        "fronts": fronts,
        "defaults": defaults,
        "inputs": inputs,
    }
    doc.update(analyse(fronts, defaults, pick=args.pick, rtol=args.rtol))
    png = figure(fronts, defaults, inputs, doc["knee"])
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    atomic_write(out / JSON_NAME, text.encode(), overwrite=args.force)
    atomic_write(out / FIGURE_NAME, png, overwrite=args.force)
    if args.figure is not None:
        atomic_write(args.figure, png, overwrite=args.force)
    for box in boxes:
        p = fronts[box][doc["knee"][box]["index"]]
        params = TAAParams(alpha=p["alpha"], gamma=p["gamma"])
        task = dataclasses.replace(TAA_TASK, config=TAAConfig(box=box))
        save_params(
            out / f"params_knee_{box}.json", task, params, overwrite=args.force,
            extra={"objective": "taa_seq", "flicker_weight": p["weight"],
                   "warmup": args.warmup, "picked": doc["knee"][box]["how"]},
        )  # fmt: skip
    print(tables(doc))
    print(f"\nwrote {', '.join(str(p) for p in paths)}")
    return doc


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.taa_pareto",
        description=__doc__.splitlines()[0],
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="a dataset")
    ap.add_argument("--split", default="train", help="--data: the fitted split")
    ap.add_argument("--val", default="val", help="--data: the held-out split")
    ap.add_argument("--train", nargs="+", metavar="DIR", help="instead of --data")
    ap.add_argument("--heldout", nargs="+", default=[], metavar="DIR")
    ap.add_argument(
        "--weights", default=",".join(f"{w:g}" for w in DEFAULT_WEIGHTS),
        help="flicker weights, ascending (default %(default)s)",
    )  # fmt: skip
    ap.add_argument("--boxes", default=",".join(BOXES))
    from ssfx.aa._task import TAA_SEQ_WARMUP

    ap.add_argument(
        "--warmup", type=int, default=TAA_SEQ_WARMUP,
        help="frames left out of the loss at the start (default %(default)s)",
    )  # fmt: skip
    ap.add_argument("--max-steps", type=int, default=DEFAULT_STEPS)
    ap.add_argument("--pick", type=float, help="report this weight, not the knee")
    ap.add_argument(
        "--rtol", type=float, default=1e-3,
        help="monotonicity tolerance of the training flicker (relative)",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--figure", type=Path, help="also write the figure here")
    ap.add_argument("--force", action="store_true", help="replace existing outputs")
    return ap


def main(argv: Sequence[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    args.argv = argv
    return run(args)


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as e:
        sys.exit(f"taa_pareto: {e}")
