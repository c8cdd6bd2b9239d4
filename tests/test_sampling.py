"""Fetches and safe math: values, border policies, gradients at the edges."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx

from .helpers import directional_fd_check, raises_named


def _ramp(h=5, w=7, c=None):
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    img = 10 * rows + cols
    return jnp.asarray(
        img if c is None else np.stack([img * (k + 1) for k in range(c)], -1)
    )


# -- fetches --------------------------------------------------------------------


def test_fetches_at_pixel_centres_return_pixels():
    img = _ramp(c=3)
    xy = jnp.array([[0.5, 0.5], [6.5, 4.5], [3.5, 2.5]])
    for fetch in (ssfx.fetch_nearest, ssfx.fetch_bilinear):
        for border in ("clamp", "zero"):
            v, valid = fetch(img, xy, border=border)
            np.testing.assert_allclose(v, img[[0, 4, 2], [0, 6, 3]], atol=1e-5)
            np.testing.assert_allclose(valid, 1.0)


def test_bilinear_is_linear_on_a_ramp_and_single_channel_shapes():
    img = _ramp()
    xy = jnp.array([[1.25, 2.75], [4.0, 1.0], [0.5, 3.9]])
    v, _ = ssfx.fetch_bilinear(img, xy)
    assert v.shape == (3,)
    np.testing.assert_allclose(v, 10 * (xy[:, 1] - 0.5) + (xy[:, 0] - 0.5), atol=1e-5)
    v, _ = ssfx.fetch_bilinear(img, xy.reshape(3, 1, 2))
    assert v.shape == (3, 1)


def test_border_policies():
    img = _ramp(c=2)
    outside = jnp.array([[-3.0, 2.5], [7.5, 2.5], [3.5, 9.0]])
    v, valid = ssfx.fetch_bilinear(img, outside, border="clamp")
    np.testing.assert_allclose(v, img[[2, 2, 4], [0, 6, 3]], atol=1e-5)
    np.testing.assert_allclose(valid, 0.0)
    v, valid = ssfx.fetch_bilinear(img, outside, border="zero")
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(valid, 0.0)
    # Half a pixel beyond the left edge: half of the footprint is inside.
    v, valid = ssfx.fetch_bilinear(img, jnp.array([[0.0, 2.5]]), border="zero")
    np.testing.assert_allclose(valid, [0.5])
    np.testing.assert_allclose(v / valid[:, None], img[2:3, 0], atol=1e-5)
    v, valid = ssfx.fetch_nearest(img, outside, border="zero")
    np.testing.assert_allclose(v, 0.0)
    np.testing.assert_allclose(valid, 0.0)
    v, valid = ssfx.fetch_nearest(img, outside, border="clamp")
    np.testing.assert_allclose(v, img[[2, 2, 4], [0, 6, 3]])


def test_non_finite_positions_are_invalid_with_finite_gradients():
    img = _ramp(c=3)
    xy = jnp.array([[jnp.nan, 1.0], [jnp.inf, -jnp.inf], [2.0, 2.0]])
    for fetch in (ssfx.fetch_nearest, ssfx.fetch_bilinear):
        for border in ("clamp", "zero"):
            v, valid = fetch(img, xy, border=border)
            assert bool(jnp.all(jnp.isfinite(v)))
            np.testing.assert_allclose(valid[:2], 0.0)
            g_img, g_xy = jax.grad(
                lambda i, p, f=fetch, b=border: jnp.sum(f(i, p, border=b)[0]),
                argnums=(0, 1),
            )(img, xy)
            assert bool(jnp.all(jnp.isfinite(g_img)))
            assert bool(jnp.all(jnp.isfinite(g_xy)))


def test_bad_arguments():
    with raises_named("border"):
        ssfx.fetch_bilinear(_ramp(), jnp.zeros((1, 2)), border="wrap")
    with raises_named("pixel_xy"):
        ssfx.fetch_bilinear(_ramp(), jnp.zeros((1, 3)))
    with raises_named("image"):
        ssfx.fetch_nearest(jnp.zeros(5), jnp.zeros((1, 2)))
    with raises_named("image"):
        ssfx.fetch_nearest(jnp.zeros((3, 3), jnp.int32), jnp.zeros((1, 2)))
    with raises_named("dx"):
        ssfx.shift(_ramp(), 1.5, 0)


@pytest.mark.parametrize("border", ["clamp", "zero"])
def test_grad_bilinear_wrt_image_and_coords(border):
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        img = jnp.asarray(rng.standard_normal((6, 5, 2)))
        # Positions away from the pixel-centre lines, where the interpolant is
        # smooth; some near and beyond the border.
        xy = jnp.asarray(rng.uniform(-0.7, 5.7, (12, 2)))
        xy = xy.at[:, 1].set(jnp.asarray(rng.uniform(-0.7, 6.7, 12)))
        frac = (xy - 0.5) % 1.0
        xy = jnp.where((frac < 0.05) | (frac > 0.95), xy + 0.1, xy)
        directional_fd_check(
            lambda i: ssfx.fetch_bilinear(i, xy, border=border)[0], img
        )
        directional_fd_check(
            lambda p: ssfx.fetch_bilinear(img, p, border=border)[0], xy
        )
        if border == "zero":
            directional_fd_check(
                lambda p: ssfx.fetch_bilinear(img, p, border=border)[1], xy
            )


def test_shift_matches_fancy_indexing():
    img = _ramp(c=2)
    for dx, dy in [(0, 0), (1, 0), (-2, 1), (3, -4), (9, 0)]:
        out, valid = ssfx.shift(img, dx, dy, border="clamp")
        rows = np.clip(np.arange(5) + dy, 0, 4)
        cols = np.clip(np.arange(7) + dx, 0, 6)
        np.testing.assert_array_equal(out, np.asarray(img)[rows][:, cols])
        inside = ((np.arange(5) + dy >= 0) & (np.arange(5) + dy < 5))[:, None] & (
            (np.arange(7) + dx >= 0) & (np.arange(7) + dx < 7)
        )[None]
        np.testing.assert_array_equal(valid, inside)
        zero, _ = ssfx.shift(img, dx, dy, border="zero")
        np.testing.assert_array_equal(zero, np.where(inside[..., None], out, 0.0))


def test_fetch_jit_equals_eager_and_vmaps():
    img = _ramp(c=3)
    xy = jnp.asarray(np.random.default_rng(4).uniform(-1, 8, (4, 3, 2)), jnp.float32)
    eager = ssfx.fetch_bilinear(img, xy, border="zero")
    jitted = jax.jit(lambda i, p: ssfx.fetch_bilinear(i, p, border="zero"))(img, xy)
    for a, b in zip(eager, jitted, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    batch = jnp.stack([img, 2 * img])
    out = jax.vmap(lambda i: ssfx.fetch_bilinear(i, xy)[0])(batch)
    np.testing.assert_allclose(out[1], 2 * out[0], rtol=1e-6)


# -- safe math ------------------------------------------------------------------


def _grad_finite(f, x):
    g = jax.grad(lambda a: jnp.sum(f(a)))(jnp.asarray(x))
    return bool(jnp.all(jnp.isfinite(g))), g


def test_safe_sqrt_and_div():
    ok, g = _grad_finite(ssfx.safe_sqrt, jnp.array([0.0, -1.0, 4.0]))
    assert ok and float(g[2]) == pytest.approx(0.25)
    np.testing.assert_allclose(ssfx.safe_sqrt(jnp.array([0.0, -1.0, 4.0])), [0, 0, 2])
    ok, _ = _grad_finite(lambda d: ssfx.safe_div(1.0, d), jnp.array([0.0, 2.0]))
    assert ok
    np.testing.assert_allclose(
        ssfx.safe_div(1.0, jnp.array([0.0, 2.0]), fallback=7.0), [7, 0.5]
    )


def test_safe_normalize_and_norm():
    v = jnp.array([[0.0, 0.0, 0.0], [3.0, 0.0, 4.0], [1e-30, 0.0, 0.0]])
    n = ssfx.safe_normalize(v)
    np.testing.assert_allclose(n[0], 0.0)
    np.testing.assert_allclose(n[1], [0.6, 0, 0.8], rtol=1e-6)
    ok, _ = _grad_finite(ssfx.safe_normalize, v)
    assert ok
    ok, _ = _grad_finite(ssfx.safe_norm, v)
    assert ok
    with jax.enable_x64(True):
        w = jnp.asarray(np.random.default_rng(5).standard_normal((4, 3)))
        directional_fd_check(ssfx.safe_normalize, w)


def test_safe_acos():
    x = jnp.array([-1.5, -1.0, -0.3, 0.0, 0.7, 1.0, 1.2])
    np.testing.assert_allclose(
        ssfx.safe_acos(x), np.arccos(np.clip(np.asarray(x), -1, 1)), atol=1e-6
    )
    ok, g = _grad_finite(ssfx.safe_acos, x)
    assert ok
    np.testing.assert_allclose(g[2], -1 / np.sqrt(1 - 0.09), rtol=1e-5)
    with jax.enable_x64(True):
        directional_fd_check(ssfx.safe_acos, jnp.array([-0.9, -0.2, 0.4, 0.95]))
