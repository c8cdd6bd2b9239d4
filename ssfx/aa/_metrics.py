"""Temporal stability: flicker between consecutive frames of a static region.

A TAA tuned only for per-frame error can trade ghosting for flicker (a large
`alpha` follows each jittered frame, so edges crawl from frame to frame while
each frame alone is close to its reference). `flicker` measures that crawl:
the mean absolute change of perceptual luma between consecutive outputs, over
pixels where the ground truth itself does not change (`static_mask`), so that
every change counted is the method's own.

`flicker_map` is the per-pixel change behind it, optionally smoothed at 0
(`sqrt(d^2 + s^2) - s`, Charbonnier) so that a loss built on it has a
gradient everywhere: the smoothed change lies within `s` below the absolute
change, so a mean of it is within `s` of `flicker`.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._checks import Real, check_floating, check_shape
from .._safe import safe_div
from ._color import perceptual_luma


def static_mask(
    references: Float[ArrayLike, "n h w 3"], *, tolerance: Real = 0.01
) -> Float[Array, "m h w"]:
    """1.0 where the reference's perceptual luma changes by at most `tolerance`.

    Entry `t` compares frames `t` and `t + 1`: under a moving camera the
    static region is where the image happens not to change (flat shading, far
    background), and any change of an output there is flicker.
    """
    references = jnp.asarray(references)
    check_floating("references", references)
    check_shape("references", references, (None, None, None, 3), "(n, h, w, 3)")
    if references.shape[0] < 2:
        raise ValueError(
            f"`references` must hold at least 2 frames, got {references.shape[0]}"
        )
    lum = perceptual_luma(references)
    return (jnp.abs(lum[1:] - lum[:-1]) <= tolerance).astype(lum.dtype)


def _check_frames(frames):
    frames = jnp.asarray(frames)
    check_floating("frames", frames)
    check_shape("frames", frames, (None, None, None, 3), "(n, h, w, 3)")
    if frames.shape[0] < 2:
        raise ValueError(f"`frames` must hold at least 2 frames, got {frames.shape[0]}")
    return frames


def _check_smoothing(smoothing) -> float:
    ok = isinstance(smoothing, int | float) and not isinstance(smoothing, bool)
    if not ok or not math.isfinite(smoothing) or smoothing < 0:
        raise ValueError(
            f"`smoothing` must be a finite number >= 0 (perceptual-luma units), "
            f"got {smoothing!r}"
        )
    return float(smoothing)


def flicker_map(
    frames: Float[ArrayLike, "n h w 3"], *, smoothing: Real = 0.0
) -> Float[Array, "m h w"]:
    """Per pixel, the perceptual-luma change between consecutive frames.

    **Arguments:**

    - `frames`: `(n, h, w, 3)` outputs, linear RGB, `n >= 2`.
    - `smoothing`: `s >= 0` in perceptual-luma units (a Python number). 0
      gives `|d|` (a kink at `d = 0`); `s > 0` gives `sqrt(d^2 + s^2) - s`,
      smooth everywhere, quadratic below `s` and within `s` below `|d|`.

    **Returns:** `(n - 1, h, w)`; entry `t` compares frames `t` and `t + 1`.
    """
    frames = _check_frames(frames)
    smoothing = _check_smoothing(smoothing)
    lum = perceptual_luma(frames)
    d = lum[1:] - lum[:-1]
    if smoothing == 0.0:
        return jnp.abs(d)
    return jnp.sqrt(d * d + smoothing * smoothing) - smoothing


def flicker(
    frames: Float[ArrayLike, "n h w 3"],
    *,
    mask: Float[ArrayLike, "*m h w"] | None = None,
    smoothing: Real = 0.0,
) -> Float[Array, ""]:
    """Mean absolute perceptual-luma change between consecutive frames.

    **Arguments:**

    - `frames`: `(n, h, w, 3)` outputs, linear RGB, `n >= 2`.
    - `mask`: `(n-1, h, w)` or `(h, w)` weights of the pixels to count
      (`static_mask` of the references); `None` counts every pixel.
    - `smoothing`: as in `flicker_map` (default 0: the absolute change).

    **Returns:** a scalar in perceptual-luma units (0 = perfectly stable;
    differentiable in `frames`).
    """
    change = flicker_map(frames, smoothing=smoothing)
    if mask is None:
        return jnp.mean(change)
    mask = jnp.broadcast_to(jnp.asarray(mask, change.dtype), change.shape)
    return safe_div(jnp.sum(mask * change), jnp.sum(mask))
