"""Image metrics on host (numpy) arrays: per-value error maps and their summaries.

Every function takes `actual` and `reference` as float64 `h w c` arrays and a
boolean `h w` mask of the pixels to compare (all finite there), and returns a
`MetricResult`: the summary statistics and an error map for the diagnostics.
None of this is differentiable or jitted: it runs once per test on concrete data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from jaxtyping import ArrayLike, Float

#: The metrics `assert_image_close` knows, by `metric=` name.
METRICS = ("relative", "absolute", "mse", "psnr", "ssim", "flip")

#: Default floor of the relative-error denominator (see `relative_error`).
DEFAULT_EPS = 1e-2

#: Mitsuba's render-test defaults (`src/render/tests/test_renders.py`):
#: family-wise significance level 0.01 and 99.75 % of the pixels accepted.
DEFAULT_Z_LEVEL = 0.01
DEFAULT_ACCEPT_FRACTION = 0.9975

# A standard error of exactly zero (a pixel every sample agrees on: constant sky,
# fully occluded AO) would make z infinite for any float32 round-off. Such pixels
# are tested against this floor, relative to the value's magnitude (floored by
# `eps`): a few float32 ulps of accumulated round-off (~1e-6 relative) pass,
# anything larger is a real difference in a pixel that has no noise.
_SE_FLOOR_REL = 1e-6

_SSIM_WIN = 7  # scikit-image's default window; its mean skips a 3-pixel border


@dataclass(frozen=True)
class MetricResult:
    """One metric evaluated on one image pair.

    - `stats`: summary statistics by name (`"mean"`, `"max"`, `"psnr"`, ...).
    - `error_map`: per-value (`h w c`) or per-pixel (`h w`) error, NaN where
      the mask excludes a pixel; larger is worse.
    - `label`: what `error_map` holds, for plots.
    - `short`: a short name of the map's values, for messages.
    - `layers`: extra maps for the diagnostic error EXR (`name -> h w [c]`).
    - `notes`: lines for the failure message (clipping, worst pixel, ...).
    """

    stats: dict[str, float]
    error_map: np.ndarray
    label: str
    short: str = "error"
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


def _masked(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The values of the selected pixels, all channels, flattened."""
    return values[mask].ravel()


def _with_nan_outside(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.array(values, dtype=np.float64, copy=True)
    out[~mask] = np.nan
    return out


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) on values in [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def tonemap(
    image: Float[ArrayLike, "*shape"], *, mode: str | None = "reinhard"
) -> Float[np.ndarray, "*shape"]:
    """Map linear radiance to display values in [0, 1] (float64).

    What SSIM, PSNR and the diagnostic PNG see (`tonemap=` of
    `assert_image_close`):

    - `"reinhard"`: `x / (1 + x)` (negative values clipped to 0), then sRGB
      encoding: every HDR value keeps a distinct display value.
    - `"clip"`: clip to [0, 1], then sRGB encoding (what a display shows at
      exposure 1: highlights above 1 are lost).
    - `None`: no mapping; the data must already be in [0, 1] (AO, albedo),
      and is clipped to it.
    """
    x = np.asarray(image, dtype=np.float64)
    if mode is None:
        return np.clip(x, 0.0, 1.0)
    if mode == "reinhard":
        x = np.maximum(x, 0.0)
        return srgb_encode(x / (1.0 + x))
    if mode == "clip":
        return srgb_encode(x)
    raise ValueError(f"`tonemap` must be 'reinhard', 'clip' or None, got {mode!r}")


# -- pointwise metrics ------------------------------------------------------------


def relative_error(
    actual, reference, mask, *, eps: float = DEFAULT_EPS
) -> MetricResult:
    """Mitsuba's relative error `|a - r| / max(|r|, eps)`, per value.

    `eps` floors the denominator so that dark pixels are judged by absolute
    error `|a - r| / eps` instead of exploding (a reference of 0.001 against
    0.002 is 100 % relative error but invisible).
    """
    err = np.abs(actual - reference) / np.maximum(np.abs(reference), eps)
    values = _masked(err, mask)
    return MetricResult(
        stats={"mean": float(values.mean()), "max": float(values.max())},
        error_map=_with_nan_outside(err, mask),
        label=f"relative error |a - r| / max(|r|, {eps:g})",
        short="relative error",
    )


def absolute_error(actual, reference, mask) -> MetricResult:
    """Absolute error `|a - r|`, per value."""
    err = np.abs(actual - reference)
    values = _masked(err, mask)
    return MetricResult(
        stats={"mean": float(values.mean()), "max": float(values.max())},
        error_map=_with_nan_outside(err, mask),
        label="absolute error |a - r|",
        short="absolute error",
    )


def squared_error(actual, reference, mask) -> MetricResult:
    """Squared error `(a - r)^2` per value; `mean` is the MSE."""
    err = np.square(actual - reference)
    values = _masked(err, mask)
    return MetricResult(
        stats={"mean": float(values.mean()), "max": float(values.max())},
        error_map=_with_nan_outside(err, mask),
        label="squared error (a - r)^2",
        short="squared error",
    )


def psnr(
    actual, reference, mask, *, tonemap_mode: str | None = "reinhard"
) -> MetricResult:
    """PSNR in dB of the tonemapped images, with a data range of 1.

    Equal to `skimage.metrics.peak_signal_noise_ratio(tr, ta, data_range=1)` on
    the tonemapped images `tr`, `ta` when every pixel is selected; `inf` for
    identical images.
    """
    ta, tr = tonemap(actual, mode=tonemap_mode), tonemap(reference, mode=tonemap_mode)
    err = np.square(ta - tr)
    mse = float(_masked(err, mask).mean())
    value = math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)
    return MetricResult(
        stats={"psnr": value, "mse": mse},
        error_map=_with_nan_outside(err, mask),
        label=f"squared error of tonemapped images ({tonemap_mode})",
        short="tonemapped squared error",
    )


def ssim(
    actual, reference, mask, *, tonemap_mode: str | None = "reinhard"
) -> MetricResult:
    """Mean SSIM of the tonemapped images (scikit-image, 7x7 window, data range 1).

    With every pixel selected this equals
    `skimage.metrics.structural_similarity(ta, tr, data_range=1,
    channel_axis=-1)`: the mean of the SSIM map without its 3-pixel border.
    With a mask, the map is averaged over the selected pixels inside that
    border. The error map is `1 - SSIM`.
    """
    from skimage.metrics import structural_similarity

    h, w = actual.shape[:2]
    if h < _SSIM_WIN or w < _SSIM_WIN:
        raise ValueError(
            f"SSIM needs images of at least {_SSIM_WIN}x{_SSIM_WIN} pixels (its "
            f"{_SSIM_WIN}x{_SSIM_WIN} window), got {h}x{w}: use another metric"
        )
    ta, tr = tonemap(actual, mode=tonemap_mode), tonemap(reference, mode=tonemap_mode)
    _, ssim_map = structural_similarity(
        ta, tr, data_range=1.0, channel_axis=-1, full=True
    )
    pad = (_SSIM_WIN - 1) // 2
    inside = np.zeros((h, w), bool)
    inside[pad : h - pad, pad : w - pad] = True
    selected = mask & inside
    if not selected.any():
        raise ValueError(
            "SSIM: the mask selects no pixel inside the 3-pixel image border that "
            "SSIM's 7x7 window needs"
        )
    values = _masked(ssim_map, selected)
    return MetricResult(
        stats={"ssim": float(values.mean()), "min": float(values.min())},
        error_map=_with_nan_outside(1.0 - ssim_map, mask),
        label=f"1 - SSIM of tonemapped images ({tonemap_mode})",
        short="1 - SSIM",
    )


def flip(actual, reference, mask, *, mode: str = "HDR") -> MetricResult:
    """NVIDIA FLIP (`flip_evaluator.evaluate(reference, test, mode)`) per pixel.

    `mode="HDR"` takes linear radiance (negative values are clipped to 0: FLIP
    is defined on nonnegative images); `"LDR"` takes linear values in [0, 1]
    (clipped), passed with `inputsRGB=False` because ssfx images are linear.
    One-channel images are repeated to RGB; FLIP needs exactly 3 channels.
    """
    import flip_evaluator

    if mode not in ("HDR", "LDR"):
        # flip_evaluator calls sys.exit(1) on a bad mode string: check it here.
        raise ValueError(f"`flip_mode` must be 'HDR' or 'LDR', got {mode!r}")
    channels = actual.shape[-1]
    if channels == 1:
        actual = np.repeat(actual, 3, axis=-1)
        reference = np.repeat(reference, 3, axis=-1)
    elif channels != 3:
        # Checked by running flip_evaluator 1.7: (h, w, 1) and (h, w, 4) inputs
        # are accepted but read as if they had 3 channels (wrong values).
        raise ValueError(
            f"FLIP compares RGB images: got {channels} channels; pass "
            "`image[..., :3]` for RGBA or use another metric"
        )
    hi = np.inf if mode == "HDR" else 1.0
    notes = []
    for name, img in (("actual", actual), ("reference", reference)):
        clipped = int(np.count_nonzero((img < 0) | (img > hi)))
        if clipped:
            notes.append(
                f"FLIP {mode}: {clipped} values of the {name} clipped to [0, {hi:g}]"
            )
    a32 = np.ascontiguousarray(np.clip(actual, 0.0, hi), dtype=np.float32)
    r32 = np.ascontiguousarray(np.clip(reference, 0.0, hi), dtype=np.float32)
    error, _, _ = flip_evaluator.evaluate(
        r32, a32, mode, inputsRGB=False, applyMagma=False, computeMeanError=False
    )
    error = np.asarray(error, np.float64)[..., 0]
    values = error[mask]
    return MetricResult(
        stats={"mean": float(values.mean()), "max": float(values.max())},
        error_map=_with_nan_outside(error, mask),
        label=f"FLIP error ({mode})",
        short="FLIP error",
        notes=tuple(notes),
    )


# -- the statistical test ---------------------------------------------------------


def sidak_level(z_level: float, n_tests: int) -> float:
    """Per-test level so that `n_tests` independent tests reject with `z_level`.

    `1 - (1 - z_level)**(1 / n)`, computed without cancellation.
    """
    return -math.expm1(math.log1p(-z_level) / n_tests)


def z_test(
    actual,
    reference,
    mask,
    *,
    stderr_reference: np.ndarray | None,
    stderr_actual: np.ndarray | None,
    z_level: float = DEFAULT_Z_LEVEL,
    accept_fraction: float = DEFAULT_ACCEPT_FRACTION,
    eps: float = DEFAULT_EPS,
    dof_reference: float | None = None,
    dof_actual: float | None = None,
) -> MetricResult:
    """Per-value two-sided z-test of `actual == reference` given standard errors.

    `z = (a - r) / sqrt(se_a^2 + se_r^2)`; the p-value `2 * (1 - Phi(|z|))` of
    each value is compared with the Sidak level for the number of values tested
    (selected pixels x channels), so that an unbiased image has every value
    accepted with probability `1 - z_level`. A pixel is accepted when all its
    channels are; the test passes when at least `accept_fraction` of the
    selected pixels are accepted (as in Mitsuba's render tests).

    When a standard error is itself estimated from few samples (`data_gen`'s
    `stderr` layer comes from `passes` renders: `passes - 1` degrees of
    freedom), `z` follows Student's t, not the normal distribution, and normal
    p-values reject far too often in the tails that a Sidak level probes. With
    `dof_reference`/`dof_actual` the p-values come from Student's t with the
    Welch-Satterthwaite degrees of freedom of each value; `None` means exact
    (infinite degrees of freedom).
    """
    from scipy.stats import norm, t

    var_r = (
        np.zeros_like(reference)
        if stderr_reference is None
        else np.square(stderr_reference)
    )
    var_a = (
        np.zeros_like(reference) if stderr_actual is None else np.square(stderr_actual)
    )
    variance = var_r + var_a
    floor = _SE_FLOOR_REL * np.maximum(np.abs(reference), eps)
    se = np.maximum(np.sqrt(variance), floor)
    z = (actual - reference) / se
    n_pixels = int(np.count_nonzero(mask))
    n_tests = n_pixels * reference.shape[-1]
    level = sidak_level(z_level, n_tests)
    z_critical = float(norm.isf(level / 2.0))
    student = dof_reference is not None or dof_actual is not None
    if student:
        # Welch-Satterthwaite: nu = (v_a + v_r)^2 / (v_a^2 / nu_a + v_r^2 / nu_r).
        inv = np.zeros_like(variance)
        for var, dof in ((var_r, dof_reference), (var_a, dof_actual)):
            if dof is not None:
                inv = inv + np.square(var) / dof
        with np.errstate(divide="ignore", invalid="ignore"):
            nu = np.where(inv > 0, np.square(variance) / inv, np.inf)
        p = 2.0 * t.sf(np.abs(z), nu)
    else:
        # norm.sf keeps precision in the far tail where 1 - cdf would round to 0.
        p = 2.0 * norm.sf(np.abs(z))
    accepted_values = p > level
    accepted_pixels = np.all(accepted_values, axis=-1) & mask
    fraction = float(np.count_nonzero(accepted_pixels)) / n_pixels
    p_selected = p[mask]
    rejected = mask & ~accepted_pixels
    abs_z = _with_nan_outside(np.abs(z), mask)
    return MetricResult(
        stats={
            "accepted_fraction": fraction,
            "rejected_pixels": float(np.count_nonzero(rejected)),
            "min_p": float(p_selected.min()),
            "max_abs_z": float(np.nanmax(abs_z)),
            "sidak_level": level,
            "z_critical": z_critical,
            "mean_z": float(z[mask].mean()),
            # sum(z) / sqrt(n): N(0, 1) for an unbiased image (reported, not
            # tested): a uniform bias far below the per-value threshold shows here.
            "global_z": float(z[mask].sum() / math.sqrt(n_tests)),
            # Per channel, the summed difference over its summed variance:
            # ~N(0, 1) for an unbiased image with independent pixel errors. Unlike
            # sum(z), a few values with tiny estimated standard errors cannot
            # dominate it. The largest |.| over channels (tested by `bias_z_tol`).
            "bias_z": float(
                np.max(
                    np.abs((actual - reference)[mask].sum(0))
                    / np.sqrt(np.square(se)[mask].sum(0))
                )
            ),
            "min_dof": float(nu[mask].min()) if student else math.inf,
        },
        error_map=abs_z,
        label=(
            "|z| (Student t p-values)"
            if student
            else f"|z| (rejected above {z_critical:.2f})"
        ),
        short="|z|",
        layers={
            "z": _with_nan_outside(z, mask),
            "rejected": rejected.astype(np.float32),
        },
    )
