"""Shared test utilities: float64 finite differences and synthetic scenes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import ssfx


def directional_fd_check(f, x, *, n_dirs=4, eps=1e-6, rtol=1e-5, atol=1e-8, seed=0):
    """Compare reverse-mode gradients of `f` with central finite differences.

    `f` maps an array to an array; the check projects its output on a fixed
    random cotangent `u`, so it tests `u . J v` against
    `(u . f(x + eps v) - u . f(x - eps v)) / (2 eps)` along random unit
    directions `v`, in float64. Returns the largest relative error seen.
    """
    x = jnp.asarray(x, jnp.float64)
    rng = np.random.default_rng(seed)
    u = jnp.asarray(rng.standard_normal(np.shape(f(x))))

    def scalar(y):
        return jnp.sum(u * f(y))

    grad = jax.grad(scalar)(x)
    assert bool(jnp.all(jnp.isfinite(grad))), "gradient has non-finite entries"
    worst = 0.0
    for _ in range(n_dirs):
        v = jnp.asarray(rng.standard_normal(x.shape))
        v = v / jnp.linalg.norm(v)
        fd = (scalar(x + eps * v) - scalar(x - eps * v)) / (2 * eps)
        ad = jnp.vdot(grad, v)
        err = float(abs(fd - ad))
        tol = atol + rtol * max(abs(float(fd)), abs(float(ad)))
        assert err <= tol, f"grad . v = {float(ad):.10g}, central FD = {float(fd):.10g}"
        worst = max(worst, err / max(abs(float(fd)), 1e-30))
    return worst


def tilted_camera(width=16, height=12, *, fov_x_deg=60.0, jitter_px=(0.0, 0.0)):
    """A camera looking slightly down at the origin from -z."""
    return ssfx.Camera.look_at(
        [0.3, 1.2, -4.0],
        [0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        fov_x_deg=fov_x_deg,
        width=width,
        height=height,
        jitter_px=jitter_px,
    )


def plane_gbuffer(camera, *, sky_rows=0):
    """The plane y = 0 seen by `camera`, with the top `sky_rows` rows as sky."""
    rays = camera.view_rays()
    origin = camera.origin
    t = -origin[1] / jnp.where(rays[..., 1] < -1e-6, rays[..., 1], -1e-6)
    hit = (rays[..., 1] < -1e-6) & (t > 0)
    position = origin + t[..., None] * rays
    view_z = jnp.where(hit, camera.view_z_from_position(position), jnp.inf)
    if sky_rows:
        view_z = view_z.at[:sky_rows].set(jnp.inf)
    normal = jnp.broadcast_to(jnp.array([0.0, 1.0, 0.0]), camera.shape + (3,))
    return ssfx.GBuffer.from_view_z(camera, view_z, normal)


def raises_named(argument: str):
    """Expect a ValueError/TypeError whose message names `argument`.

    The test run checks jaxtyping annotations at runtime, so some mistakes are
    caught by the annotation (a `TypeError` naming the parameter) before the
    function's own check (a `ValueError` naming it); both are what a user needs.
    """
    import pytest

    return pytest.raises((ValueError, TypeError), match=argument)
