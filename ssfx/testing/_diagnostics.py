"""Diagnostic files for a failed comparison: EXRs, a side-by-side PNG, a summary.

Files (all replaced when they exist; the folder is created):

- `<name>_actual.exr`, `<name>_reference.exr`: the compared images as loaded
  (float32), with a `stderr` layer when a standard error was given.
- `<name>_error.exr`: the error map of the failing metric (per value where the
  metric has one, else per pixel), with extra layers: `z` and `rejected` for the
  z-test, the other metric's map, `mask` (1 = compared) when a mask was given.
- `<name>.png`: actual | reference | error heat map with a colorbar; images are
  tonemapped as for SSIM, masked-out pixels are grey in the heat map.
- `<name>.json`: the checks, statistics and problems, for CI dashboards.

Images with 1, 3 or 4 channels are written as `Y`, `RGB` or `RGBA`; any other
channel count as channel 0 in `Y` plus layers `channel1`, `channel2`, ...
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ._metrics import tonemap as _tonemap


def _split(
    name: str | None, image: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """`image` as something `write_image` takes: (top level, extra layers)."""
    image = np.asarray(image, np.float32)
    if image.ndim == 2 or image.shape[-1] in (3, 4):
        return image, {}
    if image.shape[-1] == 1:
        return image[..., 0], {}
    prefix = f"{name}_" if name else ""
    extra = {f"{prefix}channel{k}": image[..., k] for k in range(1, image.shape[-1])}
    return image[..., 0], extra


def _layers(maps: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, image in maps.items():
        top, extra = _split(name, image)
        out[name] = top
        out.update(extra)
    return out


def _write_exr(path: Path, image: np.ndarray, layers: dict[str, np.ndarray]) -> Path:
    from ssfx.io import write_image

    top, extra = _split(None, image)
    all_layers = {**extra, **_layers(layers)}
    return write_image(path, top, layers=all_layers or None, overwrite=True)


def _display(image: np.ndarray, mode: str | None) -> tuple[np.ndarray, str | None]:
    """An `imshow`-ready image in [0, 1] and its colormap (None for RGB)."""
    shown = _tonemap(
        np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0),
        mode=mode if mode is not None else "clip",
    )
    c = shown.shape[-1]
    if c in (3, 4):
        return shown[..., :3], None
    return shown.mean(axis=-1), "gray"


def _per_pixel(error: np.ndarray) -> np.ndarray:
    if error.ndim == 2:
        return error
    worst = np.where(np.isnan(error), -np.inf, error).max(axis=-1)
    return np.where(np.isneginf(worst), np.nan, worst)


def _write_png(path: Path, comparison, mode: str | None) -> Path:
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: no global backend or state

    h, w = comparison.reference.shape[:2]
    panel_w = 4.0
    panel_h = min(max(panel_w * h / w, 1.5), 8.0)
    fig = Figure(figsize=(3 * panel_w + 1.2, panel_h + 1.1), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, image, title in (
        (axes[0], comparison.actual, "actual"),
        (axes[1], comparison.reference, "reference"),
    ):
        shown, cmap = _display(image, mode)
        ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_title(f"{title} (tonemap: {mode or 'clip'})", fontsize=9)
    error = _per_pixel(np.asarray(comparison.error_map, np.float64))
    finite = error[np.isfinite(error)]
    vmax = float(np.percentile(finite, 99.0)) if finite.size else 1.0
    top = float(finite.max()) if finite.size else 1.0
    if vmax <= 0.0:
        vmax = top if top > 0.0 else 1.0
    clipped = top > vmax * (1.0 + 1e-6)
    cmap = matplotlib.colormaps["magma"].with_extremes(bad="#808080")  # masked out
    im = axes[2].imshow(
        np.where(np.isfinite(error), error, np.nan),
        cmap=cmap,
        vmin=0.0,
        vmax=vmax,
        interpolation="nearest",
    )
    label = comparison.error_label
    if comparison.error_map.ndim == 3 and comparison.error_map.shape[-1] > 1:
        label += ", max over channels"
    axes[2].set_title("error", fontsize=9)
    bar = fig.colorbar(
        im, ax=axes[2], extend="max" if clipped else "neither", shrink=0.9
    )
    bar.set_label(
        label
        + (
            f"\n(scale clipped at the 99th percentile; max {top:.3g})"
            if clipped
            else ""
        ),
        fontsize=8,
    )
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    failed = [c.line(detail=False) for c in comparison.checks if not c.passed]
    headline = (
        failed[0] if failed else (comparison.problems[0] if comparison.problems else "")
    )
    fig.suptitle(f"{comparison.name}: {headline}", fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def _summary(comparison) -> dict:
    return _jsonable(
        {
            "name": comparison.name,
            "passed": comparison.passed,
            "metric": comparison.metric,
            "description": comparison.description,
            "problems": list(comparison.problems),
            "checks": [
                {
                    "statistic": c.statistic,
                    "value": c.value,
                    "op": c.op,
                    "tolerance": c.tolerance,
                    "tolerance_name": c.tolerance_name,
                    "passed": c.passed,
                    "detail": c.detail,
                }
                for c in comparison.checks
            ],
            "stats": dict(comparison.stats),
            "notes": list(comparison.notes),
            "sources": dict(comparison.sources),
        }
    )


def write_diagnostics(
    comparison, folder: Path, *, tonemap: str | None
) -> dict[str, Path]:
    """Write the diagnostic files of a failed comparison into `folder`.

    **Returns:** kind (`"actual"`, `"reference"`, `"error"`, `"png"`, `"json"`)
    -> path written. Nothing but the JSON summary when the images could not be
    loaded as images (shape or dtype problems).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = comparison.name
    written: dict[str, Path] = {}
    if comparison.actual is not None and comparison.reference is not None:
        se = comparison.stderr
        written["actual"] = _write_exr(
            folder / f"{stem}_actual.exr",
            comparison.actual,
            {"stderr": se["actual_stderr"]} if "actual_stderr" in se else {},
        )
        written["reference"] = _write_exr(
            folder / f"{stem}_reference.exr",
            comparison.reference,
            {"stderr": se["stderr"]} if "stderr" in se else {},
        )
        if comparison.error_map is not None:
            layers = dict(comparison.error_layers)
            if comparison.mask is not None and not comparison.mask.all():
                layers["mask"] = comparison.mask.astype(np.float32)
            written["error"] = _write_exr(
                folder / f"{stem}_error.exr", comparison.error_map, layers
            )
            written["png"] = _write_png(folder / f"{stem}.png", comparison, tonemap)
    path = folder / f"{stem}.json"
    path.write_text(json.dumps(_summary(comparison), indent=2) + "\n")
    written["json"] = path
    return written
