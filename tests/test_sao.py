"""SAO: the estimator against NumPy, the depth pyramid, analytic cases,
convergence, gradients, transformations, bad input."""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ssfx import _screen
from ssfx._checks import resolve_key
from ssfx.ao import SAOConfig, SAOParams, sao, tiled_noise
from ssfx.ao._sao import (
    EPSILON,
    _fetch_level,
    pyramid_tables,
    spiral,
    tap_level,
)

from ._ao_scenes import (
    check_gradients,
    check_transformations,
    crease_reference_av,
    crease_scene,
    facing_plane,
    hostile_scene,
    to_float64,
    with_view_z,
)
from .helpers import plane_gbuffer, raises_named, tilted_camera


@functools.cache
def _jit(config):
    """`sao` with a fixed config, compiled once per config."""
    return jax.jit(lambda gb, cam, params, key=None, radius=0.5: sao(
        gb, cam, params, radius=radius, config=config, key=key
    ))  # fmt: skip


def _max_radius_px(gb, cam, radius):
    z = np.asarray(gb.view_z)[np.asarray(~gb.sky)]
    return float(radius * cam.focal_px / z.min())


# -- the depth pyramid -------------------------------------------------------------


def test_pyramid_is_a_rotated_grid_subsample_never_an_average():
    h, w, levels = 13, 9, 4
    tables = pyramid_tables(h, w, levels)
    assert tables.shapes == ((13, 9), (7, 5), (4, 3), (2, 2), (1, 1))
    fine_y, fine_x = np.divmod(tables.source, w)
    previous = np.arange(h * w).reshape(h, w)
    for k, (hk, wk) in enumerate(tables.shapes):
        start = tables.offsets[k]
        assert tables.widths[k] == wk
        level = tables.source[start : start + hk * wk].reshape(hk, wk)
        fy, fx = fine_y[start : start + hk * wk], fine_x[start : start + hk * wk]
        # Every kept depth is one real pixel of the 2^k block it stands for.
        y, x = np.mgrid[0:hk, 0:wk]
        np.testing.assert_array_equal(fy.reshape(hk, wk) >> k, y)
        np.testing.assert_array_equal(fx.reshape(hk, wk) >> k, x)
        if k == 0:
            np.testing.assert_array_equal(level, previous)
            continue
        # The reference minification rule: (2x + ((y & 1) ^ 1), 2y + ((x & 1)
        # ^ 1)) of the level above, clamped into it at odd sizes.
        ph, pw = previous.shape
        for yy in range(hk):
            for xx in range(wk):
                sx = min(2 * xx + ((yy & 1) ^ 1), pw - 1)
                sy = min(2 * yy + ((xx & 1) ^ 1), ph - 1)
                assert level[yy, xx] == previous[sy, sx], (k, yy, xx)
        previous = level
    # Rotated grid: the four corners of the 2x2 blocks all survive somewhere
    # on level 1 (no level is biased toward one corner).
    start, (h1, w1) = tables.offsets[1], tables.shapes[1]
    level1 = slice(start, start + h1 * w1)
    corners = {(a & 1, b & 1) for a, b in np.stack([fine_y, fine_x], -1)[level1]}
    assert corners == {(0, 0), (0, 1), (1, 0), (1, 1)}


def test_taps_read_the_level_of_the_paper():
    h = jnp.asarray([0.0, 0.3, 1.0, 15.9, 16.0, 31.9, 32.0, 64.0, 128.0, 1e4])
    np.testing.assert_array_equal(tap_level(h, 5), [0, 0, 0, 0, 1, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(tap_level(h, 2), [0, 0, 0, 0, 1, 1, 2, 2, 2, 2])


def test_level_fetch_rebuilds_at_the_full_resolution_centre():
    cam, gb = hostile_scene(17, 13)
    geometry = _screen.view_geometry(gb, cam)
    tables = pyramid_tables(13, 17, 3)
    pyramid = jnp.take(geometry.depth_code, jnp.asarray(tables.source))
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(-3, 20, 400), jnp.float32)
    y = jnp.asarray(rng.uniform(-3, 16, 400), jnp.float32)
    direct = _screen.fetch_view_position(geometry, cam, x, y)
    zero = _fetch_level(geometry, cam, pyramid, tables, x, y, jnp.zeros(400, int))
    for a, b in zip(direct, zero, strict=True):
        np.testing.assert_array_equal(a, b)
    level = jnp.asarray(rng.integers(0, 4, 400))
    q = _fetch_level(geometry, cam, pyramid, tables, x, y, level)
    # The depth is the pyramid's pixel covering the tap's full-resolution pixel;
    # the ray is the full-resolution pixel's.
    ix = np.clip(np.floor(np.asarray(x)), 0, 16).astype(int)
    iy = np.clip(np.floor(np.asarray(y)), 0, 12).astype(int)
    lv = np.asarray(level)
    index = tables.offsets[lv] + (iy >> lv) * tables.widths[lv] + (ix >> lv)
    code = np.asarray(geometry.depth_code)[tables.source[index]]
    inside = np.asarray(direct.valid) > 0
    np.testing.assert_array_equal(q.valid, direct.valid)
    np.testing.assert_array_equal(np.asarray(q.sky), inside & (code <= 0))
    z = np.where(inside & (code > 0), code, 0.0)
    np.testing.assert_array_equal(q.z, z)
    f = float(cam.focal_px)
    ray_x, ray_y = (ix + 0.5 - 0.5 * 17) / f, (0.5 * 13 - 0.5 - iy) / f
    np.testing.assert_allclose(np.asarray(q.x), ray_x * z, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(q.y), ray_y * z, rtol=1e-6, atol=1e-6)


# -- the estimator -----------------------------------------------------------------


def _numpy_sao(gb, cam, params, radius, config, key):
    """The estimator of the docstring in float64, one pixel and tap at a time
    (no blur). Also returns the pixels with a tap within 1e-3 px of a pixel
    edge or a level change, where float32 may read another pixel."""
    h, w = cam.shape
    f = float(cam.focal_px)
    view_z = np.asarray(gb.view_z, np.float64)
    sky = np.asarray(gb.sky)
    code = np.where(sky, 0.0, view_z).reshape(-1)
    normal = np.asarray(gb.view_normal(cam), np.float64)
    tables = pyramid_tables(h, w, config.mip_levels)
    phi = 2 * np.pi * np.asarray(tiled_noise(resolve_key(key), (h, w), channels=1))
    r = radius * float(params.radius_multiplier)
    bias, intensity = float(params.bias), float(params.intensity)

    def point(ix, iy, z):
        x, y = (ix + 0.5 - 0.5 * w) / f, (0.5 * h - 0.5 - iy) / f
        return np.array([x * z, y * z, z])

    def near_edge(t):
        return abs(t - round(t)) < 1e-3

    out, ambiguous = np.ones((h, w)), np.zeros((h, w), bool)
    for py in range(h):
        for px in range(w):
            if sky[py, px]:
                continue
            c, n = point(px, py, view_z[py, px]), normal[py, px]
            r_px = r * f / view_z[py, px]
            total, valid = 0.0, 0
            for i in range(config.samples):
                alpha = (i + 0.5) / config.samples
                angle = 2 * np.pi * alpha * config.turns + phi[py, px, 0]
                d = r_px * alpha
                x, y = px + 0.5 + d * np.cos(angle), py + 0.5 + d * np.sin(angle)
                level = np.floor(np.log2(max(d, 1.0))) - 3
                ambiguous[py, px] |= near_edge(x) or near_edge(y)
                ambiguous[py, px] |= d > 1 and near_edge(np.log2(d))
                if not (0 <= x < w and 0 <= y < h):
                    continue
                valid += 1
                ix, iy = int(x), int(y)
                k = int(np.clip(level, 0, config.mip_levels))
                index = tables.offsets[k] + (iy >> k) * tables.widths[k] + (ix >> k)
                z = code[tables.source[index]]
                if z <= 0:
                    continue  # sky: unoccluded
                v = point(ix, iy, z) - c
                vv, vn = v @ v, v @ n
                fall = max(r * r - vv, 0.0) ** 3 / r**6
                total += fall * max((vn - bias) / (vv + EPSILON), 0.0)
            if valid:
                a = max(0.0, 1.0 - intensity * 5.0 / valid * total)
                out[py, px] = a ** float(params.power)
    return out, ambiguous


@pytest.mark.parametrize("mip_levels", [0, 2])
def test_matches_the_paper_estimator_written_in_numpy(mip_levels):
    cam, gb, _, _ = crease_scene(23, 17)
    radius = 3.0  # r_px up to ~30: the outer taps read level 1 and 2
    assert _max_radius_px(gb, cam, radius) > 32
    config = SAOConfig(samples=7, turns=3, mip_levels=mip_levels, blur_passes=0)
    params = SAOParams(radius_multiplier=0.9, intensity=1.3, bias=0.02, power=1.4)
    key = jax.random.key(5)
    av = np.asarray(_jit(config)(gb, cam, params, key, radius))
    expected, ambiguous = _numpy_sao(gb, cam, params, radius, config, key)
    assert float(np.min(expected)) < 0.5, "the crease must occlude something"
    assert ambiguous.mean() < 0.1, ambiguous.mean()
    np.testing.assert_allclose(av[~ambiguous], expected[~ambiguous], atol=2e-5)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_mip_levels_change_only_far_taps():
    cam, gb, _, floor = crease_scene(95, 71)

    def f(config, radius):
        return _jit(config)(gb, cam, SAOParams(), None, radius)

    # Small radius: every tap within 16 px, so the pyramid is never read.
    assert _max_radius_px(gb, cam, 0.25) < 16
    np.testing.assert_array_equal(
        f(SAOConfig(mip_levels=0), 0.25), f(SAOConfig(mip_levels=5), 0.25)
    )
    full, mip = f(SAOConfig(mip_levels=0), 1.0), f(SAOConfig(mip_levels=5), 1.0)
    assert float(jnp.max(jnp.abs(full - mip))) > 1e-4, "the pyramid must be read"
    # Measured: max |difference| 0.012, mean over the floor 0.0008.
    assert float(jnp.mean(jnp.abs(full - mip)[floor])) < 0.005


# -- analytic cases -----------------------------------------------------------------


@pytest.mark.parametrize("mip_levels", [0, 5])
def test_planes_are_unoccluded_everywhere_including_borders(mip_levels):
    f = _jit(SAOConfig(mip_levels=mip_levels))
    # A facing plane has one depth: exact at every level of the pyramid.
    cam, gb = facing_plane(17, 13)
    np.testing.assert_array_equal(f(gb, cam, SAOParams(), None, 1.0), 1.0)
    np.testing.assert_array_equal(f(gb, cam, SAOParams(bias=0.0), None, 1.0), 1.0)
    # A tilted plane with sky rows: points are rebuilt on the plane, so the
    # full-resolution reads are exact with the default bias.
    cam = tilted_camera(64, 48)
    gb = plane_gbuffer(cam, sky_rows=2)
    assert _max_radius_px(gb, cam, 1.5) > 32  # far taps read levels 1 and 2
    av = f(gb, cam, SAOParams(), None, 1.5)
    assert bool(jnp.all(av[:2] == 1.0)), "sky pixels must be exactly 1"
    if mip_levels == 0:
        np.testing.assert_array_equal(av, 1.0)
    else:
        # A coarse level's depth belongs to a neighbour of the tap's pixel and
        # is rebuilt at the tap's centre: off the plane by the depth change
        # across the 2^k block (measured min 0.993: the pyramid's price).
        assert float(jnp.min(av)) > 0.98
    # Without the bias only float32 rounding of far points remains (measured
    # min 0.998 at full resolution, at pixels ~850 units away near the
    # horizon; 0.991 with the pyramid).
    av = f(gb, cam, SAOParams(bias=0.0), None, 1.5)
    np.testing.assert_allclose(av, 1.0, atol=0.02 if mip_levels else 5e-3)


# SAO's falloff `(1 - v.v / R^2)^3` fades occluders long before the radius, and
# its weight `(v.n) / (v.v + epsilon)` grows without bound next to an occluder,
# so it approximates the constant-falloff quadrature only roughly by design.
# Measured (47x35, R = 0.6, floor points 0.06 to 0.93 from the wall, mean of
# four keys): max error 0.11, too bright at mid distances (+0.10 at 0.55 R) and
# too dark next to the wall (-0.11 at 0.1 R); exact beyond the radius.
CREASE_TOLERANCE = 0.15


def test_crease_matches_the_quadrature_and_is_monotone():
    cam, gb, position, floor = crease_scene()
    radius, row = 0.6, 24
    cols = np.where(floor[row])[0]
    distance = position[row, cols, 0]
    near = distance < 0.95
    cols, distance = cols[near], distance[near]
    reference = np.array([crease_reference_av(d, radius) for d in distance])
    f = _jit(SAOConfig())
    av = np.mean(
        [
            np.asarray(f(gb, cam, SAOParams(), jax.random.key(s), radius))[row, cols]
            for s in range(4)
        ],
        0,
    )
    error = np.abs(av - reference)
    assert error.max() < CREASE_TOLERANCE, (av, reference)
    assert error[distance > radius].max() < 5e-3  # nothing within the radius
    assert np.all(np.diff(av) <= 2e-3), av
    assert av[-1] < 0.7 and av[0] > 0.99


def test_estimates_converge_as_samples_grow():
    cam, gb, _, floor = crease_scene()
    keys = [jax.random.key(s) for s in range(6)]

    def spread(samples):
        f = _jit(SAOConfig(samples=samples, blur_passes=0))
        runs = np.stack([np.asarray(f(gb, cam, SAOParams(), k, 0.6)) for k in keys])
        return runs.std(0)[floor].mean()

    few, many = spread(3), spread(33)
    assert many < 0.6 * few, (few, many)


# -- gradients ----------------------------------------------------------------------

_FIELDS = ("radius_multiplier", "intensity", "bias", "power", "blur_depth_sigma")


def test_gradients_match_finite_differences_in_float64():
    cam, gb, _, _ = crease_scene(17, 13)  # built in float32, cast below
    radius = 3.0  # r_px up to ~20: the outer taps read pyramid level 1
    assert _max_radius_px(gb, cam, radius) > 16
    with jax.enable_x64(True):
        cam, gb = to_float64(cam), to_float64(gb)
        # A 3-tap blur keeps the float64 gradient's compile short.
        config = SAOConfig(samples=5, turns=2, mip_levels=1, blur_radius=1)
        params = to_float64(
            SAOParams(radius_multiplier=0.9, intensity=0.8, bias=0.02, power=1.3)
        )
        view_z = jnp.where(gb.sky, 3.0, gb.view_z)
        check_gradients(
            lambda p, z: sao(with_view_z(gb, z), cam, p, radius=radius, config=config),
            params,
            view_z,
            fields=_FIELDS,
        )


@pytest.mark.parametrize("size", [(1, 1), (17, 13)])
def test_hostile_gbuffers_give_finite_values_and_gradients(size):
    cam, gb = hostile_scene(*size)
    config = SAOConfig(samples=5, mip_levels=2)

    def loss(params, view_z):
        av = sao(with_view_z(gb, view_z), cam, params, radius=2.0, config=config)
        return jnp.sum(av), av

    grad = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
    (g_params, g_z), av = grad(SAOParams(), gb.view_z)
    assert bool(jnp.all(jnp.isfinite(av))) and bool(jnp.all((av >= 0) & (av <= 1)))
    assert bool(jnp.all(av[np.asarray(gb.sky)] == 1.0))
    for leaf in jax.tree_util.tree_leaves((g_params, g_z)):
        assert bool(jnp.all(jnp.isfinite(leaf)))


def test_all_taps_off_screen_reads_one():
    cam, gb = facing_plane(1, 1)
    av = _jit(SAOConfig(samples=4))(gb, cam, SAOParams(), None, 50.0)
    np.testing.assert_array_equal(av, 1.0)


# -- transformations and randomness ---------------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_vmap_no_recompile_and_keys():
    check_transformations(
        sao,
        SAOConfig(samples=6, mip_levels=1),
        SAOParams(),
        SAOParams(radius_multiplier=0.875, intensity=1.5, bias=0.02, power=2.0),
    )


def test_spiral_is_the_papers():
    table = spiral(11, 7)
    alpha = (np.arange(11) + 0.5) / 11
    np.testing.assert_allclose(table[:, 0], alpha, rtol=1e-6)
    angle = 2 * np.pi * alpha * 7
    np.testing.assert_allclose(table[:, 1], np.cos(angle), atol=1e-6)
    np.testing.assert_allclose(table[:, 2], np.sin(angle), atol=1e-6)
    assert SAOConfig().samples == 11 and SAOConfig().turns == 7
    assert SAOConfig().mip_levels == 5


# -- bad input ------------------------------------------------------------------------


def test_bad_input_names_the_argument():
    cam, gb = facing_plane(17, 13)
    other, _ = facing_plane(16, 13)
    with raises_named("gbuffer"):
        sao(gb, other, SAOParams())
    for name in ("samples", "turns"):
        for bad in (0, -1, 2.5, True):
            with raises_named(name):
                SAOConfig(**{name: bad})
    for name in ("mip_levels", "blur_passes", "blur_radius"):
        with raises_named(name):
            SAOConfig(**{name: -1})
    with raises_named("config"):
        sao(gb, cam, SAOParams(), config=8)
    with raises_named("params"):
        sao(gb, cam, SAOConfig())
    for bad in (-1.0, 0.0, float("nan"), float("inf")):
        with raises_named("radius"):
            sao(gb, cam, SAOParams(), radius=bad)
        with raises_named("radius_multiplier"):
            SAOParams(radius_multiplier=bad)
        with raises_named("power"):
            SAOParams(power=bad)
    for name in ("intensity", "bias"):
        with raises_named(name):
            SAOParams(**{name: -0.1})
    with raises_named("bias"):
        SAOParams(bias=jnp.zeros(2))
    # Values that arrive traced are checked at run time.
    with pytest.raises(Exception, match="radius"):
        jax.block_until_ready(_jit(SAOConfig())(gb, cam, SAOParams(), None, 0.0))
    traced = jax.jit(
        lambda x: sao(gb, cam, eqx.tree_at(lambda p: p.intensity, SAOParams(), x))
    )
    with pytest.raises(Exception, match="intensity"):
        jax.block_until_ready(traced(jnp.asarray(-1.0)))
