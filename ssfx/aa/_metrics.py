"""Temporal stability: flicker between consecutive frames of a static region.

A TAA tuned only for per-frame error can trade ghosting for flicker (a large
`alpha` follows each jittered frame, so edges crawl from frame to frame while
each frame alone is close to its reference). `flicker` measures that crawl:
the mean absolute change of perceptual luma between consecutive outputs, over
pixels where the ground truth itself does not change (`static_mask`), so that
every change counted is the method's own.
"""

from __future__ import annotations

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


def flicker(
    frames: Float[ArrayLike, "n h w 3"],
    *,
    mask: Float[ArrayLike, "*m h w"] | None = None,
) -> Float[Array, ""]:
    """Mean absolute perceptual-luma change between consecutive frames.

    **Arguments:**

    - `frames`: `(n, h, w, 3)` outputs, linear RGB, `n >= 2`.
    - `mask`: `(n-1, h, w)` or `(h, w)` weights of the pixels to count
      (`static_mask` of the references); `None` counts every pixel.

    **Returns:** a scalar in perceptual-luma units (0 = perfectly stable;
    differentiable in `frames`).
    """
    frames = jnp.asarray(frames)
    check_floating("frames", frames)
    check_shape("frames", frames, (None, None, None, 3), "(n, h, w, 3)")
    if frames.shape[0] < 2:
        raise ValueError(f"`frames` must hold at least 2 frames, got {frames.shape[0]}")
    lum = perceptual_luma(frames)
    change = jnp.abs(lum[1:] - lum[:-1])
    if mask is None:
        return jnp.mean(change)
    mask = jnp.broadcast_to(jnp.asarray(mask, change.dtype), change.shape)
    return safe_div(jnp.sum(mask * change), jnp.sum(mask))
