"""Analytic scenes, reference values and checks for the ambient-occlusion tests."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import ssfx


def facing_plane(width=17, height=13, *, depth=4.0):
    """A plane at constant `view_z` facing a camera that looks down `+z`."""
    cam = ssfx.Camera.look_at(
        [0.0, 0.0, -depth], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
        fov_x_deg=60.0, width=width, height=height,
    )  # fmt: skip
    normal = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), cam.shape + (3,))
    gb = ssfx.GBuffer.from_view_z(cam, jnp.full(cam.shape, depth), normal)
    return cam, gb


def crease_scene(width=47, height=35, *, eye=(1.8, 1.5, -3.2)):
    """A 90-degree crease: floor `y = 0` (`x >= 0`) and wall `x = 0` (`y >= 0`).

    Built by intersecting every pixel ray with the two half-planes and keeping
    the nearest hit; the open quadrant `x > 0, y > 0` holds the camera.
    Returns `(camera, gbuffer, world positions, floor mask)`.
    """
    cam = ssfx.Camera.look_at(
        list(eye), [-0.3, 0.3, 0.0], [0.0, 1.0, 0.0],
        fov_x_deg=60.0, width=width, height=height,
    )  # fmt: skip
    o = np.asarray(cam.origin, np.float64)
    d = np.asarray(cam.view_rays(), np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -o[1] / d[..., 1]
        t_wall = -o[0] / d[..., 0]
    p_floor = o + np.nan_to_num(t_floor)[..., None] * d
    p_wall = o + np.nan_to_num(t_wall)[..., None] * d
    t_floor = np.where((t_floor > 0) & (p_floor[..., 0] >= 0), t_floor, np.inf)
    t_wall = np.where((t_wall > 0) & (p_wall[..., 1] >= 0), t_wall, np.inf)
    t = np.minimum(t_floor, t_wall)
    hit = np.isfinite(t)
    floor = hit & (t_floor <= t_wall)
    position = o + np.where(hit, t, 0.0)[..., None] * d
    normal = np.where(floor[..., None], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    view_z = np.asarray(cam.view_z_from_position(jnp.asarray(position)))
    view_z = np.where(hit, view_z, np.inf)
    gb = ssfx.GBuffer.from_view_z(
        cam, jnp.asarray(view_z, jnp.float32), jnp.asarray(normal, jnp.float32)
    )
    return cam, gb, position, floor


def crease_reference_av(distance: float, radius: float, n: int = 300) -> float:
    """AV of a floor point `distance` from the wall, constant falloff, in NumPy.

    Midpoint quadrature of the definition over the hemisphere around the floor
    normal: `1 - (1/pi) * integral of O(w) cos(theta) dw`, with `O = 1` when the
    ray meets the wall within `radius` (`t = distance / -w_x < radius`).
    """
    theta = (np.arange(n) + 0.5) / n * (np.pi / 2)
    phi = (np.arange(2 * n) + 0.5) / (2 * n) * (2 * np.pi)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    wx = np.sin(th) * np.cos(ph)
    hit = (wx < 0) & (distance < radius * np.maximum(-wx, 0.0))
    d_omega = (np.pi / 2 / n) * (2 * np.pi / (2 * n)) * np.sin(th)
    return float(1.0 - np.sum(hit * np.cos(th) * d_omega) / np.pi)


def depth_step_scene(width=17, height=13, *, near=2.0, far=2.6):
    """A facing plane with a step in depth in the middle column (an occluder)."""
    cam, _ = facing_plane(width, height)
    view_z = np.full(cam.shape, far, np.float32)
    view_z[:, : width // 2] = near
    normal = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), cam.shape + (3,))
    return cam, ssfx.GBuffer.from_view_z(cam, jnp.asarray(view_z), normal)


def hostile_scene(width, height):
    """Sky, depth steps of 1e4, zero normals and random normals on a tilted view."""
    from .helpers import tilted_camera

    cam = tilted_camera(width, height)
    rng = np.random.default_rng(1)
    view_z = rng.uniform(2.0, 6.0, (height, width)).astype(np.float32)
    view_z[::3, ::2] = 1e4  # depth steps of 1e4
    view_z[0, :] = np.inf  # sky
    normal = rng.standard_normal((height, width, 3)).astype(np.float32)
    normal[1::2, ::3] = 0.0  # zero normals
    gb = ssfx.GBuffer.from_view_z(cam, view_z, normal)
    # from_view_z normalises; put the zeros back as a G-buffer might hold them.
    zeroed = jnp.asarray(normal * (view_z < 1e30)[..., None])
    return cam, eqx.tree_at(lambda g: g.normal, gb, zeroed)


def to_float64(tree):
    """Every floating array of a pytree (G-buffer, camera, params) as float64."""

    def cast(x):
        if eqx.is_array(x) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(jnp.float64)
        return x

    return jax.tree_util.tree_map(cast, tree)


def with_view_z(gbuffer, view_z):
    """`gbuffer` with its depth replaced (positions are rebuilt by the effects)."""
    return eqx.tree_at(lambda g: g.view_z, gbuffer, view_z)


def check_gradients(f, params, view_z, *, fields, eps=1e-6, rtol=1e-4, atol=1e-7):
    """Reverse-mode gradients of `u . f(params, view_z)` against central FD.

    One compiled gradient for both arguments; every Params field is checked on
    its own, depth along three random directions (float64).
    """
    rng = np.random.default_rng(0)
    u = jnp.asarray(rng.standard_normal(view_z.shape))
    f = jax.jit(f)

    def scalar(p, z):
        return jnp.sum(u * f(p, z))

    g_params, g_z = jax.jit(jax.grad(scalar, argnums=(0, 1)))(params, view_z)
    for leaf in jax.tree_util.tree_leaves((g_params, g_z)):
        assert bool(jnp.all(jnp.isfinite(leaf)))

    def agree(ad, plus, minus, what):
        fd = (float(plus) - float(minus)) / (2 * eps)
        tol = atol + rtol * max(abs(fd), abs(float(ad)))
        assert abs(fd - float(ad)) <= tol, f"{what}: grad {float(ad)}, FD {fd}"

    for name in fields:
        value = getattr(params, name)
        shifted = [eqx.tree_at(lambda p, n=name: getattr(p, n), params, value + d)
                   for d in (eps, -eps)]  # fmt: skip
        agree(getattr(g_params, name), scalar(shifted[0], view_z),
              scalar(shifted[1], view_z), name)  # fmt: skip
    for _ in range(3):
        v = jnp.asarray(rng.standard_normal(view_z.shape))
        v = v / jnp.linalg.norm(v)
        agree(jnp.vdot(g_z, v), scalar(params, view_z + eps * v),
              scalar(params, view_z - eps * v), "view_z")  # fmt: skip


def check_transformations(effect, config, params, other_params):
    """jit == eager, new Params do not recompile, same key same bits, other keys
    other noise, and vmap over frames (G-buffers, cameras, keys) == a loop."""
    from ssfx.ao import _common as ao_common

    cam, gb = depth_step_scene()
    eager = effect(gb, cam, params, config=config)
    traces = []

    @jax.jit
    def f(gb, cam, params, key):
        traces.append(1)
        return effect(gb, cam, params, config=config, key=key)

    key = ao_common.default_key()
    np.testing.assert_allclose(f(gb, cam, params, key), eager, atol=1e-6)
    f(gb, cam, other_params, key)
    assert len(traces) == 1, "new Params values must not recompile"
    a = f(gb, cam, params, jax.random.key(3))
    b = f(gb, cam, params, jax.random.key(3))
    c = f(gb, cam, params, jax.random.key(4))
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-4
    cam2, gb2 = depth_step_scene(near=1.5, far=2.9)
    gbs = jax.tree_util.tree_map(lambda *x: jnp.stack(x), gb, gb2)
    cams = jax.tree_util.tree_map(lambda *x: jnp.stack(x), cam, cam2)
    keys = jnp.stack([jax.random.key(1), jax.random.key(2)])
    batched = jax.jit(
        jax.vmap(lambda g, c, k: effect(g, c, params, config=config, key=k))
    )(gbs, cams, keys)
    for i, (g, c) in enumerate(((gb, cam), (gb2, cam2))):
        np.testing.assert_allclose(batched[i], f(g, c, params, keys[i]), atol=1e-6)


def check_hard_test_limit(monkeypatch, jit_effect, make_params, softnesses):
    """As `softness -> 0` the relaxed tests converge to the hard step, monotonically.

    `jit_effect()` returns a freshly jitted `(gbuffer, camera, params) -> AV`
    (fresh, so that it traces again after `ssfx.ao._common.smooth_step` is
    replaced by the hard step); `make_params(softness)` the Params; the three
    `softnesses` decrease, the last one ~0.
    """
    from ssfx.ao import _common as ao_common

    cam, gb = depth_step_scene()
    f = jit_effect()
    soft = [f(gb, cam, make_params(s)) for s in softnesses]

    def hard_step(x, softness):
        return jnp.where(jnp.asarray(x) > 0, 1.0, 0.0)

    monkeypatch.setattr(ao_common, "smooth_step", hard_step)
    hard = jit_effect()(gb, cam, make_params(softnesses[-1]))
    assert float(jnp.min(hard)) < 0.9, "the step must occlude something"
    errors = [float(jnp.max(jnp.abs(s - hard))) for s in soft]
    assert errors[2] < 1e-6, errors
    assert errors[0] >= errors[1] >= errors[2], errors
