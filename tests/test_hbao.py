"""HBAO: analytic cases, convergence, gradients, transformations, bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ssfx.ao import HBAOConfig, HBAOParams, hbao

from ._ao_scenes import (
    check_gradients,
    check_hard_test_limit,
    check_transformations,
    crease_reference_av,
    crease_scene,
    facing_plane,
    hostile_scene,
    to_float64,
    with_view_z,
)
from .helpers import (
    check_directional_derivative,
    plane_gbuffer,
    raises_named,
    tilted_camera,
)


def _jit(config):
    """`hbao` with a fixed config, compiled (eager dispatch is slow in tests)."""
    return jax.jit(lambda gb, cam, params, key=None, radius=0.5: hbao(
        gb, cam, params, radius=radius, config=config, key=key
    ))  # fmt: skip


# -- analytic cases -------------------------------------------------------------


@pytest.mark.parametrize("angle_bias", [0.0, 0.1])
def test_planes_are_unoccluded_everywhere_including_borders(angle_bias):
    f = _jit(HBAOConfig(directions=8, steps=4))
    params = HBAOParams(angle_bias=angle_bias)
    cam, gb = facing_plane(17, 13)
    av = f(gb, cam, params, radius=1.0)
    assert av.shape == (13, 17)
    np.testing.assert_allclose(av, 1.0, atol=1e-3)
    # Tilted plane down to grazing angles (exact: the tangent is taken in each
    # sample's own slice), with sky rows above it.
    cam = tilted_camera(17, 13)
    gb = plane_gbuffer(cam, sky_rows=2)
    av = f(gb, cam, params, radius=1.0)
    np.testing.assert_allclose(av, 1.0, atol=1e-3)
    assert bool(jnp.all(av[:2] == 1.0)), "sky pixels must be exactly 1"


# Bavoil's HBAO integrates uniform solid angle about the view direction, not the
# cosine to the normal of the AV definition, so it is approximate by design.
# Against the quadrature (constant falloff, R = 0.6, floor points 0.06 to 0.9
# from the wall, 47x35, mean of four keys) the measured max error is 0.04.
CREASE_TOLERANCE = 0.08


def test_crease_matches_the_quadrature_and_is_monotone():
    cam, gb, position, floor = crease_scene()
    radius, row = 0.6, 24
    cols = np.where(floor[row])[0]
    distance = position[row, cols, 0]
    near = distance < 0.95
    cols, distance = cols[near], distance[near]
    reference = np.array([crease_reference_av(d, radius) for d in distance])
    f = _jit(HBAOConfig(directions=8, steps=6, falloff="constant"))
    params = HBAOParams(angle_bias=0.0)
    av = np.mean(
        [
            np.asarray(f(gb, cam, params, jax.random.key(s), radius))[row, cols]
            for s in range(4)
        ],
        0,
    )
    assert np.abs(av - reference).max() < CREASE_TOLERANCE, (av, reference)
    assert np.all(np.diff(av) <= 2e-3), av
    assert av[-1] < 0.7 and av[0] > 0.99


def test_estimates_converge_as_directions_grow():
    cam, gb, _, floor = crease_scene()
    keys = [jax.random.key(s) for s in range(6)]

    def spread(directions):
        f = _jit(HBAOConfig(directions=directions, steps=4, blur_passes=0))
        runs = np.stack([np.asarray(f(gb, cam, HBAOParams(), k, 0.6)) for k in keys])
        return runs.std(0)[floor].mean()

    few, many = spread(2), spread(16)
    assert many < 0.6 * few, (few, many)


# -- gradients ------------------------------------------------------------------

_FIELDS = ("radius_multiplier", "angle_bias", "power", "softness", "blur_depth_sigma")


def test_gradients_match_finite_differences_in_float64():
    cam, gb, _, _ = crease_scene(17, 13)  # built in float32, cast below
    with jax.enable_x64(True):
        cam, gb = to_float64(cam), to_float64(gb)
        # Constant falloff: the smooth range cut (softness) is in play.
        # A 3-tap blur keeps the float64 gradient's compile short.
        # The hand-written backward pass (the autodiff one is checked against
        # it below).
        config = HBAOConfig(
            directions=3, steps=3, falloff="constant", blur_radius=1,
            gradient="hand-written",
        )  # fmt: skip
        params = to_float64(
            HBAOParams(radius_multiplier=0.9, angle_bias=0.05, power=1.3, softness=0.05)
        )
        view_z = jnp.where(gb.sky, 3.0, gb.view_z)
        check_gradients(
            lambda p, z: hbao(with_view_z(gb, z), cam, p, radius=1.0, config=config),
            params,
            view_z,
            fields=_FIELDS,
        )


def _gradients(gb, cam, params, config, radius):
    """Reverse-mode gradients of `u . hbao` w.r.t. Params, depth and normal."""
    u = jnp.asarray(np.random.default_rng(2).standard_normal(cam.shape))

    def scalar(p, z, n):
        g = eqx.tree_at(lambda b: (b.view_z, b.normal), gb, (z, n))
        return jnp.sum(u * hbao(g, cam, p, radius=radius, config=config))

    return jax.jit(scalar), jax.jit(jax.grad(scalar, argnums=(0, 1, 2)))


@pytest.mark.slow  # float64 compiles of both gradients: in `make test-slow`
@pytest.mark.parametrize("scene", ["hostile", "crease"])
def test_hand_written_backward_pass_matches_autodiff(scene):
    # The march's hand-written VJP against JAX's gradient of the same forward
    # pass, float64, on a hostile G-buffer (sky row, 1e4 depth steps, zero and
    # random normals, a tilted view, taps off every border; the small
    # projected radius puts consecutive steps on one pixel: ties in the
    # horizon chain) and on the crease (grazing floor, a wall, sky).
    if scene == "hostile":
        cam, gb = hostile_scene(13, 11)
    else:
        cam, gb, _, _ = crease_scene(13, 11)
    with jax.enable_x64(True):
        cam, gb = to_float64(cam), to_float64(gb)
        config = HBAOConfig(directions=3, steps=4, blur_passes=0)
        params = to_float64(HBAOParams(power=1.3, softness=0.05))
        args = (params, jnp.where(gb.sky, 3.0, gb.view_z), gb.normal)
        hand = HBAOConfig(directions=3, steps=4, blur_passes=0, gradient="hand-written")
        value, grad = _gradients(gb, cam, params, hand, 0.5)
        custom, custom_value = grad(*args), value(*args)
        # Forward mode (`jax.jacfwd` in the fits) needs "autodiff".
        with pytest.raises(TypeError, match="forward-mode"):
            jax.jvp(lambda z: value(params, z, gb.normal), (args[1],), (args[1],))
        value, grad = _gradients(gb, cam, params, config, 0.5)
        autodiff, autodiff_value = grad(*args), value(*args)
    assert float(custom_value) == float(autodiff_value)
    for name in _FIELDS:
        np.testing.assert_allclose(
            getattr(custom[0], name), getattr(autodiff[0], name), rtol=1e-9,
            atol=1e-12, err_msg=name,
        )  # fmt: skip
    for a, b, name in zip(custom[1:], autodiff[1:], ("view_z", "normal"), strict=True):
        assert bool(jnp.all(jnp.isfinite(a))), name
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=name)
    assert (
        float(jnp.max(jnp.abs(custom[1]))) > 0
        and float(jnp.max(jnp.abs(custom[2]))) > 0
    )


@pytest.mark.slow  # a float64 gradient compile: in `make test-slow`
def test_normal_gradient_matches_finite_differences_in_float64():
    # Params and depth are checked above (`check_gradients`); the normal here.
    cam, gb, _, _ = crease_scene(13, 11)
    with jax.enable_x64(True):
        cam, gb = to_float64(cam), to_float64(gb)
        config = HBAOConfig(
            directions=3, steps=4, blur_passes=0, gradient="hand-written"
        )
        params = to_float64(HBAOParams(angle_bias=0.05))
        z = jnp.where(gb.sky, 3.0, gb.view_z)
        value, grad = _gradients(gb, cam, params, config, 1.0)
        rng = np.random.default_rng(3)
        for _ in range(2):
            d = jnp.asarray(rng.standard_normal(gb.normal.shape))
            d = d / jnp.linalg.norm(d)
            check_directional_derivative(
                lambda t, d=d: value(params, z, gb.normal + t * d),
                lambda t, d=d: jnp.vdot(grad(params, z, gb.normal + t * d)[2], d),
                eps=1e-6, rtol=1e-4, atol=1e-7, what="normal",
            )  # fmt: skip


@pytest.mark.parametrize(
    "size", [(1, 1), pytest.param((17, 13), marks=pytest.mark.slow)]
)
def test_hostile_gbuffers_give_finite_values_and_gradients(size):
    cam, gb = hostile_scene(*size)
    config = HBAOConfig(directions=4, steps=3, falloff="constant")

    def loss(params, view_z):
        av = hbao(with_view_z(gb, view_z), cam, params, config=config)
        return jnp.sum(av), av

    grad = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
    (g_params, g_z), av = grad(HBAOParams(), gb.view_z)
    assert bool(jnp.all(jnp.isfinite(av))) and bool(jnp.all((av >= 0) & (av <= 1)))
    for leaf in jax.tree_util.tree_leaves((g_params, g_z)):
        assert bool(jnp.all(jnp.isfinite(leaf)))


def test_all_directions_off_screen_reads_one():
    cam, gb = facing_plane(1, 1)
    av = _jit(HBAOConfig(directions=4, steps=2))(gb, cam, HBAOParams(), radius=50.0)
    np.testing.assert_array_equal(av, 1.0)


def test_hard_test_limit_on_a_depth_step(monkeypatch):
    config = HBAOConfig(directions=4, steps=4, falloff="constant", blur_passes=0)
    check_hard_test_limit(
        monkeypatch,
        lambda: _jit(config),
        lambda s: HBAOParams(radius_multiplier=1.6, softness=s),
        (3e-2, 3e-3, 1e-9),
    )


# -- transformations and randomness ----------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_vmap_no_recompile_and_keys():
    check_transformations(
        hbao,
        HBAOConfig(directions=4, steps=3),
        HBAOParams(),
        HBAOParams(radius_multiplier=0.875, angle_bias=0.2, power=2.0),
    )


# -- bad input ------------------------------------------------------------------


def test_bad_input_names_the_argument():
    cam, gb = facing_plane(17, 13)
    other, _ = facing_plane(16, 13)
    with raises_named("gbuffer"):
        hbao(gb, other, HBAOParams())
    with raises_named("directions"):
        HBAOConfig(directions=-2)
    with raises_named("directions"):
        HBAOConfig(directions=0)
    with raises_named("steps"):
        HBAOConfig(steps=-1)
    with raises_named("falloff"):
        HBAOConfig(falloff="quadratic")
    with raises_named("blur_passes"):
        HBAOConfig(blur_passes=-1)
    with raises_named("gradient"):
        HBAOConfig(gradient="manual")
    with raises_named("angle_bias"):
        HBAOParams(angle_bias=jnp.zeros(2))
    with raises_named("config"):
        hbao(gb, cam, HBAOParams(), config=8)
    for bad in (-1.0, 0.0, float("nan"), float("inf")):
        with raises_named("radius"):
            hbao(gb, cam, HBAOParams(), radius=bad)
        with raises_named("radius_multiplier"):
            HBAOParams(radius_multiplier=bad)
    with raises_named("power"):
        HBAOParams(power=-1.0)
    # The declared angle_bias interval [0, pi/2) is enforced.
    with raises_named("angle_bias"):
        HBAOParams(angle_bias=2.0)
    # Values that arrive traced are checked at run time.
    with pytest.raises(Exception, match="radius"):
        jax.block_until_ready(_jit(HBAOConfig())(gb, cam, HBAOParams(), radius=0.0))
    traced_power = jax.jit(
        lambda x: hbao(gb, cam, eqx.tree_at(lambda p: p.power, HBAOParams(), x))
    )
    with pytest.raises(Exception, match="power"):
        jax.block_until_ready(traced_power(jnp.asarray(-1.0)))
