"""MLAA: analytic cases, aliased edges, gradients, hostile input, transformations."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx
from ssfx.aa import MLAAConfig, MLAAParams, detect_edges, mlaa

from ._ao_scenes import to_float64
from .helpers import directional_fd_check, raises_named, tilted_camera

COLOR = MLAAConfig(edges="color")

# One jitted entry for the tests (eager mode dispatches op by op: slow), which
# counts its traces (the no-recompile check).
_TRACES = []


def _traced(g, cam, x, p, config):
    _TRACES.append(1)
    return mlaa(g, cam, x, p, config=config)


_mlaa = jax.jit(_traced, static_argnums=4)


def run(image, params, gbuffer=None, config=MLAAConfig()):  # noqa: B008
    camera = None if gbuffer is None else camera_of(gbuffer)
    return _mlaa(gbuffer, camera, jnp.asarray(image), params, config)


def camera_of(gbuffer):
    """The camera the test G-buffers are made with (`tilted_camera`)."""
    h, w = gbuffer.shape
    return tilted_camera(w, h)


def halfplane(h, w, slope, offset, *, k=1, jitter=(0.0, 0.0), lo=0.1, hi=0.9):
    """A dark/bright half-plane `y > slope x + offset`, `k x k` box-filtered.

    `k = 1` is the aliased point sample at each (jittered) pixel centre; a
    large `k` is the supersampled ground truth.
    """
    ys, xs = np.mgrid[0 : h * k, 0 : w * k]
    x = (xs + 0.5) / k + jitter[0]
    y = (ys + 0.5) / k + jitter[1]
    inside = (y - (slope * x + offset)) > 0
    rgb = np.array([1.0, 0.8, 0.6])
    img = np.where(inside, hi, lo)[..., None] * rgb
    return img.reshape(h, k, w, k, 3).mean((1, 3)).astype(np.float32)


def plane_gbuffer(h, w):
    cam = tilted_camera(w, h)
    return ssfx.GBuffer.from_view_z(
        cam, jnp.full((h, w), 3.0), jnp.broadcast_to(jnp.array([0.0, 0, -1]), (h, w, 3))
    )


def step_gbuffer(h, w, slope, offset):
    """Depth 2 above the line `y = slope x + offset`, 4 below (a silhouette)."""
    cam = tilted_camera(w, h)
    ys, xs = np.mgrid[0:h, 0:w]
    below = (ys + 0.5) - (slope * (xs + 0.5) + offset) > 0
    z = np.where(below, 4.0, 2.0).astype(np.float32)
    n = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), (h, w, 3))
    return ssfx.GBuffer.from_view_z(cam, z, n)


def test_constant_image_is_unchanged_exactly():
    img = jnp.full((12, 16, 3), 0.37, jnp.float32)
    gb = plane_gbuffer(12, 16)
    out = run(img, MLAAParams(), gb)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(img))


def test_smooth_gradient_is_unchanged():
    # A ramp of 0.004 per pixel in linear RGB stays below every edge threshold.
    h, w = 12, 16
    ramp = np.linspace(0.2, 0.3, w, dtype=np.float32)[None, :, None]
    img = jnp.asarray(np.broadcast_to(ramp, (h, w, 3)))
    for config in (COLOR, MLAAConfig()):
        out = run(img, MLAAParams(), plane_gbuffer(h, w), config)
        assert float(jnp.max(jnp.abs(out - img))) < 1e-5


SLOPES = (0.1, 0.3, 0.7, 2.0, -0.25)


@pytest.mark.parametrize(
    "edges", ["color", pytest.param("both", marks=pytest.mark.slow)]
)
def test_reduces_error_on_aliased_edges(edges):
    """Mean absolute error against the 32x32-supersampled image: at most 75%
    of the aliased error for every slope and at most 50% on average (measured
    at commit time: 17%, 37%, 64%, 57%, 39%)."""
    ratios = []
    for slope in SLOPES:
        aliased = halfplane(32, 48, slope, 10.3)
        truth = halfplane(32, 48, slope, 10.3, k=32)
        gb = step_gbuffer(32, 48, slope, 10.3)
        out = run(aliased, MLAAParams(), gb, MLAAConfig(edges=edges))
        before = np.abs(aliased - truth).mean()
        after = np.abs(np.asarray(out) - truth).mean()
        ratios.append(after / before)
    assert max(ratios) < 0.75, ratios
    assert np.mean(ratios) < 0.5, ratios


def test_geometry_edges_find_silhouettes_between_equal_colours():
    h, w = 12, 16
    img = jnp.full((h, w, 3), 0.5, jnp.float32)
    gb = step_gbuffer(h, w, 0.25, 4.2)
    top, left = detect_edges(gb, img, MLAAParams(), edges="geometry")
    z = np.asarray(gb.view_z)
    truth_top = np.zeros((h, w), bool)
    truth_top[1:] = z[1:] != z[:-1]
    np.testing.assert_allclose(np.asarray(top)[truth_top], 1.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(top)[~truth_top], 0.0, atol=1e-3)
    colour_top, _ = detect_edges(None, img, MLAAParams(), edges="color")
    assert float(jnp.max(colour_top)) < 1e-3


def test_hard_limit_is_classic_mlaa_on_a_u_shape():
    # One horizontal step: rows above 4 dark, below bright, between columns 4
    # and 11 the boundary sits one row higher: a U shape (crossings up at both ends).
    img = np.full((12, 16, 3), 0.1, np.float32)
    img[4:] = 0.9
    img[3, 4:12] = 0.9
    out = np.asarray(run(img, MLAAParams(edge_softness=1e-4), config=COLOR))
    # Pixels far from the step ends along straight edges are untouched...
    np.testing.assert_allclose(out[:, :1], img[:, :1], atol=1e-4)
    # ...and the blend is symmetric about the segment's centre (a U shape).
    np.testing.assert_allclose(out[:, 4:8], out[:, 11:7:-1], atol=1e-5)
    assert np.abs(out - img).max() > 0.05


def soft_scene(h, w):
    """A sloped edge where colour, depth and normal differences all sit near
    their thresholds (so every threshold has a gradient), plus noise so that
    no two neighbours tie (`|a - b|` has a kink at a tie)."""
    rng = np.random.default_rng(5)
    img = halfplane(h, w, 0.3, 3.3, k=2, lo=0.3, hi=0.45)
    img = img + rng.uniform(0, 0.02, img.shape).astype(np.float32)
    cam = tilted_camera(w, h)
    ys, xs = np.mgrid[0:h, 0:w]
    below = (ys + 0.5) - (0.3 * (xs + 0.5) + 3.3) > 0
    z = np.where(below, 2.2, 2.0) + rng.uniform(0, 0.01, (h, w))
    tilt = np.where(below, 0.45, 0.0)
    n = np.stack([np.sin(tilt), np.zeros_like(tilt), -np.cos(tilt)], -1)
    gb = ssfx.GBuffer.from_view_z(cam, z.astype(np.float32), n.astype(np.float32))
    return jnp.asarray(img), gb


def test_gradients_match_finite_differences_float64():
    with jax.enable_x64(True):
        img, gb = soft_scene(10, 14)
        img, gb = jnp.asarray(img, jnp.float64), to_float64(gb)
        cam = camera_of(gb)
        params = to_float64(
            MLAAParams(
                color_threshold=0.06,
                depth_threshold=0.09,
                normal_threshold=0.09,
                edge_softness=0.3,
            )
        )
        fields = list(MLAAParams.specs())
        flat0 = jnp.stack([getattr(params, f) for f in fields])
        config = MLAAConfig(search_steps=4)
        n = len(fields)

        def f(v):  # Params fields and the image as one vector: one gradient
            p = MLAAParams(**dict(zip(fields, v[:n], strict=True)))
            return mlaa(gb, cam, v[n:].reshape(img.shape), p, config=config)

        f = jax.jit(f)
        v0 = jnp.concatenate([flat0, img.reshape(-1)])
        directional_fd_check(f, v0, n_dirs=6, rtol=1e-4, atol=1e-9)
        # ...and along the Params fields alone (5 of ~400 coordinates).
        mask = jnp.zeros_like(v0).at[:n].set(1.0)
        directional_fd_check(
            lambda u: f(v0 + mask * (u - v0)), v0, n_dirs=3, rtol=1e-4, atol=1e-9
        )
        # Every field really moves the output here (so the check above can fail).
        for i, name in enumerate(fields):
            step = jnp.zeros_like(v0).at[i].set(1e-4)
            moved = float(jnp.max(jnp.abs(f(v0 + step) - f(v0 - step))))
            assert moved > 1e-9, name


def _bands_case(edges="both"):
    img, gb = soft_scene(30, 14)
    if edges == "color":  # a steep edge with colour contrast, no G-buffer
        img, gb = jnp.asarray(halfplane(30, 14, 2.5, -4.0)), None
    # search_steps 1: halo 1 + 3, bands of 6 rows from windows of 14 rows.
    configs = [MLAAConfig(search_steps=1, edges=edges, tile_rows=t) for t in (None, 6)]
    return img, gb, None if gb is None else camera_of(gb), configs


def test_row_bands_equal_the_whole_image():
    """`tile_rows` bands (the last one overlapping) give the whole image's
    output bit for bit."""
    img, gb, _, configs = _bands_case("color")
    whole, banded = (run(img, MLAAParams(), gb, c) for c in configs)
    np.testing.assert_array_equal(np.asarray(whole), np.asarray(banded))
    assert float(jnp.max(jnp.abs(whole - img))) > 1e-2  # MLAA did something


@pytest.mark.slow  # two MLAA gradient compiles: 15-60 s
def test_row_bands_gradient_equals_the_whole_image():
    """...and the whole image's gradient up to float32 summation order."""
    img, gb, cam, configs = _bands_case()
    ct = jax.random.normal(jax.random.key(1), img.shape)
    grads = []
    for config in configs:

        def loss(p, x, config=config):
            return jnp.sum(ct * mlaa(gb, cam, x, p, config=config))

        grads.append(jax.jit(jax.grad(loss, argnums=(0, 1)))(MLAAParams(), img))
    for a, b in zip(jax.tree.leaves(grads[0]), jax.tree.leaves(grads[1]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def hostile(h, w):
    cam = tilted_camera(w, h)
    rng = np.random.default_rng(2)
    z = rng.uniform(2.0, 6.0, (h, w)).astype(np.float32)
    z[::3, ::2] = 1e4
    z[0, :] = np.inf
    normal = rng.standard_normal((h, w, 3)).astype(np.float32)
    gb = ssfx.GBuffer.from_view_z(cam, z, normal)
    gb = eqx.tree_at(lambda g: g.normal, gb, gb.normal.at[1::2, ::3].set(0.0))
    img = rng.uniform(0, 5, (h, w, 3)).astype(np.float32)
    img[2::4, :] = 0.0
    img[3::4, :] = 1e4
    return jnp.asarray(img), gb


@jax.jit
def _hostile_grad(p, x, gb, cam):
    return jax.grad(lambda p, x: jnp.sum(mlaa(gb, cam, x, p)), argnums=(0, 1))(p, x)


@pytest.mark.parametrize(
    "shape", [(1, 1), pytest.param((9, 13), marks=pytest.mark.slow)]
)
def test_finite_on_hostile_input(shape):
    img, gb = hostile(*shape)
    params = MLAAParams()
    out = run(img, params, gb)
    assert bool(jnp.all(jnp.isfinite(out)))
    gp, gx = _hostile_grad(params, img, gb, camera_of(gb))
    for leaf in jax.tree_util.tree_leaves((gp, gx)):
        assert bool(jnp.all(jnp.isfinite(leaf)))


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_vmap_no_recompile_deterministic():
    img, gb = soft_scene(10, 14)  # every Params field matters here
    cam = camera_of(gb)
    eager = mlaa(gb, cam, img, MLAAParams())
    np.testing.assert_allclose(run(img, MLAAParams(), gb), eager, rtol=1e-6, atol=1e-6)
    traces = len(_TRACES)
    other = run(
        img, MLAAParams(color_threshold=0.05, strength=0.5, edge_softness=0.2), gb
    )
    assert len(_TRACES) == traces, "new Params values must not recompile"
    assert float(jnp.max(jnp.abs(other - eager))) > 1e-3
    np.testing.assert_array_equal(
        run(img, MLAAParams(), gb), run(img, MLAAParams(), gb)
    )
    img2 = img[::-1]
    batched = jax.jit(jax.vmap(lambda x: mlaa(gb, cam, x, MLAAParams())))(
        jnp.stack([img, img2])
    )
    for i, x in enumerate((img, img2)):
        np.testing.assert_allclose(
            batched[i], run(x, MLAAParams(), gb), rtol=1e-6, atol=1e-6
        )


def test_bad_input_is_named():
    img, gb = hostile(9, 13)
    cam = camera_of(gb)
    with raises_named("color"):
        mlaa(gb, cam, img[..., :2], MLAAParams())
    with raises_named("gbuffer"):
        mlaa(None, None, img, MLAAParams())
    # A colour of another size than the G-buffer names both.
    with pytest.raises(ValueError, match="`color`.*G-buffer"):
        mlaa(gb, cam, img[:5], MLAAParams())
    with raises_named("camera"):
        mlaa(gb, tilted_camera(12, 9), img, MLAAParams())
    with raises_named("color_threshold"):
        MLAAParams(color_threshold=-0.1)
    with raises_named("edge_softness"):
        MLAAParams(edge_softness=0.0)
    with raises_named("normal_threshold"):
        MLAAParams(normal_threshold=2.0)
    with raises_named("search_steps"):
        MLAAConfig(search_steps=0)
    with raises_named("edges"):
        MLAAConfig(edges="luma")
    with raises_named("tile_rows"):
        MLAAConfig(tile_rows=0)
    with raises_named("params"):
        mlaa(gb, cam, img, {"color_threshold": 0.1})
    with raises_named("key"):
        mlaa(gb, cam, img, MLAAParams(), key=jnp.zeros(3))
    with pytest.raises(Exception, match="color_threshold"):
        jax.jit(
            lambda t: mlaa(None, None, img, MLAAParams(color_threshold=t), config=COLOR)
        )(-1.0)


def test_key_is_accepted_and_unused():
    """MLAA is deterministic: every key gives the same image."""
    img, gb = soft_scene(10, 14)
    cam = camera_of(gb)
    keyed = jax.jit(lambda k: mlaa(gb, cam, img, MLAAParams(), key=k))
    a, b = keyed(jax.random.key(7)), keyed(jax.random.key(8))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(jnp.max(jnp.abs(a - img))) > 1e-3  # the effect did something
    np.testing.assert_allclose(a, run(img, MLAAParams(), gb), rtol=1e-6, atol=1e-6)


def test_colour_edges_need_no_gbuffer():
    """With edges="color" the G-buffer and camera are optional and unread."""
    img = halfplane(12, 16, 0.3, 4.3)
    gb = step_gbuffer(12, 16, 0.3, 4.3)
    without = run(img, MLAAParams(), None, COLOR)
    with_gb = run(img, MLAAParams(), gb, COLOR)
    np.testing.assert_array_equal(np.asarray(without), np.asarray(with_gb))
    assert float(jnp.max(jnp.abs(without - img))) > 0.05
