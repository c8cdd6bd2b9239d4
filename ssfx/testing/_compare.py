"""`compare_images` and `assert_image_close`: one image against its reference."""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from jaxtyping import ArrayLike, Shaped

from . import _metrics
from ._metrics import DEFAULT_ACCEPT_FRACTION, DEFAULT_EPS, DEFAULT_Z_LEVEL, METRICS

# Images are annotated without named dimensions on purpose: a shape, dtype or
# channel mismatch between `actual` and `reference` must reach this module's own
# message ("shape mismatch: actual ... vs reference ..."), not a runtime
# type-checker error raised before the function body runs.
Image = Shaped[ArrayLike, "..."]
PathLike = str | os.PathLike
#: An image: an array (numpy or jax, `h w` or `h w c`), an EXR path (top-level
#: channels), or `(path, layer)` for one layer of a multi-layer EXR.
ImageSource = Image | PathLike | tuple[PathLike, str]
Real = float | int | np.floating | np.integer

# metric -> tolerance keywords it takes, and the statistic each one bounds:
# (keyword, stat key in MetricResult.stats, description, "<=" or ">=").
_TOLERANCES: dict[str, tuple[tuple[str, str, str, str], ...]] = {
    "relative": (
        ("mean_tol", "mean", "mean relative error", "<="),
        ("max_tol", "max", "max relative error", "<="),
    ),
    "absolute": (
        ("mean_tol", "mean", "mean absolute error", "<="),
        ("max_tol", "max", "max absolute error", "<="),
    ),
    "mse": (
        ("mean_tol", "mean", "MSE", "<="),
        ("max_tol", "max", "max squared error", "<="),
    ),
    "flip": (
        ("mean_tol", "mean", "mean FLIP error", "<="),
        ("max_tol", "max", "max FLIP error", "<="),
    ),
    "psnr": (("min_value", "psnr", "PSNR (dB)", ">="),),
    "ssim": (("min_value", "ssim", "mean SSIM", ">="),),
}

_MAX_LISTED = 5  # pixel coordinates listed per non-finite problem


class ImageComparisonError(AssertionError):
    """An image that does not match its reference.

    Raised by `assert_image_close`; an `AssertionError`, so pytest reports a
    failed test. The message states the metric, the measured values, the
    tolerances and where the diagnostic files are.

    **Attributes:**

    - `comparison`: the `ImageComparison` (metrics, maps, problems).
    - `diagnostics`: the files written (`dict` kind -> `Path`), empty when
      none could be written.
    """

    def __init__(
        self, message: str, comparison: ImageComparison, diagnostics: dict[str, Path]
    ):
        super().__init__(message)
        self.comparison = comparison
        self.diagnostics = diagnostics


@dataclass(frozen=True)
class Check:
    """One tolerance applied to one statistic."""

    statistic: str
    value: float
    op: str  # "<=" or ">="
    tolerance: float
    tolerance_name: str
    passed: bool
    detail: str = ""

    def line(self, *, detail: bool = True) -> str:
        """`FAIL  mean relative error = 0.07 > mean_tol = 0.05 (detail)`."""
        verdict = "ok  " if self.passed else "FAIL"
        shown = self.op if self.passed else {"<=": ">", ">=": "<"}[self.op]
        text = (
            f"{verdict}  {self.statistic} = {_fmt(self.value)} {shown} "
            f"{self.tolerance_name} = {_fmt(self.tolerance)}"
        )
        return text + (f" ({self.detail})" if self.detail and detail else "")


@dataclass(frozen=True, eq=False)
class ImageComparison:
    """The outcome of `compare_images`.

    **Attributes:**

    - `passed`: every check passed and there was no structural problem.
    - `name`: the comparison's name (diagnostic file names).
    - `metric`: the metric name.
    - `problems`: structural problems (shape, channel count, dtype, NaN/inf);
      when there are any, no metric was computed.
    - `checks`: the tolerance checks, in order (`Check`: statistic, value,
      tolerance, passed).
    - `stats`: every statistic computed (`"relative.mean"`, `"z.min_p"`, ...).
    - `actual`, `reference`: the compared images, float64 `h w c` (as loaded,
      before masking), or `None` when they could not be loaded as images.
    - `mask`: the compared pixels, `h w` bool.
    - `error_map`, `error_label`: the failing (else first) check's error map
      (`h w` or `h w c`, NaN outside the mask) and what it holds.
    """

    passed: bool
    name: str
    metric: str
    description: str
    problems: tuple[str, ...] = ()
    checks: tuple[Check, ...] = ()
    stats: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    sources: dict[str, str] = field(default_factory=dict)
    actual: np.ndarray | None = None
    reference: np.ndarray | None = None
    mask: np.ndarray | None = None
    stderr: dict[str, np.ndarray] = field(default_factory=dict)
    error_map: np.ndarray | None = None
    error_label: str = ""
    error_layers: dict[str, np.ndarray] = field(default_factory=dict)

    def __repr__(self) -> str:
        checks = ", ".join(f"{c.statistic}={_fmt(c.value)}" for c in self.checks)
        state = "passed" if self.passed else "failed"
        what = "; ".join(self.problems) if self.problems else checks
        return f"ImageComparison({self.name!r}, {self.metric}, {state}: {what})"

    def summary(self) -> str:
        """The report without diagnostics: what was compared and how it went."""
        if self.problems:
            lines = [f"image {self.name!r} cannot be compared with its reference:"]
            lines += [f"  {p}" for p in self.problems]
        else:
            verdict = "matches" if self.passed else "differs from"
            lines = [f"image {self.name!r} {verdict} its reference: {self.description}"]
            lines += [f"  {c.line()}" for c in self.checks]
        lines += [f"  {n}" for n in self.notes]
        lines += [f"  {k}: {v}" for k, v in self.sources.items()]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def _fmt(x: float) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.4g}"


def _n(count: int, what: str) -> str:
    return f"{count} {what}" + ("" if count == 1 else "s")


def _fmt_values(v: np.ndarray) -> str:
    return "[" + ", ".join(_fmt(float(x)) for x in np.ravel(v)) + "]"


# -- loading ----------------------------------------------------------------------


def _describe(source) -> str:
    if isinstance(source, tuple):
        return f"{os.fspath(source[0])} (layer {source[1]!r})"
    if isinstance(source, str | os.PathLike):
        return os.fspath(source)
    return f"{type(source).__module__.split('.')[0]} array"


def _load(name: str, source) -> np.ndarray:
    """An image source as a numpy array (dtype and shape as given)."""
    from ssfx.io import read_image

    if isinstance(source, tuple):
        if len(source) != 2 or not isinstance(source[1], str):
            raise TypeError(f"`{name}`: a tuple must be (path, layer), got {source!r}")
        return read_image(source[0], layer=source[1])
    if isinstance(source, str | os.PathLike):
        return read_image(source)
    try:
        return np.asarray(source)
    except Exception as e:  # noqa: BLE001 (jax tracers and other non-arrays)
        raise TypeError(
            f"`{name}` must be a concrete array or an EXR path, got "
            f"{type(source).__name__}: {e}"
        ) from e


def _is_float(dtype: np.dtype) -> bool:
    import jax.numpy as jnp

    return bool(jnp.issubdtype(dtype, jnp.floating))


def _shape_problem(name: str, a: np.ndarray) -> str | None:
    if (
        a.ndim in (2, 3)
        and a.shape[0] > 0
        and a.shape[1] > 0
        and (a.ndim == 2 or a.shape[2] > 0)
    ):
        return None
    return (
        f"shape: {name} must be an image of shape (h, w) or (h, w, c), got "
        f"shape {a.shape}"
    )


def _as_hwc(a: np.ndarray) -> np.ndarray:
    return a[..., None] if a.ndim == 2 else a


def _dtype_problem(name: str, a: np.ndarray, other: str, other_dtype) -> str | None:
    if not _is_float(a.dtype):
        return (
            f"dtype mismatch: {name} is {a.dtype}, {other} is {other_dtype}; "
            "images must be floating point"
        )
    if a.dtype.itemsize < 4:
        return (
            f"dtype mismatch: {name} is {a.dtype}, {other} is {other_dtype}; "
            "half precision keeps ~3 digits: convert with .astype(np.float32) "
            "if that is intended"
        )
    return None


def _pixels(where: np.ndarray) -> str:
    rows, cols = np.nonzero(where)
    listed = ", ".join(
        f"(row {r}, col {c})"
        for r, c in zip(rows[:_MAX_LISTED], cols[:_MAX_LISTED], strict=True)
    )
    more = ", ..." if rows.size > _MAX_LISTED else ""
    return f"first at {listed}{more}"


def _nonfinite_problems(name: str, a: np.ndarray, mask: np.ndarray) -> list[str]:
    out = []
    nan = np.any(np.isnan(a), axis=-1) & mask
    if nan.any():
        out.append(f"{name} has {_n(int(nan.sum()), 'NaN pixel')} ({_pixels(nan)})")
    pos = np.any(np.isposinf(a), axis=-1) & mask
    neg = np.any(np.isneginf(a), axis=-1) & mask
    inf = pos | neg
    if inf.any():
        out.append(
            f"{name} has {_n(int(inf.sum()), 'inf pixel')} ({int(pos.sum())} +inf, "
            f"{int(neg.sum())} -inf; {_pixels(inf)})"
        )
    return out


def _check_real(
    name: str, value, *, low=None, high=None, low_open=False, high_open=False
) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"`{name}` must be a number, got {type(value).__name__}")
    v = float(value)
    bad = math.isnan(v)
    if low is not None:
        bad |= v < low or (low_open and v == low)
    if high is not None:
        bad |= v > high or (high_open and v == high)
    if bad:
        lo = "" if low is None else ("(" if low_open else "[") + f"{low}"
        hi = "" if high is None else f"{high}" + (")" if high_open else "]")
        raise ValueError(
            f"`{name}` must be in {lo or '(-inf'}, {hi or 'inf)'}, got {v}"
        )
    return v


def _sanitize_name(name: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "image"
    return cleaned[:80]


def _default_name(actual, reference) -> str:
    for source in (reference, actual):
        if isinstance(source, tuple):
            return Path(source[0]).stem + "_" + source[1]
        if isinstance(source, str | os.PathLike):
            return Path(source).stem
    return "image"


# -- comparison -------------------------------------------------------------------


def compare_images(
    actual: ImageSource,
    reference: ImageSource,
    *,
    metric: str = "relative",
    mean_tol: Real | None = None,
    max_tol: Real | None = None,
    min_value: Real | None = None,
    mask: Image | None = None,
    eps: Real = DEFAULT_EPS,
    stderr: ImageSource | Real | None = None,
    actual_stderr: ImageSource | Real | None = None,
    stderr_dof: Real | None = None,
    actual_stderr_dof: Real | None = None,
    z_level: Real = DEFAULT_Z_LEVEL,
    accept_fraction: Real = DEFAULT_ACCEPT_FRACTION,
    bias_z_tol: Real | None = None,
    tonemap: str | None = "reinhard",
    flip_mode: str = "HDR",
    name: str | None = None,
) -> ImageComparison:
    """Compare an image with its reference; never raises for a mismatch.

    The same arguments as `assert_image_close` (less `diagnostics_dir`);
    returns the `ImageComparison` instead of raising. Argument mistakes (an
    unknown metric, no tolerance, a non-boolean mask) raise `ValueError` or
    `TypeError`.
    """
    if metric not in METRICS:
        raise ValueError(
            f"`metric` must be one of {', '.join(METRICS)}; got {metric!r}"
        )
    given = {"mean_tol": mean_tol, "max_tol": max_tol, "min_value": min_value}
    accepted = {kw for kw, *_ in _TOLERANCES[metric]}
    wrong = [k for k, v in given.items() if v is not None and k not in accepted]
    if wrong:
        raise TypeError(
            f"metric {metric!r} takes {' and '.join(sorted(accepted))}, not "
            f"{', '.join(wrong)}"
            + (
                " (PSNR and SSIM grow with similarity: give the smallest accepted "
                "value as min_value)"
                if metric in ("psnr", "ssim")
                else ""
            )
        )
    for k in accepted:
        _check_real(k, given[k], low=None if k == "min_value" else 0.0)
    eps = _check_real("eps", eps, low=0.0, low_open=True)
    z_level = _check_real(
        "z_level", z_level, low=0.0, high=1.0, low_open=True, high_open=True
    )
    accept_fraction = _check_real(
        "accept_fraction", accept_fraction, low=0.0, high=1.0, low_open=True
    )
    bias_z_tol = _check_real("bias_z_tol", bias_z_tol, low=0.0, low_open=True)
    stderr_dof = _check_real("stderr_dof", stderr_dof, low=0.0, low_open=True)
    actual_stderr_dof = _check_real(
        "actual_stderr_dof", actual_stderr_dof, low=0.0, low_open=True
    )
    use_z = stderr is not None or actual_stderr is not None
    if not use_z and all(given[k] is None for k in accepted):
        raise ValueError(
            f"give a tolerance for metric {metric!r}: "
            f"{' and/or '.join(sorted(accepted))} (or `stderr=` for a z-test); "
            "tolerances are chosen per test, there are no defaults"
        )
    if tonemap not in ("reinhard", "clip", None):
        raise ValueError(
            f"`tonemap` must be 'reinhard', 'clip' or None, got {tonemap!r}"
        )
    if metric == "flip" and flip_mode not in ("HDR", "LDR"):
        raise ValueError(f"`flip_mode` must be 'HDR' or 'LDR', got {flip_mode!r}")
    name = _sanitize_name(
        name if name is not None else _default_name(actual, reference)
    )

    sources = {}
    for label, src in (("actual", actual), ("reference", reference)):
        if not isinstance(src, np.ndarray) and isinstance(
            src, str | os.PathLike | tuple
        ):
            sources[label] = _describe(src)
    a_raw = _load("actual", actual)
    r_raw = _load("reference", reference)

    def fail(problems, **kw) -> ImageComparison:
        return ImageComparison(
            passed=False,
            name=name,
            metric=metric,
            description="",
            problems=tuple(problems),
            sources=sources,
            **kw,
        )

    problems = [
        p
        for p in (_shape_problem("actual", a_raw), _shape_problem("reference", r_raw))
        if p
    ]
    if problems:
        return fail(problems)
    a, r = _as_hwc(a_raw), _as_hwc(r_raw)
    if a.shape[:2] != r.shape[:2]:
        return fail(
            [
                f"shape mismatch: actual {a_raw.shape} vs reference "
                f"{r_raw.shape} (height, width[, channels])"
            ]
        )
    if a.shape[2] != r.shape[2]:
        return fail(
            [
                f"channel-count mismatch: actual has {_n(a.shape[2], 'channel')} "
                f"{a_raw.shape}, reference has {r.shape[2]} {r_raw.shape}"
            ]
        )
    problems += [
        p
        for p in (
            _dtype_problem("actual", a, "reference", r.dtype),
            _dtype_problem("reference", r, "actual", a.dtype),
        )
        if p
    ]
    if problems:
        return fail(problems)
    h, w, c = r.shape

    if mask is None:
        m = np.ones((h, w), bool)
    else:
        m = _load("mask", mask)
        if m.dtype != np.bool_:
            raise TypeError(
                f"`mask` must be a boolean array (True = compare), got "
                f"dtype {m.dtype}; e.g. `coverage > 0`"
            )
        if m.ndim == 3 and m.shape[2] == 1:
            m = m[..., 0]
        if m.shape != (h, w):
            raise ValueError(
                f"`mask` must have shape {(h, w)} (height, width) like "
                f"the images, got {m.shape}"
            )
        if not m.any():
            raise ValueError("`mask` selects no pixel")
    a = a.astype(np.float64)
    r = r.astype(np.float64)

    se = {}
    for label, src in (("stderr", stderr), ("actual_stderr", actual_stderr)):
        if src is None:
            continue
        if isinstance(src, Real) and not isinstance(src, bool):
            s = np.full((h, w, c), float(src))
        else:
            s_raw = _load(label, src)
            if isinstance(src, str | os.PathLike | tuple):
                sources[label] = _describe(src)
            s = _as_hwc(s_raw) if s_raw.ndim in (2, 3) else s_raw
            if s.ndim != 3 or s.shape[:2] != (h, w) or s.shape[2] not in (1, c):
                problems.append(
                    f"shape mismatch: {label} {s_raw.shape} vs reference "
                    f"{r_raw.shape} (a standard error per pixel, or per "
                    "value)"
                )
                continue
            if not _is_float(s.dtype):
                problems.append(
                    f"dtype mismatch: {label} is {s.dtype}; standard "
                    "errors must be floating point"
                )
                continue
            s = np.broadcast_to(s.astype(np.float64), (h, w, c))
        problems += _nonfinite_problems(label, s, m)
        negative = np.any(s < 0, axis=-1) & m
        if negative.any():
            problems.append(
                f"{label} has {_n(int(negative.sum()), 'negative pixel')} "
                f"({_pixels(negative)})"
            )
        se[label] = s
    problems = (
        _nonfinite_problems("actual", a, m)
        + _nonfinite_problems("reference", r, m)
        + problems
    )
    if problems:
        nonfinite = ~np.isfinite(a).all(-1) * 1.0 + ~np.isfinite(r).all(-1) * 2.0
        return fail(
            problems,
            actual=a,
            reference=r,
            mask=m,
            stderr=se,
            error_map=np.where(m, nonfinite, np.nan),
            error_label="non-finite: 1 actual, 2 reference, 3 both",
        )

    # Outside the mask, both images take the reference's values (non-finite ones
    # zeroed), so that windowed metrics (SSIM, FLIP) see no difference there.
    r_cmp = np.where(m[..., None], r, np.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0))
    a_cmp = np.where(m[..., None], a, r_cmp)
    se_cmp = {k: np.where(m[..., None], v, 0.0) for k, v in se.items()}

    results: list[tuple[str, _metrics.MetricResult]] = []
    checks: list[Check] = []
    failing: list[str] = []  # result keys with a failed check, in order
    notes: list[str] = []
    stats: dict[str, float] = {}
    if any(given[k] is not None for k in accepted):
        if metric == "relative":
            res = _metrics.relative_error(a_cmp, r_cmp, m, eps=eps)
            description = f"relative error (eps={eps:g})"
        elif metric == "absolute":
            res = _metrics.absolute_error(a_cmp, r_cmp, m)
            description = "absolute error"
        elif metric == "mse":
            res = _metrics.squared_error(a_cmp, r_cmp, m)
            description = "squared error"
        elif metric == "psnr":
            res = _metrics.psnr(a_cmp, r_cmp, m, tonemap_mode=tonemap)
            description = f"PSNR of tonemapped images ({tonemap}, data range 1)"
        elif metric == "ssim":
            res = _metrics.ssim(a_cmp, r_cmp, m, tonemap_mode=tonemap)
            description = f"SSIM of tonemapped images ({tonemap}, data range 1)"
        else:
            res = _metrics.flip(a_cmp, r_cmp, m, mode=flip_mode)
            description = f"FLIP ({flip_mode})"
        results.append((metric, res))
        stats.update({f"{metric}.{k}": v for k, v in res.stats.items()})
        notes += res.notes
        for kw, key, what, op in _TOLERANCES[metric]:
            tol = given[kw]
            if tol is None:
                continue
            value = res.stats[key]
            ok = value <= tol if op == "<=" else value >= tol
            checks.append(Check(what, value, op, float(tol), kw, bool(ok)))
            if not ok and metric not in failing:
                failing.append(metric)
        descriptions = [description]
    else:
        descriptions = []
    if use_z:
        res = _metrics.z_test(
            a_cmp,
            r_cmp,
            m,
            stderr_reference=se_cmp.get("stderr"),
            stderr_actual=se_cmp.get("actual_stderr"),
            z_level=z_level,
            accept_fraction=accept_fraction,
            eps=eps,
            dof_reference=stderr_dof if "stderr" in se else None,
            dof_actual=actual_stderr_dof if "actual_stderr" in se else None,
        )
        results.append(("z", res))
        stats.update({f"z.{k}": v for k, v in res.stats.items()})
        s = res.stats
        which = " + ".join(
            x
            for x, k in (("reference", "stderr"), ("actual", "actual_stderr"))
            if k in se
        )
        threshold = (
            f"Student t, >= {s['min_dof']:.3g} dof"
            if math.isfinite(s["min_dof"])
            else f"|z| > {s['z_critical']:.3g}"
        )
        detail = (
            f"{int(s['rejected_pixels'])} of {int(m.sum())} pixels rejected at Sidak "
            f"level {s['sidak_level']:.3g} ({threshold}) for "
            f"z_level={z_level:g}; min p = {s['min_p']:.3g}, mean z = "
            f"{s['mean_z']:+.3g}, sum(z)/sqrt(n) = {s['global_z']:+.3g}"
        )
        fraction = s["accepted_fraction"]
        checks.append(
            Check(
                "accepted pixel fraction",
                fraction,
                ">=",
                accept_fraction,
                "accept_fraction",
                fraction >= accept_fraction,
                detail,
            )
        )
        if fraction < accept_fraction:
            failing.append("z")
        if bias_z_tol is not None:
            ok = s["bias_z"] <= bias_z_tol
            checks.append(
                Check(
                    "max over channels |sum(a - r)| / sqrt(sum(se^2)) (uniform bias)",
                    s["bias_z"],
                    "<=",
                    float(bias_z_tol),
                    "bias_z_tol",
                    ok,
                )
            )
            if not ok and "z" not in failing:
                failing.append("z")
        descriptions.append(f"z-test with the standard error of the {which}")

    passed = all(ch.passed for ch in checks)
    # The error map shown is the first failing check's metric (else the first).
    shown_key = failing[0] if failing else results[0][0]
    shown = dict(results)[shown_key]
    err = shown.error_map
    if not passed:
        per_pixel = (
            err if err.ndim == 2 else np.where(np.isnan(err), -np.inf, err).max(axis=-1)
        )
        per_pixel = np.where(m & ~np.isnan(per_pixel), per_pixel, -np.inf)
        i, j = np.unravel_index(int(np.argmax(per_pixel)), per_pixel.shape)
        shown_err = _fmt_values(err[i, j]) if err.ndim == 3 else _fmt(float(err[i, j]))
        notes.append(
            f"worst pixel (row {i}, col {j}): actual {_fmt_values(a[i, j])}, "
            f"reference {_fmt_values(r[i, j])}, {shown.short} {shown_err}"
        )
    n_sel = int(m.sum())
    coverage = (
        f"{n_sel} pixels" if mask is None else f"{n_sel} of {h * w} pixels (mask)"
    )
    description = f"{' and '.join(descriptions)} over {coverage} x {c} channels"
    layers = {k: v for _, res in results for k, v in res.layers.items()}
    for key, res in results:
        if key != shown_key:
            layers[key] = res.error_map
    return ImageComparison(
        passed=passed,
        name=name,
        metric=metric,
        description=description,
        checks=tuple(checks),
        stats=stats,
        notes=tuple(notes),
        sources=sources,
        actual=a,
        reference=r,
        mask=m,
        stderr=se,
        error_map=err,
        error_label=shown.label,
        error_layers=layers,
    )


def assert_image_close(
    actual: ImageSource,
    reference: ImageSource,
    *,
    metric: str = "relative",
    mean_tol: Real | None = None,
    max_tol: Real | None = None,
    min_value: Real | None = None,
    mask: Image | None = None,
    eps: Real = DEFAULT_EPS,
    stderr: ImageSource | Real | None = None,
    actual_stderr: ImageSource | Real | None = None,
    stderr_dof: Real | None = None,
    actual_stderr_dof: Real | None = None,
    z_level: Real = DEFAULT_Z_LEVEL,
    accept_fraction: Real = DEFAULT_ACCEPT_FRACTION,
    bias_z_tol: Real | None = None,
    tonemap: str | None = "reinhard",
    flip_mode: str = "HDR",
    diagnostics_dir: PathLike | None = None,
    name: str | None = None,
) -> ImageComparison:
    """Assert that an image is within tolerance of its reference.

    Modelled on Mitsuba's tests: a per-test threshold on the mean and max of a
    relative error, diagnostic images on failure, and (with standard errors) a
    per-pixel z-test.

    **Arguments:**

    - `actual`, `reference`: `h w` or `h w c` arrays (numpy or jax, float32 or
      float64), EXR paths, or `(path, layer)` for a layer of a multi-layer EXR
      (read with `ssfx.io.read_image`). `h w` and `h w 1` are the same image.
    - `metric`: what `mean_tol`/`max_tol`/`min_value` bound:
        - `"relative"`: `|a - r| / max(|r|, eps)` per value; `mean_tol` on its
          mean, `max_tol` on its max (Mitsuba's test metric).
        - `"absolute"`: `|a - r|`; `mean_tol`, `max_tol`.
        - `"mse"`: `(a - r)^2`; `mean_tol` on the MSE, `max_tol` on the largest
          squared error.
        - `"psnr"`: PSNR in dB of the tonemapped images (data range 1);
          `min_value` is the smallest accepted PSNR.
        - `"ssim"`: mean SSIM (scikit-image, 7x7 window, `channel_axis=-1`) of
          the tonemapped images (data range 1); `min_value` is the smallest
          accepted SSIM. Images must be at least 7x7 (else `ValueError`).
        - `"flip"`: NVIDIA FLIP (`flip_evaluator`, `flip_mode` `"HDR"` for
          linear radiance or `"LDR"` for linear [0, 1] values); `mean_tol`,
          `max_tol` on its per-pixel error in [0, 1]. RGB or one channel.
    - `mean_tol`, `max_tol`, `min_value`: the tolerances; at least one is
      needed unless a standard error is given. There are no defaults:
      thresholds are a per-test decision (Mitsuba keeps one per scene).
    - `mask`: `h w` boolean, True where pixels are compared (e.g.
      `coverage > 0`); NaN/inf outside it are ignored.
    - `eps`: floor of the relative error's denominator, in image units. The
      default 1e-2 judges pixels darker than 1 % of unit white by absolute
      error (`|a - r| / 0.01`): their relative error would say nothing
      visible (an 8-bit sRGB step at linear 0.01 is ~6e-4). It is between
      the floors in Mitsuba's tests (2e-2 for images, 1e-3 for gradients).
    - `stderr`: the reference's per-pixel standard error (`h w`, `h w 1` or
      `h w c` array, path, `(path, layer)`, or one number for all pixels);
      turns on the z-test below.
    - `actual_stderr`: the same for `actual` (a noisy effect, e.g. stochastic
      AO); either one is enough for the z-test.
    - `stderr_dof`, `actual_stderr_dof`: degrees of freedom of those standard
      errors when they are estimates (`passes - 1` for `data_gen`'s `stderr`
      layers, `passes` is in `meta.json`); the p-values then come from
      Student's t (Welch-Satterthwaite). `None`: exact, normal p-values (as in
      Mitsuba, whose variances come from thousands of samples).
    - `z_level`: family-wise significance level of the z-test (0.01 as in
      Mitsuba); each value's two-sided p-value of
      `z = (a - r) / sqrt(se_a^2 + se_r^2)` is compared with the Sidak level
      `1 - (1 - z_level)^(1 / n)`, `n` = compared pixels x channels.
    - `accept_fraction`: the z-test passes when at least this fraction of the
      compared pixels has every channel accepted (0.9975 as in Mitsuba).
    - `bias_z_tol`: with a z-test, also require, for every channel,
      `|sum(a - r)| / sqrt(sum(se_a^2 + se_r^2)) <= bias_z_tol` over the
      compared pixels. The per-pixel test cannot see a small uniform bias (a
      render 10% too bright passes it at 64 spp); this statistic is ~N(0, 1)
      when the image is unbiased and its pixel errors independent (independent
      renders; not filtered effects, whose errors are correlated), and grows
      with sqrt(n) under a bias. 4.5 keeps false alarms near 1e-5.
    - `tonemap`: display mapping for SSIM, PSNR and the PNG: `"reinhard"`
      (`x / (1 + x)` then sRGB), `"clip"` (clip to [0, 1] then sRGB) or `None`
      (data already in [0, 1]).
    - `flip_mode`: `"HDR"` or `"LDR"` (FLIP only).
    - `diagnostics_dir`: where the files go on failure; default: the running
      test's folder under `--ssfx-diagnostics` or pytest's temporary folder,
      or `./.ssfx-diagnostics` outside pytest.
    - `name`: stem of the diagnostic files; default the reference's file name
      (else `"image"`).

    **Returns:** the `ImageComparison` when the image passes.

    **Raises:** `ImageComparisonError` (an `AssertionError`) when it does not,
    or when shapes, channel counts or dtypes differ or compared pixels are NaN
    or inf (reported as such, never as a numeric failure). On failure it writes
    `<name>_actual.exr`, `<name>_reference.exr`, `<name>_error.exr` (through
    `ssfx.io.write_image`), `<name>.png` (actual | reference | error heat map)
    and `<name>.json` into the diagnostics folder, replacing earlier ones.
    `ValueError`/`TypeError` for argument mistakes; `ssfx.io.ExrError` for an
    unreadable EXR.
    """
    __tracebackhide__ = True  # pytest shows the caller's line, not this function
    comparison = compare_images(
        actual,
        reference,
        metric=metric,
        mean_tol=mean_tol,
        max_tol=max_tol,
        min_value=min_value,
        mask=mask,
        eps=eps,
        stderr=stderr,
        actual_stderr=actual_stderr,
        stderr_dof=stderr_dof,
        actual_stderr_dof=actual_stderr_dof,
        z_level=z_level,
        accept_fraction=accept_fraction,
        bias_z_tol=bias_z_tol,
        tonemap=tonemap,
        flip_mode=flip_mode,
        name=name,
    )
    if comparison.passed:
        return comparison
    from ._context import default_diagnostics_dir
    from ._diagnostics import write_diagnostics

    folder = Path(diagnostics_dir) if diagnostics_dir is not None else None
    message = comparison.summary()
    written: dict[str, Path] = {}
    try:
        if folder is None:
            folder = default_diagnostics_dir()
        written = write_diagnostics(comparison, folder, tonemap=tonemap)
    except Exception as e:  # noqa: BLE001 (never hide the failure behind this)
        message += (
            f"\ndiagnostics could not be written to {folder}: {type(e).__name__}: {e}"
        )
    else:
        if written:
            message += "\n" + _describe_written(written)
    raise ImageComparisonError(message, comparison, written)


def _describe_written(written: dict[str, Path]) -> str:
    folder = next(iter(written.values())).parent
    lines = [f"diagnostics in {folder}/:"]
    if "png" in written:
        lines.append(f"  {written['png'].name}  (actual | reference | error)")
    exrs = [written[k].name for k in ("actual", "reference", "error") if k in written]
    if exrs:
        lines.append(f"  {', '.join(exrs)}")
    if "json" in written:
        lines.append(f"  {written['json'].name}  (statistics)")
    return "\n".join(lines)
