"""Fit reports: `params.json`, metric tables, loss curves and error maps.

`write_report` turns one or more `FitResult`s of a task (a gradient fit and
the grid-search baseline, say) into a folder a person opens: `report.md`
(tables and pictures), `loss.png` (best loss against effect evaluations),
`errors.png` (held-out error maps before and after), `metrics.json` (every
number of the page) and `params_<label>.json` (loadable with `load_params`).
Every file is written atomically; existing files are kept unless
`overwrite=True`.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._files import atomic_write as _atomic_write
from .._task import (
    PARAMS_FORMAT,
    PARAMS_VERSION,
    Sample,
    Task,
    load_params as _load_params,
    save_params as _save_params,
)
from ._evaluate import _task as get_task, evaluate, predict
from ._fit import FitResult

__all__ = ["PARAMS_FORMAT", "PARAMS_VERSION", "load_params", "save_params"]


def _json_bytes(data) -> bytes:
    return (json.dumps(data, indent=2, allow_nan=True) + "\n").encode()


def params_dict(params) -> dict[str, float]:
    """Every field of a `Params` as a Python float."""
    return params.to_dict()


def fit_summary(result: FitResult) -> dict:
    """What a params file records about the fit that produced it."""
    return {
        "fields": list(result.fields),
        "solver": result.solver_name,
        "loss": result.loss_name,
        "loss0": result.loss0,
        "loss_fitted": result.loss,
        "evaluations": result.evaluations,
        "effect_evaluations": result.effect_evaluations,
        "seconds": result.seconds,
        "result": result.result,
        "train": list(result.train_names),
        "heldout": list(result.heldout_names),
        "starts": len(result.starts) or 1,
        "best_start": result.best_start,
    }


def save_params(
    path: str | os.PathLike,
    task: Task | str,
    params,
    *,
    result: FitResult | None = None,
    overwrite: bool = False,
) -> Path:
    """Write `params` as a params file (`ssfx fit`'s `params.json`), atomically.

    It records the effect, the ssfx version, every field's value and unit,
    the task's Config and, with `result`, a summary of the fit.
    """
    extra = None if result is None else {"fit": fit_summary(result)}
    return _save_params(path, get_task(task), params, extra=extra, overwrite=overwrite)


def load_params(task: Task | str, path: str | os.PathLike):
    """The `Params` in a params file (fields it lacks keep their defaults).

    A bare `{field: value}` object is accepted too. A file written for
    another effect, or in an older format, is refused with a clear error.
    """
    return _load_params(get_task(task), path)[0]


# -- figures ----------------------------------------------------------------------


def _figure_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def loss_figure(results: Mapping[str, FitResult], loss0: float, title: str) -> bytes:
    """Best training loss so far against effect evaluations, one line per fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    for label, r in results.items():
        h = r.best_history()
        if not len(h):
            continue
        per_eval = r.effect_evaluations / max(r.evaluations, 1)
        (line,) = ax.plot(
            h[:, 0] * per_eval, h[:, 1], label=f"{label} ({r.solver_name})"
        )
        v = r.val_history
        if len(v):
            ax.plot(
                v[:, 1] * per_eval, v[:, 2], ls=":", marker=".", ms=3,
                color=line.get_color(), label=f"{label}: validation loss",
            )  # fmt: skip
    ax.axhline(loss0, color="0.5", ls="--", lw=1, label="defaults (train)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("effect evaluations (frames)")
    ax.set_ylabel("loss (training: best so far)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return _figure_bytes(fig)


def _display(x: np.ndarray, tonemap: str | None) -> np.ndarray:
    from ..testing._metrics import tonemap as tm

    return tm(x, mode=tonemap)


def error_figure(
    names: list[str],
    reference: Mapping[str, np.ndarray],
    columns: Mapping[str, Mapping[str, np.ndarray]],
    weight: Mapping[str, np.ndarray],
    tonemap: str | None,
) -> bytes:
    """Per frame: the reference, each prediction and its absolute error map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(columns)
    ncol = 1 + 2 * len(labels)
    fig, axes = plt.subplots(
        len(names),
        ncol,
        figsize=(2.2 * ncol + 0.6, 1.9 * len(names) + 0.2),
        squeeze=False,
        layout="constrained",
    )
    errors = {
        (n, lab): np.abs(columns[lab][n] - reference[n])
        .reshape(reference[n].shape[:2] + (-1,))
        .mean(-1)
        * (weight[n] > 0)
        for n in names
        for lab in labels
    }
    vmax = max(float(np.percentile(e, 99)) for e in errors.values()) or 1.0
    for i, n in enumerate(names):
        row = axes[i]
        ref = _display(reference[n], tonemap)
        row[0].imshow(ref, cmap="gray" if ref.ndim == 2 else None, vmin=0, vmax=1)
        row[0].set_title(f"{n}\nreference", fontsize=7)
        for j, lab in enumerate(labels):
            img = _display(columns[lab][n], tonemap)
            row[1 + j].imshow(
                img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1
            )
            row[1 + j].set_title(lab, fontsize=7)
            e = errors[(n, lab)]
            im = row[1 + len(labels) + j].imshow(e, cmap="magma", vmin=0, vmax=vmax)
            diff = (columns[lab][n] - reference[n]).reshape(e.shape + (-1,))
            mse = float((diff**2).mean(-1)[weight[n] > 0].mean())
            row[1 + len(labels) + j].set_title(
                f"|error| {lab}\nMSE {mse:.3g}", fontsize=7
            )
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    # On every panel's grid, not taken out of the last column's width.
    fig.colorbar(im, ax=axes, shrink=0.8, label="|error| (mean over channels)")
    return _figure_bytes(fig)


# -- the page ---------------------------------------------------------------------


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return str(x)
    if isinstance(x, int):
        return str(x)
    a = abs(x)
    return f"{x:.4g}" if a >= 1e-3 or a == 0 else f"{x:.3e}"


def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += [
        "| " + " | ".join(_fmt(c) if not isinstance(c, str) else c for c in r) + " |"
        for r in rows
    ]
    return "\n".join(lines)


def _mean_metrics(table: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    return {
        m: float(np.mean([row[m] for row in table.values()]))
        for m in next(iter(table.values()))
    }


def group_means(
    table: Mapping[str, Mapping[str, float]], groups: Mapping[str, str]
) -> dict[str, dict[str, float | int]]:
    """Mean metrics per group (`groups`: sample name -> group), sorted by group;
    `"frames"` counts the samples."""
    by: dict[str, dict[str, dict[str, float]]] = {}
    for name, row in table.items():
        by.setdefault(groups.get(name, "(none)"), {})[name] = row
    return {g: {"frames": len(r), **_mean_metrics(r)} for g, r in sorted(by.items())}


def _test_section(task, results, label_params, test, groups, key, metrics) -> list:
    """The report's test-split tables (see `write_report`)."""
    tables = {lab: evaluate(task, p, test, key=key) for lab, p in label_params.items()}
    means = {lab: _mean_metrics(t) for lab, t in tables.items()}
    metrics["test_metrics"] = tables
    metrics["test_metrics_mean"] = means
    columns = list(next(iter(means.values())))
    base = means["defaults"]["mse"]
    lines = [
        f"## Test split ({len(test)} frames, never fitted)",
        "",
        _table(
            ["params", *columns, "MSE cut vs defaults"],
            [
                [
                    lab,
                    *[means[lab][m] for m in columns],
                    "-"
                    if lab == "defaults"
                    else f"{1 - means[lab]['mse'] / base:+.1%}",
                ]
                for lab in means
            ],
        ),  # fmt: skip
        "",
        "Generalisation gap (loss on unseen frames minus train loss, the fit's "
        "loss; positive: worse off the train frames):",
        "",
    ]
    gaps = []
    for label, r in results.items():
        held = float(np.mean(r.heldout_loss)) if len(r.heldout_loss) else None
        # The MSE loss is the mean of the frames' MSE: the test column compares.
        test_mse = means[label]["mse"] if r.loss_name == "mse" else None
        gaps.append([
            label, r.loss,
            "-" if held is None else held, "-" if held is None else held - r.loss,
            "-" if test_mse is None else test_mse - r.loss,
        ])  # fmt: skip
    header = ["fit", "train loss", "held-out loss", "held-out gap", "test gap (MSE)"]
    lines += [_table(header, gaps), ""]
    if groups:
        per = {lab: group_means(t, groups) for lab, t in tables.items()}
        metrics["test_by_group"] = per
        lines += ["### Test MSE per family", "", _group_table(per, "family"), ""]
    labels = {n: n.split("@", 1)[1] for n in test if "@" in n}
    if labels and len(set(labels.values())) > 1:
        per = {lab: group_means(t, labels) for lab, t in tables.items()}
        metrics["test_by_label"] = per
        what = task.label_name
        lines += [f"### Test MSE per {what}", "", _group_table(per, what), ""]
    return lines


def _group_table(per: Mapping[str, Mapping[str, Mapping]], what: str) -> str:
    """Mean test MSE per group for the defaults and each fit, with the cut."""
    names = list(per["defaults"])
    labels = [lab for lab in per if lab != "defaults"]
    rows = []
    for g in names:
        d = per["defaults"][g]["mse"]
        row = [g, per["defaults"][g]["frames"], d]
        for lab in labels:
            f = per[lab][g]["mse"]
            row += [f, f"{1 - f / d:+.1%}" if d > 0 else "-"]
        rows.append(row)
    header = [what, "frames", "defaults MSE"]
    for lab in labels:
        header += [f"{lab} MSE", f"{lab} cut"]
    return _table(header, rows)


def _starts_section(label: str, r: FitResult) -> list[str]:
    """The starts of a multi-start fit, the winner marked."""
    fields = list(r.fields)
    rows = []
    for i, st in enumerate(r.starts):
        rows.append([
            f"{i}{' (best)' if i == r.best_start else ''}",
            *[_fmt(st["values0"][f]) for f in fields],
            *[_fmt(st["values"][f]) for f in fields],
            _fmt(st["train_loss"]),
            _fmt(st["val_loss"]) if math.isfinite(st["val_loss"]) else "-",
            st["steps"],
            st["result"],
        ])  # fmt: skip
    header = ["start", *[f"{f} (start)" for f in fields], *fields,
              "train loss", "val loss", "steps", "result"]  # fmt: skip
    by = "validation" if r.heldout_names else "training"
    return [
        f"### Starts of `{label}` (the best {by} loss wins)",
        "",
        _table(header, rows),
        "",
    ]


def write_report(
    out_dir: str | os.PathLike,
    task: Task | str,
    results: Mapping[str, FitResult],
    *,
    heldout: Mapping[str, Sample] | None = None,
    test: Mapping[str, Sample] | None = None,
    groups: Mapping[str, str] | None = None,
    key=None,
    max_maps: int = 4,
    overwrite: bool = False,
) -> Path:
    """Write the report of `results` (label -> FitResult) under `out_dir`.

    `test`: frames neither fitted nor used to choose anything (a dataset's
    test split): the report adds their metrics for the defaults and every fit,
    the cut against the defaults, and the generalisation gap (held-out or test
    loss minus train loss). `groups` (sample name -> group, e.g. the scene
    family) adds the test MSE per group.

    **Returns:** the path of `report.md`.
    """
    task = get_task(task)
    if not results:
        raise ValueError("results must hold at least one FitResult")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = ["report.md", "metrics.json", "loss.png"]
    files += [f"params_{label}.json" for label in results]
    if heldout:
        files.append("errors.png")
    existing = [f for f in files if (out / f).exists()]
    if existing and not overwrite:
        raise FileExistsError(
            f"{out} already holds {', '.join(existing)} (pass overwrite=True / --force)"
        )
    first = next(iter(results.values()))
    params0 = first.params0
    label_params = {"defaults": params0, **{k: r.params for k, r in results.items()}}

    for label, r in results.items():
        save_params(
            out / f"params_{label}.json", task, r.params, result=r, overwrite=True
        )
    _atomic_write(
        out / "loss.png",
        loss_figure(results, first.loss0, f"{task.name}: training loss"),
        overwrite=True,
    )

    metrics: dict = {"effect": task.name, "summary": task.summary, "fits": {}}
    for label, r in results.items():
        metrics["fits"][label] = {
            "solver": r.solver_name,
            "loss": r.loss_name,
            "fields": list(r.fields),
            "values0": r.values0,
            "values": r.values,
            "train_loss0": r.loss0,
            "train_loss": r.loss,
            "heldout_loss0": float(np.mean(r.heldout_loss0))
            if len(r.heldout_loss0)
            else None,
            "heldout_loss": float(np.mean(r.heldout_loss))
            if len(r.heldout_loss)
            else None,
            "evaluations": r.evaluations,
            "effect_evaluations": r.effect_evaluations,
            "steps": r.steps,
            "seconds": r.seconds,
            "first_evaluation_seconds": float(r.history[0, 2])
            if len(r.history)
            else None,
            "result": r.result,
            "devices": r.devices,
            "fitted_frames": r.fitted_frames,
            "val_history": r.val_history.tolist(),
            "starts": list(r.starts),
            "best_start": r.best_start,
            "train_frames": dict(
                zip(r.train_names, map(float, r.train_loss), strict=True)
            ),
            "heldout_frames": dict(
                zip(r.heldout_names, map(float, r.heldout_loss), strict=True)
            ),
        }

    lines = [
        f"# Fit report: {task.name}",
        "",
        task.summary,
        "",
        f"Training frames: {len(first.train_names)}; held-out frames: "
        f"{len(first.heldout_names)}. Loss: {first.loss_name}.",
        "",
        "## Fits",
        "",
    ]
    rows = [
        [
            "defaults",
            "-",
            _fmt(first.loss0),
            _fmt(float(np.mean(first.heldout_loss0)))
            if len(first.heldout_loss0)
            else "-",
            0,
            0,
            "-",
            "-",
            "-",
            "-",
        ]
    ]
    for label, r in results.items():
        rows.append(
            [
                label,
                r.solver_name,
                _fmt(r.loss),
                _fmt(float(np.mean(r.heldout_loss))) if len(r.heldout_loss) else "-",
                r.evaluations,
                r.effect_evaluations,
                r.steps,
                f"{r.seconds:.1f}",
                f"{r.history[0, 2]:.1f}" if len(r.history) else "-",
                r.result,
            ]
        )
    lines.append(
        _table(
            [
                "fit",
                "solver",
                "train loss",
                "held-out loss",
                "objective evals",
                "effect evals",
                "steps",
                "seconds",
                "first eval at (s)",
                "result",
            ],
            rows,
        )
    )
    lines += [
        "",
        "Effect evaluations count frames: one objective evaluation runs the "
        "effect once per training frame (its gradient or Jacobian comes with it "
        "for the gradient-based solvers). Seconds include compilation, most of "
        "which comes before the first evaluation.",
        "",
    ]
    lines += ["## Parameters", ""]
    fields = list(dict.fromkeys(f for r in results.values() for f in r.fields))
    prow = [
        ["defaults"] + [_fmt(float(np.asarray(getattr(params0, f)))) for f in fields]
    ]
    for label, r in results.items():
        prow.append(
            [label] + [_fmt(float(np.asarray(getattr(r.params, f)))) for f in fields]
        )
    lines += [_table(["fit", *fields], prow), ""]
    for label, r in results.items():
        if len(r.starts) > 1:
            lines += _starts_section(label, r)
    lines += ["## Training loss", "", "![loss](loss.png)", ""]
    if any(len(r.val_history) for r in results.values()):
        lines += [
            "Dotted: the validation loss after each step (it picks among starts "
            "and stops the fit early with patience).",
            "",
        ]

    if heldout:
        preds = {
            lab: predict(task, p, heldout, key=key) for lab, p in label_params.items()
        }
        tables = {
            lab: evaluate(task, p, heldout, key=key, predictions=preds[lab])
            for lab, p in label_params.items()
        }
        metrics["heldout_metrics"] = tables
        means = {lab: _mean_metrics(t) for lab, t in tables.items()}
        columns = list(next(iter(means.values())))
        metrics["heldout_metrics_mean"] = means
        lines += ["## Held-out metrics (mean over frames)", ""]
        lines.append(
            _table(
                ["params", *columns],
                [[lab, *[means[lab][m] for m in columns]] for lab in means],
            )
        )
        lines += [
            "",
            "MSE on linear values; PSNR (dB) and SSIM on "
            f"{'tonemapped (Reinhard + sRGB)' if task.tonemap else 'the [0, 1] maps'}"
            "; FLIP mean error (lower is better).",
            "",
        ]
        lines += ["### Per frame (MSE)", ""]
        names = list(heldout)
        lines.append(
            _table(
                ["frame", *label_params],
                [[n, *[tables[lab][n]["mse"] for lab in label_params]] for n in names],
            )
        )
        shown = names[:max_maps]
        refs = {n: np.asarray(heldout[n].target, np.float64) for n in shown}
        weights = {n: np.asarray(heldout[n].weight) for n in shown}
        _atomic_write(
            out / "errors.png",
            error_figure(shown, refs, preds, weights, task.tonemap),
            overwrite=True,
        )
        lines += ["", "## Held-out error maps", "", "![errors](errors.png)", ""]
    if test:
        lines += _test_section(task, results, label_params, test, groups, key, metrics)
    _atomic_write(out / "metrics.json", _json_bytes(metrics), overwrite=True)
    return _atomic_write(
        out / "report.md", ("\n".join(lines) + "\n").encode(), overwrite=True
    )
