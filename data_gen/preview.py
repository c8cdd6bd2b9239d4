"""PNG previews of a frame: tonemapped beauty, normals, depth.

Previews are for looking, not for measuring: 8-bit sRGB, written atomically.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import numpy as np

SKY_RGB = (0.85, 0.85, 0.85)  # depth preview: sky pixels in light grey


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def tonemap(rgb: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Reinhard on luminance-preserving RGB (`x / (1 + x)`), then sRGB."""
    x = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=1e6) * exposure
    x = np.maximum(x, 0.0)
    return linear_to_srgb(x / (1.0 + x))


def normal_image(normal: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """World normals mapped to [0, 1] (`0.5 n + 0.5`), sky black."""
    n = 0.5 * np.asarray(normal, np.float64) + 0.5
    return np.where(np.asarray(coverage)[..., None] > 0, n, 0.0)


def depth_image(view_z: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """`log(view_z)` through matplotlib's `turbo` colormap, sky light grey."""
    from matplotlib import colormaps

    z = np.asarray(view_z, np.float64)
    covered = (np.asarray(coverage) > 0) & np.isfinite(z) & (z > 0)
    out = np.empty(z.shape + (3,))
    out[:] = SKY_RGB
    if covered.any():
        logz = np.log(z[covered])
        lo, hi = logz.min(), logz.max()
        t = (logz - lo) / (hi - lo) if hi > lo else np.zeros_like(logz)
        out[covered] = colormaps["turbo"](t)[:, :3]
    return out


def write_png(path: str | os.PathLike, rgb01: np.ndarray) -> Path:
    """Write an `h w 3` image in [0, 1] as an 8-bit PNG, atomically."""
    import matplotlib.image

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    try:
        rgb8 = np.round(np.clip(rgb01, 0.0, 1.0) * 255).astype(np.uint8)
        matplotlib.image.imsave(tmp, np.ascontiguousarray(rgb8), format="png")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
