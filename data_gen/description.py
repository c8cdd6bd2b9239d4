"""Plain-data scene descriptions: transforms, images, hashing, Mitsuba conversion.

Built-in scenes are written as nested dicts in the shape `mi.load_dict` takes,
except that transforms are `Transform` (a float64 4x4 matrix) and bitmaps are
`Image` (a float32 array). Such a description needs no Mitsuba to build, hashes
deterministically (`content_hash`), and becomes a Mitsuba dict with
`to_mitsuba` once a variant is set.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np


class Transform:
    """An affine 4x4 transform in the column-vector convention (float64).

    Composes like Mitsuba's `ScalarTransform4f`: `Transform.translate(t) @
    Transform.scale(s)` scales first, then translates.
    """

    __slots__ = ("matrix",)

    def __init__(self, matrix: Any = None):
        m = np.eye(4) if matrix is None else np.asarray(matrix, np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"a transform needs a 4x4 matrix, got shape {m.shape}")
        self.matrix = m

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(self.matrix @ other.matrix)

    def __repr__(self) -> str:
        return f"Transform({self.matrix.tolist()})"

    def apply_point(self, p: Sequence[float]) -> np.ndarray:
        return self.matrix[:3, :3] @ np.asarray(p, np.float64) + self.matrix[:3, 3]

    @staticmethod
    def translate(t: Sequence[float]) -> Transform:
        m = np.eye(4)
        m[:3, 3] = t
        return Transform(m)

    @staticmethod
    def scale(s: float | Sequence[float]) -> Transform:
        s = np.broadcast_to(np.asarray(s, np.float64), (3,))
        return Transform(np.diag([*s, 1.0]))

    @staticmethod
    def rotate(axis: Sequence[float], angle_deg: float) -> Transform:
        """Rotation by `angle_deg` about `axis` (right-handed, like Mitsuba)."""
        a = np.asarray(axis, np.float64)
        a = a / np.linalg.norm(a)
        c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
        x, y, z = a
        r = np.array(
            [
                [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
                [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
                [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
            ]
        )
        m = np.eye(4)
        m[:3, :3] = r
        return Transform(m)

    @staticmethod
    def look_at(
        origin: Sequence[float], target: Sequence[float], up: Sequence[float]
    ) -> Transform:
        """Camera-to-world transform, exactly Mitsuba's `look_at`.

        Columns: `left = normalize(up x dir)`, `up' = dir x left`, `dir`, origin.
        (Mitsuba's camera space has `+x` image-left.)
        """
        o, t, u = (np.asarray(v, np.float64) for v in (origin, target, up))
        d = t - o
        d = d / np.linalg.norm(d)
        left = np.cross(u, d)
        norm = np.linalg.norm(left)
        if norm < 1e-9:
            raise ValueError("look_at: `up` is parallel to the viewing direction")
        left = left / norm
        new_up = np.cross(d, left)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, o
        return Transform(m)


class Image:
    """A bitmap for a texture or an environment map: float32 `h w c`, linear."""

    __slots__ = ("data", "name")

    def __init__(self, data: Any, name: str = ""):
        a = np.asarray(data, np.float32)
        if a.ndim == 2:
            a = a[..., None]
        if a.ndim != 3 or a.shape[2] not in (1, 3):
            raise ValueError(f"an image must be h w (1|3), got shape {a.shape}")
        self.data = np.ascontiguousarray(a)
        self.name = name

    def __repr__(self) -> str:
        return f"Image({self.name!r}, shape={self.data.shape})"

    def digest(self) -> str:
        h = hashlib.sha256()
        h.update(repr((self.data.shape, str(self.data.dtype))).encode())
        h.update(self.data.tobytes())
        return h.hexdigest()


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function, inverted (8-bit images are sRGB-encoded)."""
    x = np.asarray(x, np.float64)
    if x.dtype.kind in "ui" or x.max() > 1.0:
        x = x / 255.0
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(
        np.float32
    )


def canonical(obj: Any) -> Any:
    """A JSON-able, deterministic form of a description (for hashing and meta)."""
    if isinstance(obj, Transform):
        return {"__transform__": [[float(v) for v in row] for row in obj.matrix]}
    if isinstance(obj, Image):
        return {"__image__": obj.digest(), "name": obj.name, "shape": obj.data.shape}
    if isinstance(obj, dict):
        return {str(k): canonical(obj[k]) for k in sorted(obj, key=str)}
    if isinstance(obj, list | tuple):
        return [canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return canonical(obj.tolist())
    if isinstance(obj, bool | str | int) or obj is None:
        return obj
    if isinstance(obj, float | np.floating):
        return float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    raise TypeError(f"cannot hash {type(obj).__name__} in a scene description")


def content_hash(*parts: Any) -> str:
    """SHA-256 (first 16 hex digits) of the canonical JSON of `parts`."""
    text = json.dumps(canonical(list(parts)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def to_mitsuba(obj: Any) -> Any:
    """Replace `Transform` and `Image` by Mitsuba objects (current variant)."""
    import mitsuba as mi

    if isinstance(obj, Transform):
        return mi.ScalarTransform4f(obj.matrix.tolist())
    if isinstance(obj, Image):
        return mi.Bitmap(obj.data)
    if isinstance(obj, dict):
        return {k: to_mitsuba(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_mitsuba(v) for v in obj]
    return obj
