"""`ssfx fit` and `ssfx eval`.

    ssfx fit EFFECT (--train DIR... [--heldout DIR...] |
                     --data DATASET [--split train] [--val val] [--test test])
             --out DIR
             [--solver lm|gn|bfgs|adam|grid] [--loss mse|relmse|ssim]
             [--fields A,B] [--max-steps N] [--params START.json]
             [--stream] [--batch-size N] [--subsample N] [--patience N]
             [--val-every N] [--starts N] [--seed N]
             [--checkpoint [PATH]] [--resume]
             [--grid] [--force] [--quiet]
    ssfx eval EFFECT --data DIR... [--split S] [--params P.json] --out DIR
              [--force]

`fit` writes `params.json` (the fitted values) and a report (`report.md`,
`loss.png`, `errors.png`, `metrics.json`); `--grid` also runs the XeGTAO-style
grid search for comparison. `eval` prints the metric table of the given (or
default) parameters and writes it as `eval.md` and `eval.json`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parsers(sub) -> None:
    """Add the `fit` and `eval` sub-commands to the `ssfx` parser."""
    from ..tasks import task_names
    from ._fit import SOLVERS
    from ._losses import LOSSES

    fit = sub.add_parser(
        "fit",
        help="fit an effect's parameters to rendered references",
        description="Fit an effect's Params to the references of rendered frames "
        "(ssfx render --refs ...) and write params.json plus a report.",
    )
    fit.add_argument("effect", choices=task_names(), help="the effect (task) to fit")
    fit.add_argument(
        "--train", nargs="+", metavar="DIR", help="frame folders (or --data)"
    )
    fit.add_argument(
        "--heldout", nargs="+", default=[], metavar="DIR", help="held-out frames"
    )
    fit.add_argument(
        "--data", metavar="DATASET", help="a dataset (ssfx dataset make) instead"
    )
    fit.add_argument(
        "--split", default="train", help="--data: the split fitted (default train)"
    )
    fit.add_argument("--val", metavar="SPLIT", help="--data: the held-out split")
    fit.add_argument(
        "--test",
        metavar="SPLIT",
        help="--data: a split scored after the fit (never fitted): the report "
        "adds its metrics, the cut vs the defaults and the MSE per family",
    )
    fit.add_argument("--out", required=True, metavar="DIR", help="report folder")
    fit.add_argument("--solver", default="lm", choices=list(SOLVERS))
    fit.add_argument("--loss", default="mse", choices=list(LOSSES))
    fit.add_argument("--fields", metavar="A,B", help="Params fields to fit")
    fit.add_argument("--max-steps", type=int, default=30, metavar="N")
    fit.add_argument("--params", metavar="P.json", help="start values (JSON)")
    fit.add_argument(
        "--stream",
        action="store_true",
        help="read the frames from disk as the fit needs them instead of holding "
        "them in memory (datasets larger than memory; the least-squares solvers "
        "still hold the frames they fit: see --subsample)",
    )
    fit.add_argument(
        "--batch-size", type=int, metavar="N", help="adam: frames per step"
    )
    fit.add_argument(
        "--subsample",
        type=int,
        metavar="N",
        help="lm/gn/bfgs/grid: fit on N training frames drawn at random (--seed)",
    )
    fit.add_argument(
        "--patience",
        type=int,
        metavar="N",
        help="early stopping: stop after N validation evaluations without "
        "improvement and keep the best (needs --val or --heldout)",
    )
    fit.add_argument(
        "--val-every",
        type=int,
        default=1,
        metavar="N",
        help="steps between validations",
    )
    fit.add_argument(
        "--starts",
        type=int,
        default=1,
        metavar="N",
        help="independent fits from the start values and N-1 random points "
        "around them; the best on validation wins",
    )
    fit.add_argument(
        "--seed", type=int, default=0, help="seed of --starts and --subsample"
    )
    fit.add_argument(
        "--checkpoint",
        nargs="?",
        const="",
        metavar="PATH",
        help="write the fit's progress after every step (default "
        "OUT/checkpoint.npz); --resume continues it",
    )
    fit.add_argument(
        "--resume",
        action="store_true",
        help="continue the fit in the checkpoint (implies --checkpoint)",
    )
    fit.add_argument(
        "--grid", action="store_true", help="also run the grid-search baseline"
    )
    fit.add_argument("--force", action="store_true", help="overwrite the report")
    fit.add_argument("--quiet", action="store_true", help="no progress bar")

    ev = sub.add_parser(
        "eval",
        help="score an effect's parameters on rendered references",
        description="Print and write the metric table (MSE, PSNR, SSIM, FLIP) of "
        "an effect's parameters on rendered frames.",
    )
    ev.add_argument("effect", choices=task_names())
    ev.add_argument(
        "--data", nargs="+", required=True, metavar="DIR", help="frames or a dataset"
    )
    ev.add_argument("--split", help="--data is a dataset: score this split")
    ev.add_argument("--params", metavar="P.json", help="default: the defaults")
    ev.add_argument("--out", required=True, metavar="DIR", help="folder for eval.md")
    ev.add_argument("--force", action="store_true", help="overwrite eval.md/json")


def _check_out(out: Path, names: list[str], force: bool) -> None:
    """Before any work: `out` is a writable folder (or can be made) and holds
    none of `names` unless `force` (`OSError` / `ValueError`)."""
    from .._files import check_output_folder

    check_output_folder(out)
    existing = [n for n in names if (out / n).exists()]
    if existing and not force:
        raise ValueError(f"{out} already holds {', '.join(existing)} (use --force)")


def _fit_folders(args) -> tuple[list, list, list]:
    """The train, held-out and test frame folders: `--train`/`--heldout`
    folders, or `--data DATASET` with `--split`, `--val` and `--test`."""
    from ..frames import dataset_frames

    if (args.train is None) == (args.data is None):
        raise ValueError("give either --train DIR... or --data DATASET")
    if args.data is None:
        for flag in ("val", "test"):
            if getattr(args, flag) is not None:
                raise ValueError(f"--{flag} names a split of --data DATASET")
        return list(args.train), list(args.heldout), []
    if args.heldout:
        raise ValueError("with --data, the held-out frames are a split: use --val")
    named = [s for s in (args.split, args.val, args.test) if s is not None]
    if len(set(named)) != len(named):
        raise ValueError(
            f"--split, --val and --test must be different splits, got {named}"
        )
    train = dataset_frames(args.data, args.split)
    heldout = dataset_frames(args.data, args.val) if args.val else []
    test = dataset_frames(args.data, args.test) if args.test else []
    return train, heldout, test


def _families(dataset, samples) -> dict[str, str]:
    """Sample name -> the family of its scene (a dataset's manifest; built-in
    and XML scenes: their scene name)."""
    from ..frames import read_manifest

    family = {r["scene"]: r.get("family") or r["scene"] for r in read_manifest(dataset)}
    return {name: family.get(name.split("/")[0], "(none)") for name in samples}


def _eval_folders(args) -> list:
    from ..frames import dataset_frames

    if args.split is None:
        return list(args.data)
    if len(args.data) != 1:
        raise ValueError("--split reads one dataset: give one --data DATASET")
    return dataset_frames(args.data[0], args.split)


def run_fit(args: argparse.Namespace) -> int:
    from ..tasks import get_task
    from . import _report
    from ._evaluate import load_frames
    from ._fit import GridSearch, fit
    from ._stream import stream_frames

    task = get_task(args.effect)
    out = Path(args.out)
    _check_out(out, ["params.json", "report.md"], args.force)
    train_folders, heldout_folders, test_folders = _fit_folders(args)
    checkpoint = None
    if args.checkpoint is not None or args.resume:
        checkpoint = Path(args.checkpoint or out / "checkpoint.npz")
        if checkpoint.exists() and not args.resume:
            raise ValueError(
                f"{checkpoint} exists: pass --resume to continue that fit, or remove it"
            )
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
    read = stream_frames if args.stream else load_frames
    train = read(task, train_folders)
    heldout = read(task, heldout_folders) if heldout_folders else None
    test = read(task, test_folders) if test_folders else None
    groups = _families(args.data, test) if test else None
    params0 = _report.load_params(task, args.params) if args.params else task.params()
    fields = args.fields.split(",") if args.fields else None
    results = {}
    print(f"fitting {task.name} on {len(train)} frames ({args.solver}, {args.loss})")
    results["fitted"] = fit(
        task,
        params0,
        train,
        fields=fields,
        loss=args.loss,
        solver=args.solver,
        heldout=heldout,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        subsample=args.subsample,
        patience=args.patience,
        val_every=args.val_every,
        starts=args.starts,
        seed=args.seed,
        checkpoint=checkpoint,
        resume=args.resume,
        progress=not args.quiet,
    )
    if args.grid:
        print("grid search baseline")
        results["grid"] = fit(
            task,
            params0,
            train,
            fields=fields,
            loss=args.loss,
            solver=GridSearch(),
            heldout=heldout,
            subsample=args.subsample,
            seed=args.seed,
            progress=not args.quiet,
        )
    out.mkdir(parents=True, exist_ok=True)
    _report.save_params(
        out / "params.json",
        task,
        results["fitted"].params,
        result=results["fitted"],
        overwrite=args.force,
    )
    report = _report.write_report(
        out,
        task,
        results,
        heldout=heldout,
        test=test,
        groups=groups,
        overwrite=args.force,
    )
    for label, r in results.items():
        held = (
            f", held-out {r.heldout_loss0.mean():.4g} -> {r.heldout_loss.mean():.4g}"
            if len(r.heldout_loss)
            else ""
        )
        print(
            f"{label}: train loss {r.loss0:.4g} -> {r.loss:.4g}{held} "
            f"({r.evaluations} evaluations, {r.steps} steps, {r.result}, "
            f"{r.seconds:.1f} s) {r.values}"
        )
    print(f"wrote {out / 'params.json'} and {report}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from .. import _files
    from ..tasks import get_task
    from . import _report
    from ._evaluate import evaluate, load_frames

    task = get_task(args.effect)
    out = Path(args.out)
    _check_out(out, ["eval.md", "eval.json"], args.force)
    data = load_frames(task, _eval_folders(args))
    from .._task import load_params

    params, config = (
        load_params(task, args.params, what="--params")
        if args.params
        else (task.params(), None)
    )
    table = evaluate(task, params, data, config=config)
    columns = list(next(iter(table.values())))
    mean = {m: sum(row[m] for row in table.values()) / len(table) for m in columns}
    rows = [[name, *[row[m] for m in columns]] for name, row in table.items()]
    rows.append(["mean", *[mean[m] for m in columns]])
    text = _report._table(["frame", *columns], rows)
    by_family = None
    if args.split is not None:  # a dataset: the mean per family too
        by_family = _report.group_means(table, _families(args.data[0], table))
        text += "\n\nMean per family:\n\n" + _report._table(
            ["family", "frames", *columns],
            [[g, v["frames"], *[v[m] for m in columns]] for g, v in by_family.items()],
        )
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    source = args.params or "defaults"
    _files.atomic_write(
        out / "eval.md",
        (f"# {task.name}: {source}\n\n{text}\n").encode(),
        overwrite=args.force,
    )
    _files.atomic_write(
        out / "eval.json",
        (
            json.dumps(
                {
                    "effect": task.name,
                    "params": params.to_dict(),
                    "units": task.params.units(),
                    "frames": table,
                    "mean": mean,
                    "by_family": by_family,
                },
                indent=2,
            )
            + "\n"
        ).encode(),
        overwrite=args.force,
    )
    print(f"wrote {out / 'eval.md'}", file=sys.stderr)
    return 0
