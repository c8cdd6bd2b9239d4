"""Camera: projection (forward and gradient), depth unprojection, motion vectors.

Baselines are the plainest JAX code that does the same arithmetic job, so the
ratio says what the `Camera` abstraction (checks, jitter, safe division,
einsum layout) costs over a bare matrix product:

- `project` vs a homogeneous `x @ M.T` with a 4x4 matrix on the same points;
- `position_from_view_z` vs `origin + view_z * ray` with the rays precomputed;
- `motion_vectors` vs one precomputed 4x4 pixel-to-previous-pixel matrix
  applied to `(x z, y z, z, 1)` and divided, as a shader would do it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _scenes
from ._registry import Case, Context, benchmark

_POINTS = {"points": "one per pixel, view_z in [1, 10]", "dtype": "float32"}


def _points(ctx: Context):
    """Camera and random world points in its frustum, one per pixel."""
    cam = _scenes.camera(ctx.width, ctx.height)
    rng = np.random.default_rng(0)
    h, w = ctx.shape
    pixel_xy = rng.uniform((0, 0), (w, h), (h, w, 2)).astype(np.float32)
    view_z = rng.uniform(1.0, 10.0, (h, w)).astype(np.float32)
    return cam, cam.unproject(pixel_xy, view_z)


def _cotangent(shape, seed):
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape), jnp.float32)


# -- baselines ----------------------------------------------------------------


def _matmul(x, m):
    return x @ m.T


@benchmark(
    "baseline.matmul_4x4",
    config={**_POINTS, "layout": "(h*w, 4) @ (4, 4).T"},
    description="homogeneous points times a 4x4 matrix, `x @ M.T`",
)
def _baseline_matmul(ctx: Context) -> Case:
    cam, points = _points(ctx)
    x = jnp.concatenate([points.reshape(-1, 3), jnp.ones((points[..., 0].size, 1))], -1)
    return Case(_matmul, (x, cam.world_to_ndc()))


@benchmark(
    "baseline.matmul_4x4.grad",
    config={**_POINTS, "wrt": "points and matrix"},
    description="reverse-mode gradient of `sum(ct * (x @ M.T))` w.r.t. x and M",
)
def _baseline_matmul_grad(ctx: Context) -> Case:
    cam, points = _points(ctx)
    n = points[..., 0].size
    x = jnp.concatenate([points.reshape(-1, 3), jnp.ones((n, 1))], -1)

    def loss(x, m, ct):
        return jnp.sum(ct * _matmul(x, m))

    return Case(
        jax.grad(loss, argnums=(0, 1)), (x, cam.world_to_ndc(), _cotangent((n, 4), 1))
    )


@benchmark(
    "baseline.rays_times_z",
    config={"rays": "precomputed, scaled to view_z = 1"},
    description="`origin + view_z * ray` with per-pixel rays precomputed",
)
def _baseline_rays(ctx: Context) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    # Rays scaled so that view_z = 1 lands on the surface: what a deferred
    # renderer precomputes once per camera.
    rays = cam.unproject(cam.pixel_centers(), jnp.ones(cam.shape)) - cam.origin
    return Case(
        lambda origin, rays, z: origin + z[..., None] * rays,
        (cam.origin, rays, gb.finite_view_z()),
    )


def _reprojection_matrix(cam, prev):
    """4x4 map from `(x z, y z, z, 1)` of `cam`'s pixels to `prev`'s."""

    def pixel_from_view(c):
        f = c.focal_px
        return jnp.array(
            [
                [f, 0.0, 0.5 * c.width - c.jitter_px[0], 0.0],
                [0.0, -f, 0.5 * c.height - c.jitter_px[1], 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )

    return (
        pixel_from_view(prev)
        @ prev.world_to_camera
        @ cam.camera_to_world
        @ jnp.linalg.inv(pixel_from_view(cam))
    )


def _reproject_baseline(m, pixel_xy, z):
    h = jnp.concatenate(
        [pixel_xy * z[..., None], z[..., None], jnp.ones_like(z)[..., None]], -1
    )
    q = h @ m.T
    return q[..., :2] / q[..., 2:3] - pixel_xy


@benchmark(
    "baseline.reprojection_matrix",
    config={"matrix": "precomputed 4x4"},
    description="motion vectors with one precomputed 4x4 reprojection matrix",
)
def _baseline_reprojection(ctx: Context) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    prev = _previous_camera(ctx)
    return Case(
        _reproject_baseline,
        (_reprojection_matrix(cam, prev), cam.pixel_centers(), gb.finite_view_z()),
    )


# -- ssfx ---------------------------------------------------------------------


@benchmark(
    "camera.project",
    baseline="baseline.matmul_4x4",
    config=_POINTS,
    description="`Camera.project`: world points to (pixel_xy, view_z)",
)
def _project(ctx: Context) -> Case:
    cam, points = _points(ctx)
    return Case(lambda c, p: c.project(p), (cam, points))


@benchmark(
    "camera.project.grad",
    baseline="baseline.matmul_4x4.grad",
    config={**_POINTS, "wrt": "camera (all array fields) and points"},
    description="reverse-mode gradient of a linear loss on `Camera.project`",
)
def _project_grad(ctx: Context) -> Case:
    cam, points = _points(ctx)
    h, w = ctx.shape

    def loss(c, p, ct_xy, ct_z):
        xy, z = c.project(p)
        return jnp.sum(ct_xy * xy) + jnp.sum(ct_z * z)

    return Case(
        jax.grad(loss, argnums=(0, 1)),
        (cam, points, _cotangent((h, w, 2), 1), _cotangent((h, w), 2)),
    )


@benchmark(
    "camera.position_from_view_z",
    baseline="baseline.rays_times_z",
    config={"input": "synthetic scene, sky filled with the max depth"},
    description="`Camera.position_from_view_z`: world positions from a depth map",
)
def _position_from_view_z(ctx: Context) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    return Case(lambda c, z: c.position_from_view_z(z), (cam, gb.finite_view_z()))


def _previous_camera(ctx: Context):
    return _scenes.camera(ctx.width, ctx.height, jitter_px=(0.25, -0.25), shift=0.05)


@benchmark(
    "camera.motion_vectors",
    baseline="baseline.reprojection_matrix",
    config={"previous": "shifted 0.05 sideways, jitter (0.25, -0.25) px"},
    description="`Camera.motion_vectors`: backward motion from depth and two cameras",
)
def _motion_vectors(ctx: Context) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    prev = _previous_camera(ctx)
    return Case(lambda c, z, p: c.motion_vectors(z, p), (cam, gb.finite_view_z(), prev))
