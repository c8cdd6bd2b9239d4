"""SSR: the analytic mirror, off-screen rays, gradients, transformations, bad input."""

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx
from ssfx.ssr import SSRConfig, SSRParams, mirror_wall_scene, ssr

from ._ao_scenes import to_float64, with_view_z
from .helpers import check_directional_derivative, raises_named

#: Compiles dominate this file's run time; level 0 shortens them (values, not
#: speed, are tested here). Forward passes only: at level 0 XLA:CPU got the
#: reverse pass of GTAO wrong on an AMD EPYC (JAX 0.10.2), so every gradient
#: here is compiled at the default level.
_FAST_COMPILE = {"xla_backend_optimization_level": 0}

SMALL = SSRConfig(steps=32, refine_steps=3, rays=1)
GLOSSY = SSRConfig(steps=24, refine_steps=2, rays=2)
#: The smallest config that still exercises every code path (transformations).
TINY = SSRConfig(steps=10, refine_steps=1, rays=2)


@functools.cache
def _jit(config):
    return jax.jit(
        lambda gb, cam, color, params, key=None: ssr(
            gb, cam, color, params, config=config, key=key
        ),
        compiler_options=_FAST_COMPILE,
    )


@functools.cache
def _scene(width=64, height=48, roughness=0.0):
    return mirror_wall_scene(width, height, roughness=roughness)


def _far_from_origin_and_edges(scene, margin_px):
    """Floor pixels with an on-screen reflection `margin_px` from the edges and
    more than 2 px from their own pixel (contact reflections start 1 px out)."""
    h, w = scene.camera.shape
    hx, hy = scene.hit_px[..., 0], scene.hit_px[..., 1]
    centres = np.asarray(scene.camera.pixel_centers())
    away = np.linalg.norm(scene.hit_px - centres, axis=-1) > 2.0
    inside = (hx > margin_px) & (hx < w - margin_px)
    inside &= (hy > margin_px) & (hy < h - margin_px)
    return scene.on_screen & away & inside


def test_mirror_facing_a_textured_wall_reproduces_the_exact_reflection():
    scene = _scene()
    out = _jit(SSRConfig())(scene.gbuffer, scene.camera, scene.color, SSRParams())
    conf, rad = np.asarray(out.confidence), np.asarray(out.radiance)
    # Edge fade: 5% of 48 px = 2.4 px; keep 3 px away from the edges.
    check = _far_from_origin_and_edges(scene, 3.0)
    assert check.sum() > 500
    assert conf[check].min() > 0.999
    # The march finds the exact hit: reading the colour buffer bilinearly at
    # the analytic hit position gives the same colour to 1e-4.
    exact_read, _ = ssfx.fetch_bilinear(
        scene.color, jnp.asarray(scene.hit_px, jnp.float32)
    )
    hit_error = np.abs(rad - np.asarray(exact_read)).max(-1)
    assert hit_error[check].max() < 1e-4, hit_error[check].max()
    # Against the exact reflected radiance, what remains is the colour
    # buffer's resolution (bilinear reads of a 6-8 px period texture): stated
    # tolerance 0.06 per channel, mean 0.03.
    error = np.abs(rad - np.asarray(scene.reflection)).max(-1)
    assert error[check].max() < 0.06 and error[check].mean() < 0.03


def test_rays_that_leave_the_screen_get_zero_confidence_and_no_colour():
    scene = _scene()
    out = _jit(SSRConfig())(scene.gbuffer, scene.camera, scene.color, SSRParams())
    conf, rad = np.asarray(out.confidence), np.asarray(out.radiance)
    off = scene.floor & ~scene.on_screen
    assert off.sum() > 20
    assert conf[off].max() == 0.0 and np.abs(rad[off]).max() == 0.0
    # Near the edges the edge fade takes confidence down continuously.
    h, w = scene.camera.shape
    hx, hy = scene.hit_px[..., 0], scene.hit_px[..., 1]
    edge = np.minimum(np.minimum(hx, w - hx), np.minimum(hy, h - hy))
    near_edge = scene.on_screen & (edge < 0.02 * h)
    assert near_edge.any() and conf[near_edge].max() < 0.5
    # A mirror under an empty sky (no wall): nothing to reflect on screen.
    no_wall = eqx.tree_at(
        lambda g: (g.view_z, g.coverage),
        scene.gbuffer,
        (
            jnp.where(scene.floor, scene.gbuffer.view_z, jnp.inf),
            jnp.asarray(scene.floor, jnp.float32),
        ),
    )
    out = _jit(SSRConfig())(no_wall, scene.camera, scene.color, SSRParams())
    assert float(jnp.max(out.confidence)) == 0.0
    assert float(jnp.max(jnp.abs(out.radiance))) == 0.0


def test_short_rays_and_few_steps_fade_out():
    scene = _scene()
    run = _jit(SSRConfig())
    full = np.asarray(
        run(scene.gbuffer, scene.camera, scene.color, SSRParams()).confidence
    )
    short = run(scene.gbuffer, scene.camera, scene.color, SSRParams(max_distance=1.0))
    check = _far_from_origin_and_edges(scene, 3.0)
    assert np.asarray(short.confidence)[check].mean() < 0.5 * full[check].mean()
    few = _jit(SSRConfig(steps=4))(
        scene.gbuffer, scene.camera, scene.color, SSRParams()
    )
    assert np.asarray(few.confidence)[check].mean() < 0.5 * full[check].mean()


def test_thickness_decides_whether_rays_pass_behind_a_foreground_step():
    """A wall block pulled 1 m toward the camera: rays that pass behind it hit
    it only if `thickness` says it is solid that far back."""
    scene = _scene()
    z = np.array(scene.gbuffer.view_z)
    wall = ~scene.floor & np.isfinite(z)
    block = np.zeros_like(wall)
    block[8:20, 20:44] = True
    block &= wall
    z[block] -= 1.0
    gb = with_view_z(scene.gbuffer, jnp.asarray(z))
    run = _jit(SSRConfig())
    thin = run(gb, scene.camera, scene.color, SSRParams(thickness=0.05))
    thick = run(gb, scene.camera, scene.color, SSRParams(thickness=3.0))
    # Floor pixels whose (unoccluded) reflection lies behind the block.
    hx = np.clip(scene.hit_px[..., 0].astype(int), 0, 63)
    hy = np.clip(scene.hit_px[..., 1].astype(int), 0, 47)
    behind = _far_from_origin_and_edges(scene, 3.0) & block[hy, hx]
    assert behind.sum() > 50
    # Thin: rays that pass behind the block find nothing there (the wall behind
    # it is not in the depth buffer); thick: the block swallows them.
    c_thin = np.asarray(thin.confidence)[behind]
    c_thick = np.asarray(thick.confidence)[behind]
    assert np.mean(c_thin < 0.01) > 0.3, np.mean(c_thin < 0.01)
    assert np.mean(c_thick > 0.99) > 0.9, np.mean(c_thick > 0.99)


HIZ = SSRConfig(steps=32, refine_steps=4, traversal="hiz")


def test_hiz_finds_the_same_hits_as_the_linear_march_in_fewer_steps():
    scene = _scene()
    args = (scene.gbuffer, scene.camera, scene.color, SSRParams())
    linear = _jit(SSRConfig())(*args)
    hiz = _jit(HIZ)(*args)
    check = _far_from_origin_and_edges(scene, 3.0)
    conf = np.asarray(hiz.confidence)
    assert conf[check].min() > 0.99
    diff = np.abs(np.asarray(hiz.radiance) - np.asarray(linear.radiance)).max(-1)
    assert diff[check].max() < 1e-3, diff[check].max()
    # Off-screen reflections: nothing, as with the linear march.
    off = scene.floor & ~scene.on_screen
    assert conf[off].max() == 0.0
    # The thickness test is the same: a block pulled 1 m forward swallows the
    # rays behind it only when it is thick.
    z = np.array(scene.gbuffer.view_z)
    block = np.zeros(z.shape, bool)
    block[8:20, 20:44] = ~scene.floor[8:20, 20:44] & np.isfinite(z[8:20, 20:44])
    z[block] -= 1.0
    gb = with_view_z(scene.gbuffer, jnp.asarray(z))
    hx = np.clip(scene.hit_px[..., 0].astype(int), 0, 63)
    hy = np.clip(scene.hit_px[..., 1].astype(int), 0, 47)
    behind = check & block[hy, hx]
    for thickness in (0.05, 3.0):
        params = SSRParams(thickness=thickness)
        a = np.asarray(_jit(HIZ)(gb, scene.camera, scene.color, params).confidence)
        b = np.asarray(
            _jit(SSRConfig())(gb, scene.camera, scene.color, params).confidence
        )
        agree = np.mean((a[behind] > 0.5) == (b[behind] > 0.5))
        assert agree > 0.9, (thickness, agree)


# -- gradients -------------------------------------------------------------------

_FIELDS = (
    "thickness",
    "hit_softness",
    "edge_fade",
    "distance_fade",
    "backface_fade",
    "roughness_scale",
)


def _fd_scene():
    """The gradient check's scene, parameters and loss weights, in float64
    (call under `jax.enable_x64`)."""
    scene = mirror_wall_scene(20, 15, roughness=0.3)
    gb, cam, color = to_float64((scene.gbuffer, scene.camera, scene.color))
    params = to_float64(
        SSRParams(
            thickness=0.3,
            hit_softness=0.2,
            edge_fade=0.3,
            distance_fade=0.6,
            backface_fade=0.5,
            max_distance=4.0,
        )
    )
    return cam, gb, color, params


#: The gradient check's config: its soft test (`hit_softness` 0.2 against a
#: `thickness` of 0.3) spreads a ray's hit mass over ~10 steps behind the wall,
#: so the implicit gradient keeps 12 of them (with the default 4, the
#: thickness gradient is 0.45% off the unrolled one at this point: 0.77685
#: against 0.78039, measured on an AMD EPYC).
GLOSSY_GRAD = SSRConfig(steps=24, refine_steps=2, rays=2, gradient_steps=12)


@pytest.mark.parametrize(
    "config",
    [
        GLOSSY_GRAD,
        pytest.param(
            SSRConfig(steps=24, rays=2, traversal="hiz"),
            # A known gap, not a straddled jump: at a point where central
            # differences with steps 1e-6 and 2.5e-7 agree, the Hi-Z
            # gradient of `hit_softness` is 0.08% off them (-0.39183 against
            # -0.39214, measured on an AMD EPYC, default XLA level); the
            # linear march agrees to 1e-4. Strict, so that a fix is noticed.
            marks=(
                pytest.mark.slow,
                pytest.mark.xfail(
                    strict=True, reason="Hi-Z hit_softness gradient 0.08% off FD"
                ),
            ),
            id="hiz",
        ),
    ],  # fmt: skip
    ids=["linear", "hiz"],
)
def test_gradients_match_finite_differences_float64(config):
    with jax.enable_x64(True):
        cam, gb, color, params = _fd_scene()
        rng = np.random.default_rng(0)
        u_rad = jnp.asarray(rng.standard_normal(color.shape))
        u_conf = jnp.asarray(rng.standard_normal(cam.shape))

        def scalar(p, z, c):
            out = ssr(with_view_z(gb, z), cam, c, p, config=config)
            return jnp.sum(u_rad * out.radiance) + jnp.sum(u_conf * out.confidence)

        f = jax.jit(scalar, compiler_options=_FAST_COMPILE)
        grad = jax.jit(jax.grad(scalar, (0, 1, 2)))
        z = gb.finite_view_z()

        def moved(name, t):
            value = getattr(params, name)
            return eqx.tree_at(lambda p: getattr(p, name), params, value + t)

        fds = [
            check_directional_derivative(
                lambda t, n=name: f(moved(n, t), z, color),
                lambda t, n=name: getattr(grad(moved(n, t), z, color)[0], n),
                what=name,
            )
            for name in _FIELDS
        ]
        assert all(abs(fd) > 1e-4 for fd in fds), dict(zip(_FIELDS, fds, strict=True))
        for which, x in ((1, z), (2, color)):
            for _ in range(2):
                v = jnp.asarray(rng.standard_normal(x.shape))
                v = v / jnp.linalg.norm(v)

                def args(t, which=which, v=v):
                    return (z + t * v, color) if which == 1 else (z, color + t * v)

                check_directional_derivative(
                    lambda t, a=args: f(params, *a(t)),
                    lambda t, a=args, w=which, v=v: jnp.vdot(grad(params, *a(t))[w], v),
                    what=("view_z", "color")[which - 1],
                )


def _both_gradients(cam, gb, color, params, config):
    """Forward outputs and gradients (Params, view_z, colour) of the implicit
    and the unrolled gradient, for `config` in both modes."""
    rng = np.random.default_rng(1)
    u_rad = jnp.asarray(rng.standard_normal(color.shape))
    u_conf = jnp.asarray(rng.standard_normal(cam.shape))
    results = {}
    for mode in ("implicit", "unrolled"):
        cfg = dataclasses.replace(config, gradient=mode)

        def loss(p, z, c, cfg=cfg):
            out = ssr(with_view_z(gb, z), cam, c, p, config=cfg)
            return jnp.sum(u_rad * out.radiance) + jnp.sum(u_conf * out.confidence), out

        results[mode] = jax.jit(jax.value_and_grad(loss, (0, 1, 2), has_aux=True))(
            params, gb.finite_view_z(), color
        )
    return results["implicit"], results["unrolled"]


@pytest.mark.slow  # four gradient compiles per case: ~1-3 min on 2 shared cores
@pytest.mark.parametrize(
    "case",
    ["linear", "hiz", "hostile", "default_params"],
)
def test_implicit_gradient_equals_the_unrolled_one(case):
    """The implicit gradient (nothing of the march differentiated) is the
    unrolled autodiff gradient, to float64 rounding, where its recorded steps
    hold every step that carries a gradient; the forward values are the same.

    `default_params`: at the default `hit_softness` a hit saturates in one
    step, so the default `gradient_steps=4` is exact too."""
    with jax.enable_x64(True):
        cam, gb, color, params = _fd_scene()
        config = GLOSSY_GRAD
        if case == "hiz":
            config = SSRConfig(steps=24, rays=2, traversal="hiz")
        elif case == "hostile":
            cam, gb, color = to_float64(_hostile())
            params = to_float64(SSRParams(hit_softness=0.05))
            config = dataclasses.replace(TINY, gradient_steps=10)
        elif case == "default_params":
            params = to_float64(SSRParams(max_distance=4.0))
            config = GLOSSY
        ((_, out_i), grad_i), ((_, out_u), grad_u) = _both_gradients(
            cam, gb, color, params, config
        )
    # The same forward values: the two modes compile to different programs,
    # which round differently in the last bit (1e-16 measured).
    for a, b in zip(out_i, out_u, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12)
    leaves_i = jax.tree_util.tree_leaves(grad_i)
    leaves_u = jax.tree_util.tree_leaves(grad_u)
    assert any(float(jnp.max(jnp.abs(x))) > 1e-3 for x in leaves_i)
    # Exact but for float64 rounding; with the default params, steps whose
    # `T w (1 - w)` is below 1e-7 are left out (each changes a derivative by
    # at most 1e-7 / hit_softness = 1e-5 of its soft-test argument's): one
    # Params derivative measured -0.393244 against -0.393230 (AMD EPYC); on
    # the hostile G-buffers (hit_softness 0.05) -10.844961 against -10.844933.
    atol = {"default_params": 1e-4, "hostile": 1e-5}.get(case, 1e-9)
    for a, b in zip(leaves_i, leaves_u, strict=True):
        assert bool(jnp.all(jnp.isfinite(a)))
        scale = max(float(jnp.max(jnp.abs(b))), 1.0)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0,
                                   atol=atol * scale)  # fmt: skip


@pytest.mark.slow  # three gradient compiles at 32x24: ~1-2 min
def test_implicit_gradient_memory_does_not_grow_with_steps():
    """XLA's temp size of the compiled gradient: the same at 8 and 64 steps for
    the implicit gradient (810 592 bytes each at 32x24, measured), larger for
    the unrolled one at 64 steps (972 392), which stores the march's carry."""
    scene = _scene(32, 24)

    def temp_bytes(steps, mode):
        config = SSRConfig(steps=steps, refine_steps=2, gradient=mode)

        def loss(p, z, c):
            out = ssr(with_view_z(scene.gbuffer, z), scene.camera, c, p, config=config)
            return jnp.sum(out.radiance) + jnp.sum(out.confidence)

        args = (SSRParams(), scene.gbuffer.finite_view_z(), scene.color)
        compiled = jax.jit(jax.grad(loss, (0, 1, 2))).lower(*args).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    implicit = (temp_bytes(8, "implicit"), temp_bytes(64, "implicit"))
    assert implicit[1] <= 1.05 * implicit[0], implicit
    unrolled = temp_bytes(64, "unrolled")
    assert unrolled > 1.1 * implicit[1], (unrolled, implicit)


def _hostile(width=17, height=13):
    """Sky rows, depth steps of 1e4, NaN, negative depth, zero normals."""
    scene = mirror_wall_scene(width, height, roughness=0.2)
    rng = np.random.default_rng(3)
    z = np.array(scene.gbuffer.view_z)
    z[rng.random(z.shape) < 0.2] *= 1e4
    z[0, :] = np.inf
    z[1, 1] = np.nan
    z[2, 2] = -1.0
    normal = np.array(scene.gbuffer.normal)
    normal[rng.random(z.shape) < 0.2] = 0.0
    gb = ssfx.GBuffer.from_view_z(
        scene.camera,
        jnp.asarray(z),
        jnp.asarray(normal),
        roughness=0.2 * np.ones(z.shape, np.float32),
    )
    gb = eqx.tree_at(lambda g: g.normal, gb, jnp.asarray(normal))
    return scene.camera, gb, scene.color


@pytest.mark.slow  # 50-100 s; tests/test_hostile.py checks SSR's policy by default
def test_hostile_gbuffers_give_finite_values_and_gradients():
    cam, gb, color = _hostile()
    out = _jit(TINY)(gb, cam, color, SSRParams())
    hiz = _jit(SSRConfig(steps=12, refine_steps=1, traversal="hiz"))
    for leaf in (*out, *hiz(gb, cam, color, SSRParams())):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert bool(jnp.all((out.confidence >= 0) & (out.confidence <= 1)))
    assert float(jnp.max(out.confidence[np.asarray(gb.sky)])) == 0.0
    with jax.enable_x64(True):
        cam64, gb64, c64 = to_float64((cam, gb, color))
        p64 = to_float64(SSRParams())

        def loss(p, z, c):
            out = ssr(with_view_z(gb64, z), cam64, c, p, config=TINY)
            return jnp.sum(out.radiance) + jnp.sum(out.confidence)

        grads = jax.jit(jax.grad(loss, (0, 1, 2)))(p64, gb64.finite_view_z(), c64)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    # 1x1: the only ray leaves the screen at once.
    scene = mirror_wall_scene(1, 1)

    def one(p, z):
        out = ssr(
            with_view_z(scene.gbuffer, z), scene.camera, scene.color, p, config=TINY
        )
        return jnp.sum(out.confidence), out

    (_, out), grads = jax.jit(jax.value_and_grad(one, (0, 1), has_aux=True))(
        SSRParams(), scene.gbuffer.finite_view_z()
    )
    assert float(out.confidence[0, 0]) == 0.0
    for leaf in jax.tree_util.tree_leaves(grads):
        assert bool(jnp.all(jnp.isfinite(leaf)))


# -- transformations -------------------------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_eager_vmap_recompiles_and_keys():
    scene = _scene(16, 12, roughness=0.3)
    gb, cam, color = scene.gbuffer, scene.camera, scene.color
    params = SSRParams(thickness=0.3)
    traces = []

    @functools.partial(jax.jit, compiler_options=_FAST_COMPILE)
    def f(gb, cam, color, params, key):
        traces.append(1)
        return ssr(gb, cam, color, params, config=TINY, key=key)

    key = jax.random.key(0)
    eager = ssr(gb, cam, color, params, config=TINY)
    jitted = f(gb, cam, color, params, key)
    for a, b in zip(eager, jitted, strict=True):  # float32 rounding: ~1e-5
        np.testing.assert_allclose(a, b, atol=1e-4)
    f(gb, cam, color, SSRParams(thickness=0.7, edge_fade=0.2, stride=2.0), key)
    f(gb, cam, color, SSRParams(max_distance=np.float32(3), hit_softness=0), key)
    assert len(traces) == 1, "new Params values must not recompile"
    a = f(gb, cam, color, params, jax.random.key(3))
    b = f(gb, cam, color, params, jax.random.key(3))
    c = f(gb, cam, color, params, jax.random.key(4))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert float(jnp.max(jnp.abs(a.radiance - c.radiance))) > 1e-3
    # vmap over frames (G-buffers, cameras, colours) and keys == a loop.
    other = mirror_wall_scene(16, 12, roughness=0.1, origin=(-0.3, 1.2, 2.0))
    stack = functools.partial(jax.tree_util.tree_map, lambda *x: jnp.stack(x))
    keys = jnp.stack([jax.random.key(1), jax.random.key(2)])
    batched = jax.jit(
        jax.vmap(lambda g, c, col, k: ssr(g, c, col, params, config=TINY, key=k)),
        compiler_options=_FAST_COMPILE,
    )(
        stack(gb, other.gbuffer),
        stack(cam, other.camera),
        stack(color, other.color),
        keys,
    )
    for i, s in enumerate((scene, other)):
        one = f(s.gbuffer, s.camera, s.color, params, keys[i])
        np.testing.assert_allclose(batched.radiance[i], one.radiance, atol=1e-5)
        np.testing.assert_allclose(batched.confidence[i], one.confidence, atol=1e-5)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_more_rays_lower_the_noise_of_glossy_reflections():
    scene = _scene(24, 18, roughness=0.25)
    check = scene.floor

    def spread(rays):
        run = _jit(SSRConfig(steps=20, refine_steps=2, rays=rays))
        outs = [
            np.asarray(
                run(
                    scene.gbuffer,
                    scene.camera,
                    scene.color,
                    SSRParams(),
                    jax.random.key(k),
                ).radiance  # fmt: skip
            )
            for k in range(4)
        ]
        return np.std(np.stack(outs), axis=0)[check].mean()

    assert spread(8) < 0.6 * spread(1)


def test_bad_arguments_name_the_argument():
    scene = _scene(16, 12)
    gb, cam, color = scene.gbuffer, scene.camera, scene.color
    with raises_named("color"):
        ssr(gb, cam, color[:, :-1], SSRParams())
    with raises_named("color"):
        ssr(gb, cam, color[..., 0], SSRParams())
    with raises_named("color"):
        ssr(gb, cam, jnp.ones((12, 16, 3), jnp.int32), SSRParams())
    other = mirror_wall_scene(8, 6).camera
    with raises_named("gbuffer"):
        ssr(gb, other, color, SSRParams())
    with raises_named("params"):
        ssr(gb, cam, color, object())
    with raises_named("config"):
        ssr(gb, cam, color, SSRParams(), config=object())
    with raises_named("key"):
        ssr(gb, cam, color, SSRParams(), key=jnp.zeros(3))
    for field, value in (
        ("thickness", -1.0),
        ("max_distance", 0.0),
        ("stride", np.nan),
        ("hit_softness", -0.1),
        ("edge_fade", 0.7),
        ("distance_fade", 0.0),
        ("backface_fade", 1.5),
        ("roughness_scale", -2.0),
    ):
        with raises_named(field):
            SSRParams(**{field: value})
    with raises_named("thickness"):
        SSRParams(thickness=jnp.ones(2))
    for field, value in (
        ("steps", 0),
        ("refine_steps", -1),
        ("rays", 1.5),
        ("traversal", "bvh"),
        ("hiz_levels", -1),
        ("gradient_steps", 0),
        ("gradient", "finite_differences"),
    ):
        with raises_named(field):
            SSRConfig(**{field: value})
    # Values that arrive traced are checked at run time, naming the field.
    with pytest.raises(Exception, match="thickness"):
        jax.jit(lambda t: ssr(gb, cam, color, SSRParams(thickness=t)).confidence)(
            jnp.float32(-1.0)
        )


def test_bounds_cover_every_field():
    fields = {f.name for f in __import__("dataclasses").fields(SSRParams)}
    assert set(SSRParams.bounds()) == fields
    for name, (lo, hi) in SSRParams.bounds().items():
        inside = (lo + (hi if hi is not None else lo + 2.0)) / 2
        SSRParams(**{name: inside})  # the middle of the interval is valid


def test_params_declare_units_and_the_old_intervals():
    """Each field's unit, and the valid interval with its closed ends (the
    checks of the construction, of traced values and of the fit domain)."""
    assert SSRParams.units() == {
        "max_distance": "world units",
        "thickness": "world units",
        "stride": "pixels",
        "hit_softness": "world units",
        "edge_fade": "dimensionless",
        "distance_fade": "dimensionless",
        "backface_fade": "dimensionless",
        "roughness_scale": "dimensionless",
        "roughness_cutoff": "dimensionless",
    }
    SSRParams(hit_softness=0.0)  # the hard test is valid
    SSRParams(edge_fade=0.5, distance_fade=1.0, backface_fade=1.0)  # closed ends
    for field, value in (
        ("edge_fade", 0.0),
        ("edge_fade", 0.5001),
        ("distance_fade", 1.0001),
        ("backface_fade", 0.0),
        ("stride", 0.0),
        ("thickness", np.inf),
    ):
        with raises_named(field):
            SSRParams(**{field: value})
    assert SSRParams.bounds()["hit_softness"] == (0.0, None)
    assert SSRParams.bounds()["edge_fade"] == (0.0, 0.5)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_rough_surfaces_get_no_reflection_and_the_cutoff_has_a_gradient():
    """An all-diffuse scene (roughness 1, as Mitsuba's Cornell box in a
    data_gen G-buffer) gets confidence 0 at the default cutoff; below the
    fade nothing changes; inside it the cutoff has a gradient."""
    cheap = SSRConfig(steps=12, refine_steps=1, rays=1)
    rough = _scene(16, 12, roughness=1.0)
    out = _jit(cheap)(rough.gbuffer, rough.camera, rough.color, SSRParams())
    assert float(jnp.max(out.confidence)) == 0.0
    assert float(jnp.max(jnp.abs(out.radiance))) == 0.0
    glossy = _scene(16, 12, roughness=0.3)
    args = (glossy.gbuffer, glossy.camera, glossy.color)
    a = _jit(cheap)(*args, SSRParams())
    b = _jit(cheap)(*args, SSRParams(roughness_cutoff=0.45))  # fade 0.35..0.45
    floor = np.asarray(glossy.gbuffer.roughness) < 1
    np.testing.assert_array_equal(np.asarray(a.confidence)[floor],
                                  np.asarray(b.confidence)[floor])  # fmt: skip
    c = _jit(cheap)(*args, SSRParams(roughness_cutoff=0.35))
    np.testing.assert_allclose(
        np.asarray(c.confidence)[floor], 0.5 * np.asarray(a.confidence)[floor],
        rtol=1e-5, atol=1e-7,
    )  # fmt: skip

    def mean_confidence(cutoff):
        return jnp.mean(ssr(*args, SSRParams(roughness_cutoff=cutoff),
                            config=cheap).confidence)  # fmt: skip

    grad = float(jax.grad(mean_confidence)(jnp.float32(0.35)))
    assert grad > 0
    fd = (float(mean_confidence(0.351)) - float(mean_confidence(0.349))) / 0.002
    np.testing.assert_allclose(grad, fd, rtol=1e-2)
