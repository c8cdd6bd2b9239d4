"""Colour helpers of the antialiasing effects: luma, YCoCg, a perceptual encode.

Images are linear radiance (`h w 3`, unbounded above). Edge thresholds in the
field (SMAA's presets 0.05 to 0.15) are given for display-encoded luma in
[0, 1], so edge detection reads `perceptual_luma`: Rec. 709 luma, compressed
by Reinhard's `L / (1 + L)` (HDR to [0, 1), smooth) and sRGB-encoded.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

#: Rec. 709 / sRGB luma weights of linear R, G, B.
LUMA_WEIGHTS = (0.2126, 0.7152, 0.0722)


def luma(rgb: Float[ArrayLike, "*s 3"]) -> Float[Array, "*s"]:
    """Rec. 709 luma of linear RGB (a weighted sum, linear in the input)."""
    rgb = jnp.asarray(rgb)
    r, g, b = LUMA_WEIGHTS
    return r * rgb[..., 0] + g * rgb[..., 1] + b * rgb[..., 2]


def srgb_encode(x: Float[ArrayLike, "*s"]) -> Float[Array, "*s"]:
    """The sRGB transfer function on [0, 1] (linear toe), finite gradients at 0."""
    x = jnp.clip(jnp.asarray(x), 0.0, 1.0)
    toe = x <= 0.0031308
    safe = jnp.where(toe, 1.0, x)
    return jnp.where(toe, 12.92 * x, 1.055 * safe ** (1.0 / 2.4) - 0.055)


def perceptual_luma(rgb: Float[ArrayLike, "*s 3"]) -> Float[Array, "*s"]:
    """Perceptual luma in [0, 1): `srgb_encode(L / (1 + L))`.

    `L = luma(max(rgb, 0))`, Reinhard-compressed, then sRGB-encoded.
    """
    y = jnp.maximum(luma(jnp.maximum(jnp.asarray(rgb), 0.0)), 0.0)
    return srgb_encode(y / (1.0 + y))


def rgb_to_ycocg(rgb: Float[ArrayLike, "*s 3"]) -> Float[Array, "*s 3"]:
    """Linear RGB to YCoCg (Malvar & Sullivan 2003): `Y` luma-like, `Co`, `Cg` chroma.

    The colour space of Karis 2014's and Salvi 2016's neighbourhood boxes: its
    axes decorrelate natural images better than RGB, so an axis-aligned box
    around a neighbourhood is tighter.
    """
    rgb = jnp.asarray(rgb)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    y = 0.25 * r + 0.5 * g + 0.25 * b
    co = 0.5 * r - 0.5 * b
    cg = -0.25 * r + 0.5 * g - 0.25 * b
    return jnp.stack([y, co, cg], axis=-1)


def ycocg_to_rgb(ycocg: Float[ArrayLike, "*s 3"]) -> Float[Array, "*s 3"]:
    """The exact inverse of `rgb_to_ycocg`."""
    ycocg = jnp.asarray(ycocg)
    y, co, cg = ycocg[..., 0], ycocg[..., 1], ycocg[..., 2]
    tmp = y - cg
    return jnp.stack([tmp + co, y + cg, tmp - co], axis=-1)
