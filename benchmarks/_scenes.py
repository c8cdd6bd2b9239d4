"""Synthetic inputs for benchmarks: an analytic scene, no Mitsuba needed.

A ground plane (`y = 0`) and two spheres seen from above the horizon, ray-cast
in closed form through the pixel centres. The image has sky, silhouettes and
piecewise-constant materials, so file sizes and compression behave roughly like
a rendered G-buffer, and effects (SSAO, SSR, ...) have contact regions to chew
on. Deterministic: the same size gives the same arrays.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from ssfx import Camera, GBuffer

# (centre, radius, albedo, roughness) of each sphere; material ids 2, 3, ...
_SPHERES = (
    ((0.0, 0.6, 0.0), 0.6, (0.80, 0.20, 0.15), 0.3),
    ((1.3, 0.35, 0.5), 0.35, (0.20, 0.50, 0.85), 0.05),
)
_GROUND_ALBEDO = (0.7, 0.7, 0.7)
_GROUND_ROUGHNESS = 0.8


def camera(width: int, height: int, *, jitter_px=(0.0, 0.0), shift=0.0) -> Camera:
    """The benchmark camera; `shift` moves it sideways (a second TAA frame)."""
    return Camera.look_at(
        (0.3 + shift, 1.5, 4.0),
        (0.0, 0.5, 0.0),
        (0.0, 1.0, 0.0),
        fov_x_deg=60.0,
        width=width,
        height=height,
        near=0.01,
        far=100.0,
        jitter_px=jitter_px,
    )


@functools.lru_cache(maxsize=4)
def scene(width: int, height: int) -> tuple[Camera, GBuffer]:
    """The benchmark camera and its G-buffer at one size (cached)."""
    cam = camera(width, height)
    return cam, gbuffer(cam)


def gbuffer(cam: Camera) -> GBuffer:
    """Ray-cast the analytic scene through `cam`'s pixel centres."""
    origin = np.asarray(cam.origin, np.float64)
    rays = np.asarray(cam.view_rays(), np.float64)  # (h, w, 3), unit
    h, w = cam.shape
    t_best = np.full((h, w), np.inf)
    normal = np.zeros((h, w, 3))
    albedo = np.zeros((h, w, 3))
    roughness = np.zeros((h, w))
    material = np.zeros((h, w), np.int32)

    # Ground plane y = 0, seen from above.
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[1] / rays[..., 1]
    hit = np.isfinite(t) & (t > 0)
    t_best = np.where(hit, t, t_best)
    normal[hit] = (0.0, 1.0, 0.0)
    albedo[hit] = _GROUND_ALBEDO
    roughness[hit] = _GROUND_ROUGHNESS
    material[hit] = 1

    for k, (centre, radius, rgb, rough) in enumerate(_SPHERES):
        oc = origin - np.asarray(centre)
        b = rays @ oc
        disc = b * b - (oc @ oc - radius * radius)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc > 0) & (t > 0) & (t < t_best)
        t_best = np.where(hit, t, t_best)
        p = origin + t[..., None] * rays
        normal[hit] = ((p - centre) / radius)[hit]
        albedo[hit] = rgb
        roughness[hit] = rough
        material[hit] = 2 + k

    covered = np.isfinite(t_best)
    t_safe = np.where(covered, t_best, 0.0)
    position = np.where(covered[..., None], origin + t_safe[..., None] * rays, 0.0)
    forward = np.asarray(cam.forward, np.float64)
    view_z = np.where(covered, (position - origin) @ forward, np.inf)
    return GBuffer(
        view_z=jnp.asarray(view_z, jnp.float32),
        position=jnp.asarray(position, jnp.float32),
        normal=jnp.asarray(normal, jnp.float32),
        geo_normal=jnp.asarray(normal, jnp.float32),
        albedo=jnp.asarray(albedo, jnp.float32),
        roughness=jnp.asarray(roughness, jnp.float32),
        material_id=jnp.asarray(material),
        coverage=jnp.asarray(covered, jnp.float32),
    )
