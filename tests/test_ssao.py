"""SSAO: analytic cases, convergence, gradients, transformations, bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ssfx.ao import SSAOConfig, SSAOParams, ssao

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
from .helpers import plane_gbuffer, raises_named, tilted_camera

VARIANTS = ("hemisphere", "sphere")


def _jit(config):
    """`ssao` with a fixed config, compiled (eager dispatch is slow in tests)."""
    return jax.jit(lambda gb, cam, params, key=None, radius=0.5: ssao(
        gb, cam, params, radius=radius, config=config, key=key
    ))  # fmt: skip


@pytest.fixture(scope="module")
def crease():
    return crease_scene()


# -- analytic cases -------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_planes_are_unoccluded_everywhere_including_borders(variant):
    f = _jit(SSAOConfig(samples=16, variant=variant))
    cam, gb = facing_plane(17, 13)
    av = f(gb, cam, SSAOParams(), radius=1.0)
    assert av.shape == (13, 17)
    np.testing.assert_allclose(av, 1.0, atol=1e-3)
    # Tilted plane, seen down to grazing angles, with sky rows above it.
    cam = tilted_camera(17, 13)
    gb = plane_gbuffer(cam, sky_rows=2)
    av = f(gb, cam, SSAOParams(), radius=0.5)
    np.testing.assert_allclose(av, 1.0, atol=1e-3)
    assert bool(jnp.all(av[:2] == 1.0)), "sky pixels must be exactly 1"


# Screen-space tolerance against the quadrature of the AV definition (constant
# falloff, R = 0.6, floor points 0.06 to 0.9 from the wall, 47x35 image, mean of
# four keys). The hemisphere estimator is unbiased for this height field up to
# the depth buffer's discretisation and the blur, which mixes floor and wall
# pixels of similar depth (measured max error 0.056); the sphere variant is
# Crysis's (measured 0.046).
CREASE_TOLERANCE = {"hemisphere": 0.08, "sphere": 0.08}


@pytest.mark.parametrize("variant", VARIANTS)
def test_crease_matches_the_quadrature_and_is_monotone(crease, variant):
    cam, gb, position, floor = crease
    radius, row = 0.6, 24
    cols = np.where(floor[row])[0]
    distance = position[row, cols, 0]
    near = distance < 0.95
    cols, distance = cols[near], distance[near]
    reference = np.array([crease_reference_av(d, radius) for d in distance])
    config = SSAOConfig(samples=32, variant=variant, falloff="constant")
    f = jax.jit(
        lambda k: ssao(gb, cam, SSAOParams(), radius=radius, config=config, key=k)
    )
    av = np.mean([np.asarray(f(jax.random.key(s)))[row, cols] for s in range(4)], 0)
    err = np.abs(av - reference)
    assert err.max() < CREASE_TOLERANCE[variant], (av, reference)
    # Closer to the wall is darker (cols run toward the wall).
    assert np.all(np.diff(av) <= 2e-3), av
    assert av[-1] < 0.7 and av[0] > 0.99


def test_estimates_converge_as_samples_grow(crease):
    cam, gb, _, floor = crease
    keys = [jax.random.key(s) for s in range(6)]

    def spread(samples):
        config = SSAOConfig(samples=samples, blur_passes=0, falloff="linear")
        f = jax.jit(
            lambda k: ssao(gb, cam, SSAOParams(), radius=0.6, config=config, key=k)
        )
        runs = np.stack([np.asarray(f(k)) for k in keys])
        return runs.std(0)[floor].mean()

    few, many = spread(4), spread(32)
    assert many < 0.6 * few, (few, many)


# -- gradients ------------------------------------------------------------------

_FIELDS = ("radius_multiplier", "bias", "intensity", "softness", "blur_depth_sigma")


@pytest.mark.parametrize("variant", VARIANTS)
def test_gradients_match_finite_differences_in_float64(variant):
    cam, gb, _, _ = crease_scene(17, 13)  # built in float32, cast below
    with jax.enable_x64(True):
        cam, gb = to_float64(cam), to_float64(gb)
        # A 3-tap blur keeps the float64 gradient's compile short.
        config = SSAOConfig(samples=6, variant=variant, blur_radius=1)
        params = to_float64(
            SSAOParams(radius_multiplier=0.9, bias=0.02, softness=0.05, intensity=0.8)
        )
        # Sky pixels get a finite stand-in depth, as a fitted depth would.
        view_z = jnp.where(gb.sky, 3.0, gb.view_z)
        check_gradients(
            lambda p, z: ssao(with_view_z(gb, z), cam, p, radius=1.0, config=config),
            params,
            view_z,
            fields=_FIELDS,
        )


@pytest.mark.parametrize(
    "size", [(1, 1), pytest.param((17, 13), marks=pytest.mark.slow)]
)
def test_hostile_gbuffers_give_finite_values_and_gradients(size):
    cam, gb = hostile_scene(*size)
    config = SSAOConfig(samples=4, variant="hemisphere")

    def loss(params, view_z):
        av = ssao(with_view_z(gb, view_z), cam, params, config=config)
        return jnp.sum(av), av

    grad = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
    (g_params, g_z), av = grad(SSAOParams(), gb.view_z)
    assert bool(jnp.all(jnp.isfinite(av))) and bool(jnp.all((av >= 0) & (av <= 1)))
    for leaf in jax.tree_util.tree_leaves((g_params, g_z)):
        assert bool(jnp.all(jnp.isfinite(leaf)))


def test_all_samples_off_screen_reads_one():
    cam, gb = facing_plane(1, 1)
    # A one-pixel image: every sample leaves the pixel, so none survives.
    av = _jit(SSAOConfig(samples=8))(gb, cam, SSAOParams(), radius=50.0)
    np.testing.assert_array_equal(av, 1.0)


def test_hard_test_limit_on_a_depth_step(monkeypatch):
    config = SSAOConfig(samples=8, blur_passes=0, falloff="linear")
    check_hard_test_limit(
        monkeypatch,
        lambda: _jit(config),
        lambda s: SSAOParams(radius_multiplier=1.6, softness=s),
        (1e-2, 1e-3, 1e-9),
    )


# -- transformations and randomness ----------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_vmap_no_recompile_and_keys():
    check_transformations(
        ssao,
        SSAOConfig(samples=8),
        SSAOParams(),
        SSAOParams(radius_multiplier=0.875, bias=0.02, softness=0.01),
    )


# -- bad input ------------------------------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_bad_input_names_the_argument():
    cam, gb = facing_plane(17, 13)
    other, _ = facing_plane(16, 13)
    with raises_named("gbuffer"):
        ssao(gb, other, SSAOParams())
    with raises_named("samples"):
        SSAOConfig(samples=-1)
    with raises_named("samples"):
        SSAOConfig(samples=0)
    with raises_named("samples"):
        SSAOConfig(samples=5, variant="sphere")
    with raises_named("variant"):
        SSAOConfig(variant="cube")
    with raises_named("falloff"):
        SSAOConfig(falloff="cubic")
    with raises_named("blur_passes"):
        SSAOConfig(blur_passes=-1)
    with raises_named("blur_radius"):
        SSAOConfig(blur_radius=1.5)
    with raises_named("radius_multiplier"):
        SSAOParams(radius_multiplier=jnp.ones(3))
    for bad in (-1.0, 0.0, float("nan"), float("inf")):
        with raises_named("radius_multiplier"):
            SSAOParams(radius_multiplier=bad)
        with raises_named("radius"):
            ssao(gb, cam, SSAOParams(), radius=bad)
    with raises_named("config"):
        ssao(gb, cam, SSAOParams(), config="hemisphere")
    with raises_named("softness"):
        SSAOParams(softness=-1.0)
    # Values that arrive traced are checked at run time.
    with pytest.raises(Exception, match="radius"):
        jax.block_until_ready(_jit(SSAOConfig())(gb, cam, SSAOParams(), radius=-1.0))
    traced_softness = jax.jit(
        lambda s: ssao(gb, cam, eqx.tree_at(lambda p: p.softness, SSAOParams(), s))
    )
    with pytest.raises(Exception, match="softness"):
        jax.block_until_ready(traced_softness(jnp.asarray(-1.0)))
