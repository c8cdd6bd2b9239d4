"""Analytic scenes, reference values and checks for the ambient-occlusion tests."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import ssfx

from .helpers import check_directional_derivative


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


def crease_materials(width=40, height=30, dtype=jnp.float32):
    """The crease scene with three materials: floor diffuse, wall conductor,
    left columns plastic."""
    cam, gb, _, floor = crease_scene(width, height)
    covered = np.isfinite(np.asarray(gb.view_z))
    mid = np.where(floor, 1, 2)
    mid[:, : width // 3] = 3
    mid = np.where(covered, mid, 0)
    rough = np.select([mid == 2, mid == 3], [0.3, 0.2], 1.0).astype(np.float32)
    albedo = np.where(mid[..., None] == 2, 0.0, np.asarray(gb.albedo))
    gb = eqx.tree_at(
        lambda g: (g.roughness, g.material_id, g.albedo),
        gb,
        (
            jnp.asarray(rough),
            jnp.asarray(mid, jnp.int32),
            jnp.asarray(albedo, jnp.float32),
        ),
    )
    if dtype == jnp.float64:
        cam, gb = to_float64((cam, gb))
    return cam, gb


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
    its own, depth along three random directions (float64), each at a point
    where the effect is smooth (`check_directional_derivative`).
    """
    rng = np.random.default_rng(0)
    u = jnp.asarray(rng.standard_normal(view_z.shape))

    def scalar(p, z):
        return jnp.sum(u * f(p, z))

    value = jax.jit(scalar)
    grad = jax.jit(jax.grad(scalar, argnums=(0, 1)))
    g_params, g_z = grad(params, view_z)
    for leaf in jax.tree_util.tree_leaves((g_params, g_z)):
        assert bool(jnp.all(jnp.isfinite(leaf)))

    for name in fields:

        def shifted(t, name=name):
            value0 = getattr(params, name)
            return eqx.tree_at(lambda q: getattr(q, name), params, value0 + t)

        check_directional_derivative(
            lambda t, s=shifted: value(s(t), view_z),
            lambda t, s=shifted, n=name: getattr(grad(s(t), view_z)[0], n),
            eps=eps, rtol=rtol, atol=atol, what=name,
        )  # fmt: skip
    for _ in range(3):
        d = jnp.asarray(rng.standard_normal(view_z.shape))
        d = d / jnp.linalg.norm(d)
        check_directional_derivative(
            lambda t, d=d: value(params, view_z + t * d),
            lambda t, d=d: jnp.vdot(grad(params, view_z + t * d)[1], d),
            eps=eps, rtol=rtol, atol=atol, what="view_z",
        )  # fmt: skip


def check_transformations(effect, config, params, other_params, *, radius=0.8):
    """jit == eager, new Params and radius values do not recompile, same key
    same bits, other keys other noise, and vmap over frames (G-buffers,
    cameras, keys) == a loop."""
    from ssfx._checks import resolve_key

    cam, gb = depth_step_scene()
    eager = effect(gb, cam, params, radius=radius, config=config)
    traces = []

    radius0 = jnp.asarray(radius, jnp.float32)

    @jax.jit
    def f(gb, cam, params, key, radius):
        traces.append(1)
        return effect(gb, cam, params, radius=radius, config=config, key=key)

    key = resolve_key(None)
    np.testing.assert_allclose(f(gb, cam, params, key, radius0), eager, atol=1e-6)
    f(gb, cam, other_params, key, radius0)
    f(gb, cam, params, key, jnp.asarray(0.7 * radius, jnp.float32))
    assert len(traces) == 1, "new Params and radius values must not recompile"
    a = f(gb, cam, params, jax.random.key(3), radius0)
    b = f(gb, cam, params, jax.random.key(3), radius0)
    c = f(gb, cam, params, jax.random.key(4), radius0)
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-4
    cam2, gb2 = depth_step_scene(near=1.5, far=2.9)
    gbs = jax.tree_util.tree_map(lambda *x: jnp.stack(x), gb, gb2)
    cams = jax.tree_util.tree_map(lambda *x: jnp.stack(x), cam, cam2)
    keys = jnp.stack([jax.random.key(1), jax.random.key(2)])
    batched = jax.jit(
        jax.vmap(
            lambda g, c, k: effect(g, c, params, radius=radius, config=config, key=k)
        )
    )(gbs, cams, keys)
    for i, (g, c) in enumerate(((gb, cam), (gb2, cam2))):
        np.testing.assert_allclose(
            batched[i], f(g, c, params, keys[i], radius0), atol=1e-6
        )


def check_hard_test_limit(monkeypatch, jit_effect, make_params, softnesses):
    """As `softness -> 0` the relaxed tests converge to the hard step, monotonically.

    `jit_effect()` returns a freshly jitted `(gbuffer, camera, params) -> AV`
    (fresh, so that it traces again after `smooth_step` is replaced by the
    hard step in the AO modules that call it); `make_params(softness)` the
    Params; the three `softnesses` decrease, the last one ~0.
    """
    from ssfx.ao import _common as ao_common, _ssao

    cam, gb = depth_step_scene()
    f = jit_effect()
    soft = [f(gb, cam, make_params(s)) for s in softnesses]

    def hard_step(x, softness):
        return jnp.where(jnp.asarray(x) > 0, 1.0, 0.0)

    for module in (ao_common, _ssao):
        monkeypatch.setattr(module, "smooth_step", hard_step)
    hard = jit_effect()(gb, cam, make_params(softnesses[-1]))
    assert float(jnp.min(hard)) < 0.9, "the step must occlude something"
    errors = [float(jnp.max(jnp.abs(s - hard))) for s in soft]
    assert errors[2] < 1e-6, errors
    assert errors[0] >= errors[1] >= errors[2], errors
