"""Depth of field (`ssfx.dof`): the thin-lens CoC, the gather's invariants,
gradients, hostile G-buffers, transformations, bad input and a recovery fit."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx
from ssfx.dof import SPIRAL_TAPS, DoFConfig, DoFParams, circle_of_confusion, dof

from ._ao_scenes import to_float64
from .helpers import directional_fd_check, raises_named

#: A small gather keeps the compiles of this file short (CoCs here stay < 5 px).
#: The default sampling (the exact dense gather); `TAPS` is the 48-tap spiral.
CONFIG = DoFConfig(max_radius_px=5)
TAPS = DoFConfig(max_radius_px=5, taps=SPIRAL_TAPS)

_FIELDS = (
    "aperture_radius",
    "focus_distance",
    "edge_px",
    "depth_softness",
    "near_transition_px",
)


def _camera(width=32, height=24, fov_x_deg=60.0):
    """Looking down +z from the origin: view_z is the world z."""
    return ssfx.Camera.look_at(
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 1.0, 0.0],
        fov_x_deg=fov_x_deg,
        width=width,
        height=height,
    )


def _scene(view_z):
    view_z = np.asarray(view_z, np.float32)
    h, w = view_z.shape
    cam = _camera(w, h)
    normal = np.broadcast_to(np.float32([0, 0, -1]), (h, w, 3))
    return cam, ssfx.GBuffer.from_view_z(cam, view_z, normal)


def _texture(h, w, c=3, seed=0):
    return np.random.default_rng(seed).random((h, w, c)).astype(np.float32)


def _layered(h=24, w=32, *, near=1.0, far=6.0, sky_rows=3):
    """A near block in front of a far wall, sky on top."""
    z = np.full((h, w), far, np.float32)
    z[8:18, 10:22] = near
    z[:sky_rows] = np.inf
    return _scene(z)


# -- the circle of confusion ---------------------------------------------------


def test_coc_matches_the_thin_lens_formula():
    z = np.array([[0.3, 1.0, 2.0, 3.0], [7.5, 100.0, np.inf, np.inf]], np.float32)
    cam, gb = _scene(z)
    params = DoFParams(aperture_radius=0.04, focus_distance=2.0)
    coc = np.asarray(circle_of_confusion(gb.view_z, cam, params), np.float64)
    f_px = 4 / (2 * np.tan(np.deg2rad(60.0) / 2))
    expected = 0.04 * f_px * (1 / 2.0 - 1 / z.astype(np.float64))
    np.testing.assert_allclose(coc, expected, rtol=1e-5, atol=1e-6)
    assert coc[0, 2] == 0.0 and coc[0, 0] < 0 < coc[1, 0]  # near field negative
    # Sky gets the far limit A f_px / F, not nan.
    np.testing.assert_allclose(coc[1, 2:], 0.04 * f_px / 2.0, rtol=1e-6)


def test_coc_treats_non_finite_and_non_positive_depth_as_sky():
    z = np.array([[np.nan, -1.0, 0.0, np.inf]], np.float32)
    cam = _camera(4, 1)
    coc = circle_of_confusion(z, cam, DoFParams(aperture_radius=0.1, focus_distance=5))
    np.testing.assert_allclose(coc, 0.1 * float(cam.focal_px) / 5, rtol=1e-6)


# -- invariants of the gather --------------------------------------------------


@pytest.mark.parametrize("downsample", [1, 2])
def test_constant_image_stays_constant(downsample):
    cam, gb = _layered()
    color = np.full((24, 32, 3), 0.37, np.float32)
    params = DoFParams(aperture_radius=0.2, focus_distance=2.5)
    out = dof(
        gb, cam, color, params, config=DoFConfig(max_radius_px=4, downsample=downsample)
    )
    np.testing.assert_allclose(out, 0.37, rtol=2e-6)


def test_pinhole_aperture_is_the_identity():
    cam, gb = _layered()
    color = _texture(24, 32)
    out = dof(
        gb,
        cam,
        color,
        DoFParams(aperture_radius=0.0, focus_distance=2.0),
        config=CONFIG,
    )
    np.testing.assert_allclose(out, color, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "edge_px, config",
    # The bounded taps keep the focus plane for edge_px <= 2 / sqrt(pi) (a
    # wider rim reaches their sub-pixel taps), the exact gather up to 2.
    [
        (1.0, CONFIG),
        (2.0, CONFIG),
        pytest.param(1.1, TAPS, marks=pytest.mark.slow),  # default-suite budget
    ],
    ids=["exact-1.0", "exact-2.0", "taps-1.1"],
)
def test_focus_plane_is_unchanged_and_background_does_not_spill(edge_px, config):
    # An in-focus block (z = F) in front of a strongly blurred wall and sky.
    cam, gb = _layered(near=2.0, far=20.0)
    color = _texture(24, 32)
    params = DoFParams(aperture_radius=0.15, focus_distance=2.0, edge_px=edge_px)
    out = np.asarray(dof(gb, cam, color, params, config=config))
    focus = np.asarray(gb.view_z) == 2.0
    np.testing.assert_allclose(out[focus], color[focus], rtol=1e-6, atol=1e-7)
    # ... while the background is blurred (CoC ~3 px): its texture is smoothed.
    far = np.asarray(gb.view_z) == 20.0
    assert np.std(out[far]) < 0.6 * np.std(color[far])


@pytest.mark.parametrize("config", [CONFIG, TAPS], ids=["exact", "taps"])
def test_sharp_foreground_does_not_bleed_onto_the_background(config):
    cam, gb = _layered(near=2.0, far=20.0, sky_rows=0)
    color = np.zeros((24, 32, 3), np.float32)
    color[..., 2] = 1.0  # blue wall
    focus = np.asarray(gb.view_z) == 2.0
    color[focus] = (1.0, 0.0, 0.0)  # red in-focus block
    params = DoFParams(aperture_radius=0.15, focus_distance=2.0)
    out = np.asarray(dof(gb, cam, color, params, config=config))
    if config.taps is None:
        # Not a trace of red on the wall, right next to the block either.
        np.testing.assert_allclose(out[~focus], color[~focus], atol=1e-6)
        return
    # The bilinear taps that straddle the silhouette read an in-between depth
    # whose CoC (about 1 px) spreads over the wall next to the block: a faint
    # rim of red, measured 0.12 at 1 px, 0.039 beyond 1 px, 0.0075 beyond 2,
    # 0.0015 beyond 3, nothing beyond 4 (the wall's CoC is 3.7 px).
    from scipy.ndimage import binary_dilation

    def beyond(px):
        return ~binary_dilation(focus, iterations=px)

    red = out[..., 0]
    assert red[~focus].max() < 0.15 and red[beyond(1)].max() < 0.05
    np.testing.assert_allclose(out[beyond(4)], color[beyond(4)], atol=1e-6)


def test_blurred_foreground_spreads_over_the_sharp_background():
    # Near block out of focus in front of an in-focus wall (the near field).
    cam, gb = _layered(near=0.5, far=3.0, sky_rows=0)
    color = np.zeros((24, 32, 3), np.float32)
    color[..., 2] = 1.0
    near = np.asarray(gb.view_z) == 0.5
    color[near] = (1.0, 0.0, 0.0)
    params = DoFParams(aperture_radius=0.08, focus_distance=3.0)
    coc = float(-circle_of_confusion(gb.view_z, cam, params)[12, 16])
    assert 3.0 < coc < 5.0
    out = np.asarray(dof(gb, cam, color, params, config=CONFIG))
    # Just outside the block's silhouette the blurred block covers the wall
    # partly (about half at the silhouette), and inside it the wall that the
    # block hides from the pinhole shows through (the far field's fill-in).
    outside, inside, centre = out[12, 9, 0], out[12, 10, 0], out[12, 16, 0]
    assert 0.25 < outside < 0.75 and outside < inside < 0.95, (outside, inside)
    assert inside < centre
    # Beyond the CoC (plus the rim) the wall is untouched.
    far_cols = np.r_[0 : 10 - int(np.ceil(coc)) - 2, 22 + int(np.ceil(coc)) + 2 : 32]
    np.testing.assert_allclose(out[12, far_cols], color[12, far_cols], atol=1e-6)


def test_blur_grows_with_the_aperture():
    cam, gb = _layered(near=4.0, far=8.0)
    color = _texture(24, 32)
    diffs = [
        float(
            np.abs(
                dof(
                    gb,
                    cam,
                    color,
                    DoFParams(aperture_radius=a, focus_distance=1.0),
                    config=CONFIG,
                )
                - color
            ).mean()
        )
        for a in (0.01, 0.03, 0.1)
    ]
    assert 0 < diffs[0] < diffs[1] < diffs[2], diffs


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_mip_variant_approximates_the_full_resolution_gather():
    cam, gb = _layered(48, 64, near=6.0, far=12.0)
    x = np.linspace(0, 6 * np.pi, 64)
    color = np.broadcast_to((0.5 + 0.4 * np.sin(x))[None, :, None], (48, 64, 3))
    color = np.ascontiguousarray(color, np.float32)
    params = DoFParams(aperture_radius=0.15, focus_distance=1.0)  # CoC 5-7 px
    full = np.asarray(dof(gb, cam, color, params, config=DoFConfig(max_radius_px=7)))
    for k in (2, 4):
        mip = np.asarray(
            dof(gb, cam, color, params, config=DoFConfig(downsample=k, max_radius_px=4))
        )
        assert np.all(np.isfinite(mip))
        err = np.abs(mip - full)[4:-4, 4:-4].mean()
        change = np.abs(full - color)[4:-4, 4:-4].mean()
        # Measured 0.35 for k = 4 (a 4x box loses the 21-px sine's contrast).
        assert err < {2: 0.25, 4: 0.45}[k] * change, (k, err, change)


def test_tap_area_is_the_disk_split_the_taps_sample():
    """`area(c)` of the bounded taps: `cov(0, c)` for the centre pixel plus the
    disk's coverage of the annulus beyond `1/sqrt(pi)`, against a numerical
    integral; and for large CoCs it approaches the exact gather's count."""
    from ssfx.dof._dof import CENTRE_RADIUS_PX, _disk_offsets, _tap_area

    c = np.array([0.0, 0.3, 0.5, 1.0, 2.7, 7.5])
    for edge in (0.5, 1.0, 2.0):
        r = np.linspace(CENTRE_RADIUS_PX, 12.0, 200001)
        cov = np.clip((c[:, None] - r) / edge + 0.5, 0.0, 1.0)
        ring = np.trapezoid(cov * 2 * np.pi * r, r, axis=1)
        expected = np.clip(c / edge + 0.5, 0.0, 1.0) + ring
        with jax.enable_x64(True):
            got = np.asarray(_tap_area(jnp.asarray(c), edge))
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-9)
    # The dense gather's discrete area at c = 7.5, edge 1: within 0.3%.
    _, radii, counts = _disk_offsets(8)
    discrete = float(np.sum(counts * np.clip(7.5 - radii + 0.5, 0.0, 1.0)))
    assert abs(float(_tap_area(jnp.float32(7.5), 1.0)) / discrete - 1) < 3e-3


@pytest.mark.slow  # three compiles: in `make test-slow` (default-suite budget)
def test_bounded_taps_approach_the_exact_gather_on_a_smooth_image():
    """On a smooth image and one depth (no silhouettes) the spiral estimates
    the same disk integral as the dense gather: more taps, closer to it."""
    cam, gb = _scene(np.full((24, 32), 0.8, np.float32))  # CoC 2.0 px
    x = np.linspace(0, 4 * np.pi, 32)
    y = np.linspace(0, 3 * np.pi, 24)
    color = 0.5 + 0.25 * np.sin(x)[None, :] + 0.2 * np.cos(y)[:, None]
    color = np.repeat(color[..., None], 3, axis=-1).astype(np.float32)
    params = DoFParams(aperture_radius=0.08, focus_distance=3.0)
    run = jax.jit(lambda c, cfg: dof(gb, cam, c, params, config=cfg), static_argnums=1)
    exact = np.asarray(run(color, CONFIG))[4:-4, 4:-4]
    change = np.abs(exact - color[4:-4, 4:-4]).mean()
    errs = [
        np.abs(
            np.asarray(run(color, DoFConfig(max_radius_px=5, taps=n)))[4:-4, 4:-4]
            - exact
        ).mean()
        for n in (8, 48)
    ]
    # Measured 0.074 and 0.066 of the blur's change (what is left: the
    # bilinear taps' own smoothing and the continuous vs the discrete disk).
    assert errs[1] < errs[0] and errs[1] < 0.1 * change, (errs, change)


# -- gradients -----------------------------------------------------------------


def _param_vector(params):
    return jnp.stack([getattr(params, f) for f in _FIELDS])


def _from_vector(v):
    return DoFParams(**{f: v[i] for i, f in enumerate(_FIELDS)})


@pytest.mark.parametrize(
    "taps",
    # The spiral's check is in `make test-slow` (default-suite budget: 14.5 s
    # and 69 s in two runs on the shared 2-core machine, the exact gather's
    # 16 s and 8 s).
    [None, pytest.param(SPIRAL_TAPS, marks=pytest.mark.slow)],
    ids=["exact", "taps"],
)
def test_gradients_match_finite_differences_in_float64(taps):
    # Away from kinks: no CoC at the clamp (|CoC| <= 0.6 px < 2); the frame's
    # largest CoC (the spiral's scale) is the near block's, whose pixels all
    # move together; no tap of the spiral on an integer offset at this lens.
    with jax.enable_x64(True):
        cam, gb = _layered(14, 18, near=0.8, far=5.0, sky_rows=2)
        cam, gb = to_float64(cam), to_float64(gb)
        color = jnp.asarray(_texture(14, 18), jnp.float64)
        config = DoFConfig(max_radius_px=2, taps=taps)
        params = DoFParams(
            aperture_radius=jnp.float64(0.05),
            focus_distance=jnp.float64(2.0),
            edge_px=jnp.float64(1.3),
            depth_softness=jnp.float64(0.07),
            near_transition_px=jnp.float64(0.8),
        )

        base = _param_vector(params)

        # One compiled line through (Params, colour) for every check below (a
        # compile per check took most of this test's time).
        @jax.jit
        def along(t, e_params, e_color):
            p = _from_vector(base + t[0] * e_params)
            return dof(gb, cam, color + t[0] * e_color, p, config=config)

        def check(e_params, e_color, **kw):
            directional_fd_check(
                lambda t: along(t, e_params, e_color), jnp.zeros(1), n_dirs=1, **kw
            )

        rng = np.random.default_rng(0)
        no_color = jnp.zeros_like(color)
        # Random directions in the Params, then each field alone (a wrong
        # gradient of one could hide in a sum).
        for _ in range(2):
            v = rng.standard_normal(len(_FIELDS))
            check(jnp.asarray(v / np.linalg.norm(v)), no_color, rtol=1e-4)
        for i in range(len(_FIELDS)):
            check(jnp.zeros(len(_FIELDS)).at[i].set(1.0), no_color, rtol=1e-4)
        # And with respect to the colour (the effect is linear in it).
        for seed in (1, 2):
            c = np.random.default_rng(seed).standard_normal(color.shape)
            check(jnp.zeros(len(_FIELDS)), jnp.asarray(c / np.linalg.norm(c)))


# -- hostile input -------------------------------------------------------------


@pytest.mark.parametrize(
    "size, taps",
    [
        ((1, 1), None),
        ((7, 9), None),
        # The spiral's, in `make test-slow` (default-suite budget).
        pytest.param((1, 1), SPIRAL_TAPS, marks=pytest.mark.slow),
        pytest.param((7, 9), SPIRAL_TAPS, marks=pytest.mark.slow),
    ],
    ids=["1x1-exact", "7x9-exact", "1x1-taps", "7x9-taps"],
)
def test_hostile_gbuffers_give_finite_values_and_gradients(size, taps):
    h, w = size
    z = np.full((h, w), 2.0, np.float32)
    flat = z.reshape(-1)
    bad = [np.inf, np.nan, 0.0, -1.0, 1e-30, 1e30]
    flat[: min(len(bad), flat.size)] = bad[: flat.size]
    cam = _camera(w, h)
    gb = ssfx.GBuffer.from_view_z(cam, z, np.zeros((h, w, 3), np.float32))
    # Raw depth values too (a G-buffer from elsewhere may carry them).
    gb = eqx.tree_at(lambda g: g.view_z, gb, jnp.asarray(z))
    color = _texture(h, w)

    def loss(v, c):
        config = DoFConfig(max_radius_px=2, taps=taps)
        out = dof(gb, cam, c, _from_vector(v), config=config)
        return jnp.sum(out), out

    params = DoFParams(aperture_radius=0.05, focus_distance=1.0)
    (g_v, g_c), out = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))(
        _param_vector(params), color
    )
    for leaf in (out, g_v, g_c):
        assert bool(jnp.all(jnp.isfinite(leaf)))


# -- transformations and determinism -------------------------------------------


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_vmap_no_recompile_and_keys():
    cam, gb = _layered()
    color = _texture(24, 32)
    params = DoFParams(aperture_radius=0.05, focus_distance=2.0)
    other = DoFParams(
        aperture_radius=0.08, focus_distance=1.5, edge_px=1.5, depth_softness=0.1
    )
    eager = dof(gb, cam, color, params, config=CONFIG)
    traces = []

    @jax.jit
    def f(color, gb, cam, params, key):
        traces.append(1)
        return dof(gb, cam, color, params, config=CONFIG, key=key)

    key = jax.random.key(0)
    np.testing.assert_allclose(f(color, gb, cam, params, key), eager, atol=1e-6)
    f(color, gb, cam, other, key)
    f(color, gb, cam, DoFParams(aperture_radius=0.01, focus_distance=9.0), key)
    assert len(traces) == 1, "new Params values must not recompile"
    a = f(color, gb, cam, params, jax.random.key(3))
    b = f(color, gb, cam, params, jax.random.key(3))
    np.testing.assert_array_equal(a, b)
    # vmap over frames (colour, G-buffer, camera) and over Params == a loop.
    cam2, gb2 = _layered(near=1.5, far=4.0, sky_rows=5)
    color2 = _texture(24, 32, seed=1)
    stack = lambda *x: jnp.stack(x)  # noqa: E731
    colors = stack(color, color2)
    gbs = jax.tree_util.tree_map(stack, gb, gb2)
    cams = jax.tree_util.tree_map(stack, cam, cam2)
    batched = jax.jit(jax.vmap(lambda c, g, m: dof(g, m, c, params, config=CONFIG)))(
        colors, gbs, cams
    )
    for i, (c, g, m) in enumerate(((color, gb, cam), (color2, gb2, cam2))):
        np.testing.assert_allclose(batched[i], f(c, g, m, params, key), atol=1e-6)
    ps = jax.tree_util.tree_map(stack, params, other)
    by_params = jax.vmap(lambda p: dof(gb, cam, color, p, config=CONFIG))(ps)
    np.testing.assert_allclose(by_params[1], f(color, gb, cam, other, key), atol=1e-6)


# -- bad input -----------------------------------------------------------------


def test_bad_input_names_the_argument():
    cam, gb = _layered()
    color = _texture(24, 32)
    params = DoFParams()
    with raises_named("color"):
        dof(gb, cam, color[:, :-1], params)
    with raises_named("color"):
        dof(gb, cam, color[..., 0], params)
    with raises_named("color"):
        dof(gb, cam, color.astype(np.int32), params)
    with raises_named("gbuffer"):
        dof(gb, _camera(16, 24), color, params)
    with raises_named("aperture_radius"):
        DoFParams(aperture_radius=-0.01)
    with raises_named("focus_distance"):
        DoFParams(focus_distance=-2.0)
    with raises_named("focus_distance"):
        DoFParams(focus_distance=0.0)
    with raises_named("edge_px"):
        DoFParams(edge_px=3.0)
    with raises_named("depth_softness"):
        DoFParams(depth_softness=0.0)
    with raises_named("near_transition_px"):
        DoFParams(near_transition_px=-1.0)
    with raises_named("max_radius_px"):
        DoFConfig(max_radius_px=0)
    with raises_named("downsample"):
        DoFConfig(downsample=3)
    with raises_named("taps"):
        DoFConfig(taps=4)
    with raises_named("taps"):
        DoFConfig(taps=48.0)
    with raises_named("taps"):
        DoFConfig(taps=True)
    with raises_named("params"):
        dof(gb, cam, color, ssfx.ao.GTAOParams())
    with raises_named("key"):
        dof(gb, cam, color, params, key=jnp.zeros(3))
    with raises_named("view_z"):
        circle_of_confusion(np.ones((3, 3), np.float32), cam, params)
    # Traced values are checked at the entry point too.
    with pytest.raises(Exception, match="focus_distance"):
        jax.jit(lambda f: dof(gb, cam, color, DoFParams(focus_distance=f)))(
            jnp.float32(-1.0)
        ).block_until_ready()


def test_bounds_cover_every_field():
    assert set(DoFParams.bounds()) == set(_FIELDS)
    defaults = DoFParams()
    for name, (lo, hi) in DoFParams.bounds().items():
        value = float(getattr(defaults, name))
        assert (lo is None or value > lo) and (hi is None or value <= hi)


def test_params_declare_units_and_the_old_intervals():
    assert DoFParams.units() == {
        "aperture_radius": "world units",
        "focus_distance": "world units",
        "edge_px": "pixels",
        "depth_softness": "dimensionless",
        "near_transition_px": "pixels",
    }
    DoFParams(aperture_radius=0.0, edge_px=2.0)  # the closed ends are valid
    for field, value in (
        ("aperture_radius", np.inf),
        ("edge_px", 0.0),
        ("edge_px", 2.0001),
        ("focus_distance", np.nan),
    ):
        with raises_named(field):
            DoFParams(**{field: value})
    # The fit domain is open: a fit never reaches the pinhole A = 0 exactly.
    assert DoFParams.bounds()["aperture_radius"] == (0.0, None)
    assert DoFParams.bounds()["edge_px"] == (0.0, 2.0)


# -- recovery fit --------------------------------------------------------------


def test_fit_recovers_aperture_and_focus_from_a_wrong_start():
    """Adam on (log A, log F) against a target the effect made at known values
    (the thin-lens reference version is in test_dof_references.py)."""
    import optax

    z = np.full((24, 32), 8.0, np.float32)
    z[6:18, 4:14] = 1.2
    z[10:22, 18:28] = 3.0
    cam, gb = _scene(z)
    color = _texture(24, 32, seed=2)
    truth = DoFParams(aperture_radius=0.25, focus_distance=2.5)  # CoC 1.9-3.0 px
    target = dof(gb, cam, color, truth, config=CONFIG)

    def loss(theta):
        p = DoFParams(
            aperture_radius=jnp.exp(theta[0]), focus_distance=jnp.exp(theta[1])
        )
        return jnp.mean((dof(gb, cam, color, p, config=CONFIG) - target) ** 2)

    step = jax.jit(jax.value_and_grad(loss))
    theta = jnp.log(jnp.array([0.1, 1.5]))
    opt = optax.adam(0.05)
    state = opt.init(theta)
    first = None
    for _ in range(120):
        value, grad = step(theta)
        first = value if first is None else first
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
    a, f = np.exp(np.asarray(theta))
    assert float(loss(theta)) < 1e-3 * float(first)
    assert abs(a - 0.25) < 0.02 * 0.25 and abs(f - 2.5) < 0.02 * 2.5, (a, f)
