"""An analytic SSR test scene: a mirror floor facing a textured wall.

Everything is ray-traced in closed form (two planes), so the exact reflection
of every floor pixel is known without a renderer: the tests, the benchmarks
and the docs use it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._camera import Camera
from .._gbuffer import GBuffer

#: Wall plane `z = WALL_Z` (world units); the floor is `y = 0`, in front of it.
WALL_Z = -2.0


def wall_texture(p: np.ndarray) -> np.ndarray:
    """Colour of the wall at world points `p` (`(..., 3)`): smooth stripes.

    Periods of about 0.5 m (several pixels at the scenes' sizes) so that a
    bilinear read of the colour buffer is accurate to about a percent.
    """
    x, y = p[..., 0], p[..., 1]
    r = 0.55 + 0.4 * np.sin(2 * np.pi * x / 0.6)
    g = 0.55 + 0.4 * np.sin(2 * np.pi * y / 0.5)
    b = 0.5 + 0.3 * np.sin(2 * np.pi * (x + y) / 0.9)
    return np.stack([r, g, b], axis=-1)


class MirrorWall(NamedTuple):
    """The scene as `ssr` sees it, and the exact answer.

    - `gbuffer`, `camera`, `color`: the inputs (`color` is the wall texture
      on wall pixels and 0 on the floor: the mirror's own colour is not part of
      what it reflects).
    - `reflection`: `(h, w, 3)` exact reflected radiance of floor pixels (the
      wall texture at the mirrored ray's hit), 0 elsewhere.
    - `on_screen`: `(h, w)` True at floor pixels whose reflected ray hits the
      wall at a point the camera sees inside the image.
    - `hit_px`: `(h, w, 2)` where that point appears in the image.
    - `floor`: `(h, w)` True at mirror pixels.
    """

    gbuffer: GBuffer
    camera: Camera
    color: Float[Array, "h w 3"]
    reflection: Float[Array, "h w 3"]
    on_screen: np.ndarray
    hit_px: np.ndarray
    floor: np.ndarray


def mirror_wall_scene(
    width: int = 64,
    height: int = 48,
    *,
    origin=(0.2, 1.0, 2.5),
    target=(0.0, 0.55, -2.0),
    fov_x_deg: float = 60.0,
    roughness: float = 0.0,
) -> MirrorWall:
    """A mirror floor `y = 0` (roughness `roughness`) facing a wall `z = -2`.

    The default camera sees the floor in the lower part of the image and the
    wall above it; the floor's reflections of the lower wall are on screen,
    those of wall points above the frame are not.
    """
    camera = Camera.look_at(
        origin, target, (0.0, 1.0, 0.0), fov_x_deg=fov_x_deg, width=width, height=height
    )
    o = np.asarray(camera.origin, np.float64)
    d = np.asarray(camera.view_rays(), np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 1] < -1e-9, -o[1] / d[..., 1], np.inf)
        t_wall = np.where(d[..., 2] < -1e-9, (WALL_Z - o[2]) / d[..., 2], np.inf)
    p_floor = o + t_floor[..., None] * d
    floor = np.isfinite(t_floor) & (t_floor < t_wall) & (p_floor[..., 2] > WALL_Z)
    t = np.where(floor, t_floor, t_wall)
    covered = np.isfinite(t)
    p = o + np.where(covered, t, 0.0)[..., None] * d
    normal = np.where(floor[..., None], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    w2c = np.asarray(camera.world_to_camera, np.float64)
    view_z = np.where(covered, p @ w2c[2, :3] + w2c[2, 3], np.inf)
    # The mirrored ray of a floor pixel and its hit on the wall.
    r = d * np.array([1.0, -1.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_r = np.where(r[..., 2] < -1e-9, (WALL_Z - p[..., 2]) / r[..., 2], np.inf)
    hit = p + np.where(np.isfinite(t_r), t_r, 0.0)[..., None] * r
    reflection = np.where((floor & np.isfinite(t_r))[..., None], wall_texture(hit), 0.0)
    hit_view = hit @ w2c[:3, :3].T + w2c[:3, 3]
    f = float(camera.focal_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        hx = 0.5 * width + f * hit_view[..., 0] / hit_view[..., 2]
        hy = 0.5 * height - f * hit_view[..., 1] / hit_view[..., 2]
    on_screen = (
        floor
        & np.isfinite(t_r)
        & (hit_view[..., 2] > 0)
        & (hx >= 0)
        & (hx < width)
        & (hy >= 0)
        & (hy < height)
    )
    color = np.where((covered & ~floor)[..., None], wall_texture(p), 0.0)
    gbuffer = GBuffer(
        view_z=view_z.astype(np.float32),
        position=np.where(covered[..., None], p, 0.0).astype(np.float32),
        normal=np.where(covered[..., None], normal, 0.0).astype(np.float32),
        geo_normal=np.where(covered[..., None], normal, 0.0).astype(np.float32),
        albedo=np.broadcast_to(np.where(covered[..., None], 0.8, 0.0), p.shape).astype(
            np.float32
        ),
        roughness=np.where(floor, roughness, 1.0).astype(np.float32),
        material_id=np.where(covered, np.where(floor, 1, 2), 0).astype(np.int32),
        coverage=covered.astype(np.float32),
    )
    return MirrorWall(
        gbuffer,
        camera,
        jnp.asarray(color, jnp.float32),
        jnp.asarray(reflection, jnp.float32),
        on_screen,
        np.stack([hx, hy], axis=-1),
        floor,
    )
