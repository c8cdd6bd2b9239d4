"""Frames on disk -> `Sample`s, and the evaluation metrics of fitted parameters."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from jaxtyping import PRNGKeyArray

from ._fit import _predict, stack_samples
from ._task import Sample, Task, get_task

#: Evaluation metrics, in table order. MSE on the linear values; PSNR and SSIM
#: on the tonemapped images (data range 1); FLIP (NVIDIA's perceptual error).
METRICS = ("mse", "psnr", "ssim", "flip")


def find_frames(folders: Sequence[str | os.PathLike]) -> list[Path]:
    """Frame folders (holding `gbuffer.exr`) under each of `folders`, sorted.

    A folder may be a frame itself, a scene folder of `frame_*` folders, or
    any folder above them (the whole output of `ssfx render all`).
    """
    out: list[Path] = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise ValueError(f"{folder} is not a folder of rendered frames")
        if (folder / "gbuffer.exr").is_file():
            found = [folder]
        else:
            found = sorted(p.parent for p in folder.rglob("gbuffer.exr"))
        if not found:
            raise ValueError(
                f"{folder} holds no rendered frame (no gbuffer.exr below it); "
                "render one with `ssfx render`"
            )
        out.extend(found)
    if len(set(out)) != len(out):
        raise ValueError("the same frame folder is given twice")
    return out


def _frame_name(path: Path) -> str:
    return (
        f"{path.parent.name}/{path.name}"
        if path.name.startswith("frame_")
        else path.name
    )


def load_frames(
    task: Task | str, folders: Sequence[str | os.PathLike]
) -> dict[str, Sample]:
    """Every `Sample` the task makes of the frames under `folders`, by name.

    Names are `scene/frame_0000`, with `@label` for tasks that make several
    samples of a frame (AO: one per reference radius, `@r0.5`).
    """
    task = get_task(task)
    samples: dict[str, Sample] = {}
    for path in find_frames(folders):
        loaded = task.load(path)
        base = _frame_name(path)
        if isinstance(loaded, Mapping):
            items = {f"{base}@{k}": v for k, v in loaded.items()}
        elif isinstance(loaded, Sequence) and not isinstance(loaded, Sample):
            items = (
                {base: loaded[0]}
                if len(loaded) == 1
                else {f"{base}#{i}": s for i, s in enumerate(loaded)}
            )
        else:
            raise TypeError(
                f"task {task.name!r}: load must return a list or dict of Samples, "
                f"got {type(loaded).__name__}"
            )
        # A frame may make no sample (TAA: frames before a full window).
        for name, s in items.items():
            if name in samples:
                raise ValueError(f"two frames are both called {name!r}")
            samples[name] = s
    if not samples:
        raise ValueError(
            f"task {task.name!r} made no sample of the frames under "
            f"{', '.join(map(str, folders))}"
        )
    return samples


def predict(
    task: Task | str, params: eqx.Module, samples: Mapping[str, Sample], *, key=None
) -> dict[str, np.ndarray]:
    """The effect's output on every sample (numpy), by name."""
    task = get_task(task)
    key = jax.random.key(0) if key is None else key
    names, batch = stack_samples(samples, "data")
    pred = eqx.filter_jit(_predict)(task.apply, params, batch.inputs, key)
    pred = np.asarray(pred, np.float64)
    return {n: pred[i] for i, n in enumerate(names)}


def evaluate(
    task: Task | str,
    params: eqx.Module,
    samples: Mapping[str, Sample],
    *,
    key: PRNGKeyArray | None = None,
    metrics: Sequence[str] = METRICS,
    predictions: Mapping[str, np.ndarray] | None = None,
) -> dict[str, dict[str, float]]:
    """Per-sample metrics of `params` against the references: `{name: {metric: v}}`.

    Pixels with weight 0 are left out. PSNR and SSIM see the task's tonemap
    (`Task.tonemap`); FLIP runs in LDR mode for [0, 1] maps, HDR otherwise.
    The task's `diagnostics` (if any) are added to every row. `predictions`
    (from `predict`, same params) saves running the effect again.
    """
    from ..testing import _metrics as M

    task = get_task(task)
    unknown = [m for m in metrics if m not in METRICS]
    if unknown:
        raise ValueError(f"metrics must be among {', '.join(METRICS)}, got {unknown}")
    preds = (
        predict(task, params, samples, key=key) if predictions is None else predictions
    )
    out: dict[str, dict[str, float]] = {}
    for name, s in samples.items():
        a = preds[name]
        r = np.asarray(s.target, np.float64)
        if a.ndim == 2:
            a, r = a[..., None], r[..., None]
        mask = np.asarray(s.weight) > 0
        row: dict[str, float] = {}
        if "mse" in metrics:
            row["mse"] = float(M.squared_error(a, r, mask).stats["mean"])
        if "psnr" in metrics:
            row["psnr"] = float(
                M.psnr(a, r, mask, tonemap_mode=task.tonemap).stats["psnr"]
            )
        if "ssim" in metrics:
            row["ssim"] = float(
                M.ssim(a, r, mask, tonemap_mode=task.tonemap).stats["ssim"]
            )
        if "flip" in metrics:
            mode = "LDR" if task.tonemap is None else "HDR"
            row["flip"] = float(M.flip(a, r, mask, mode=mode).stats["mean"])
        out[name] = row
    if task.diagnostics is not None:
        key = jax.random.key(0) if key is None else key
        names, batch = stack_samples(samples, "data")
        extra = eqx.filter_jit(
            lambda p, x, k: jax.vmap(task.diagnostics, in_axes=(None, 0, None))(p, x, k)
        )(params, batch.inputs, key)
        for m, values in extra.items():
            for i, name in enumerate(names):
                out[name][m] = float(values[i])
    return out
