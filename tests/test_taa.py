"""TAA: convergence, reprojection, disocclusion, gradients through a scan; the
neighbourhood boxes; the sequence objective (`taa_seq`)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import qmc

import ssfx
from ssfx.aa import (
    TAAConfig,
    TAAFrame,
    TAAParams,
    flicker,
    flicker_map,
    rgb_to_ycocg,
    static_mask,
    taa_init,
    taa_seq_loss,
    taa_seq_sample,
    taa_seq_scores,
    taa_seq_task,
    taa_sequence,
    taa_update,
)
from ssfx.aa._task import TAA_SEQ_SMOOTHING, _unpack, taa_seq_run

from ._ao_scenes import to_float64
from .helpers import check_directional_derivative, raises_named, tilted_camera
from .test_mlaa import halfplane

H, W = 16, 24


def halton_jitter(n):
    seq = qmc.Halton(d=2, scramble=False)
    seq.fast_forward(1)
    return seq.random(n) - 0.5


def flat_frame(color, *, z=3.0, prev_z=None, motion=None, sky=None):
    h, w = color.shape[:2]
    view_z = jnp.broadcast_to(jnp.asarray(z, jnp.float32), (h, w))
    return TAAFrame(
        color=jnp.asarray(color, jnp.float32),
        motion=jnp.zeros((h, w, 2)) if motion is None else motion,
        view_z=view_z,
        prev_view_z=view_z if prev_z is None else jnp.broadcast_to(prev_z, (h, w)),
        normal=jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), (h, w, 3)),
        sky=jnp.zeros((h, w)) if sky is None else sky,
    )


def stack(frames):
    return jax.tree.map(lambda *x: jnp.stack(x), *frames)


def jittered_sequence(n, h=H, w=W):
    """A static half-plane seen through Halton-jittered pixel centres."""
    frames = [flat_frame(halfplane(h, w, 0.3, 5.3, jitter=j)) for j in halton_jitter(n)]
    return stack(frames), halfplane(h, w, 0.3, 5.3, k=32)


_update = jax.jit(taa_update, static_argnames="config")  # tests run it jitted
_sequence = jax.jit(
    lambda frames, params, config: taa_sequence(frames, params, config=config)[0],
    static_argnums=2,
)


@pytest.mark.parametrize(
    "config", [TAAConfig(), TAAConfig(box="minmax", clip="clamp", resample="bilinear")]
)
def test_static_camera_converges_to_supersampled_reference(config):
    frames, truth = jittered_sequence(16)
    out = np.asarray(_sequence(frames, TAAParams(), config))
    aliased = np.abs(np.asarray(frames.color[0]) - truth).mean()
    errors = [np.abs(o - truth).mean() for o in out]
    # Measured at commit time: 0.0081 aliased, 0.0015-0.0017 after 16 frames.
    assert errors[-1] < 0.3 * aliased, (aliased, errors)
    assert errors[-1] < errors[3] < errors[0]


def test_alpha_one_returns_the_current_frame():
    frames, _ = jittered_sequence(4)
    out = _sequence(frames, TAAParams(alpha=1.0), TAAConfig())
    np.testing.assert_array_equal(np.asarray(out), np.asarray(frames.color))


def test_bands_and_the_scan_equal_frame_by_frame_updates():
    """`taa_sequence` (the history geometry read from the frames) equals a
    loop of `taa_update`, and bands of rows (`tile_rows`) the whole frame, bit
    for bit, with motion and depth changes that make rejection matter."""
    frames, _ = jittered_sequence(3)
    rng = np.random.default_rng(3)
    motion = rng.uniform(-1.5, 1.5, frames.motion.shape).astype(np.float32)
    scale = rng.uniform(0.9, 1.1, frames.prev_view_z.shape).astype(np.float32)
    frames = eqx.tree_at(
        lambda f: (f.motion, f.prev_view_z),
        frames,
        (motion, frames.prev_view_z * scale),
    )
    whole, banded = TAAConfig(tile_rows=None), TAAConfig(tile_rows=5)
    params = TAAParams(alpha=0.3)
    state = taa_init(jax.tree.map(lambda x: x[0], frames))
    loop = []
    for t in range(3):
        out, state = _update(
            jax.tree.map(lambda x, t=t: x[t], frames), state, params, config=whole
        )
        loop.append(np.asarray(out))
    np.testing.assert_array_equal(np.stack(loop), _sequence(frames, params, whole))
    np.testing.assert_array_equal(np.stack(loop), _sequence(frames, params, banded))
    assert float(np.max(np.abs(np.stack(loop) - np.asarray(frames.color)))) > 1e-2


def _textured_plane(camera):
    """The plane y = 0 with a smooth colour texture, seen by `camera`."""
    from .helpers import plane_gbuffer

    gb = plane_gbuffer(camera)
    p = np.asarray(gb.position)
    color = np.stack(
        [0.5 + 0.4 * np.sin(1.3 * p[..., 0]), 0.5 + 0.4 * np.cos(0.9 * p[..., 2]),
         0.3 + 0.1 * p[..., 0]], -1,
    ).astype(np.float32)  # fmt: skip
    return gb, jnp.asarray(color)


def test_static_scene_reprojects_exactly_under_camera_motion():
    w, h = 48, 36
    cam0 = ssfx.Camera.look_at(
        [0.3, 1.2, -4.0], [0, 0, 0], [0, 1, 0], fov_x_deg=60, width=w, height=h
    )
    cam1 = ssfx.Camera.look_at(
        [0.45, 1.15, -3.9], [0.05, 0, 0], [0, 1, 0], fov_x_deg=60, width=w, height=h
    )
    gb0, c0 = _textured_plane(cam0)
    gb1, c1 = _textured_plane(cam1)
    f0 = TAAFrame.from_gbuffer(c0, gb0, cam0, None)
    f1 = TAAFrame.from_gbuffer(c1, gb1, cam1, cam0)
    config = TAAConfig(clip="none")
    _, state = _update(f0, taa_init(f0), TAAParams(), config=config)
    out, _ = _update(f1, state, TAAParams(alpha=1e-6), config=config)
    covered = np.asarray(~gb1.sky)
    prev = np.asarray(f1.motion) + np.asarray(cam1.pixel_centers())
    inside = (
        (prev[..., 0] > 2)
        & (prev[..., 0] < w - 2)
        & (prev[..., 1] > 2)
        & (prev[..., 1] < h - 2)
    )
    # Catmull-Rom reads 4x4 taps: keep pixels whose taps all lie on the plane.
    from scipy.ndimage import binary_erosion

    solid = binary_erosion(np.asarray(~gb0.sky), np.ones((5, 5)), border_value=0)
    ix = np.clip(prev[..., 0].astype(int), 0, w - 1)
    iy = np.clip(prev[..., 1].astype(int), 0, h - 1)
    # Near the horizon the texture is undersampled (interpolation cannot be
    # exact there): compare where it changes slowly across pixels.
    near = np.asarray(gb1.view_z) < 5.0
    keep = covered & inside & solid[iy, ix] & near
    assert keep.mean() > 0.4
    err = np.abs(np.asarray(out) - np.asarray(c1))[keep]
    # Catmull-Rom interpolation error of a smooth texture, far below its
    # pixel-to-pixel change (~0.01).
    assert err.max() < 2e-3, err.max()
    assert err.mean() < 2e-4, err.mean()
    # Without motion vectors the history would be off by the camera motion.
    assert np.abs(np.asarray(c0) - np.asarray(c1))[keep].max() > 0.02


def test_jitter_alone_gives_zero_motion():
    cam = tilted_camera(W, H, jitter_px=(0.3, -0.2))
    prev = tilted_camera(W, H, jitter_px=(-0.25, 0.4))
    gb = ssfx.GBuffer.from_view_z(
        cam, jnp.full((H, W), 3.0), jnp.zeros((H, W, 3)) + jnp.array([0, 0, -1.0])
    )
    frame = TAAFrame.from_gbuffer(jnp.zeros((H, W, 3)), gb, cam, prev)
    np.testing.assert_allclose(np.asarray(frame.motion), 0.0, atol=2e-4)


def test_disoccluded_pixels_do_not_keep_stale_history():
    # Frame 0: a red square at depth 1 over a green floor at depth 3. Frame 1:
    # the square is gone; where it was, the history (red, depth 1) is stale.
    red = np.zeros((H, W, 3), np.float32) + [0.1, 0.8, 0.1]
    square = np.zeros((H, W), bool)
    square[4:10, 6:14] = True
    red[square] = [0.9, 0.1, 0.1]
    z0 = np.where(square, 1.0, 3.0).astype(np.float32)
    f0 = flat_frame(red, z=z0)
    green = np.zeros((H, W, 3), np.float32) + [0.1, 0.8, 0.1]
    f1 = flat_frame(green, z=3.0)
    config = TAAConfig(clip="none")  # only the rejection can help
    _, state = _update(f0, taa_init(f0), TAAParams(), config=config)
    out, _ = _update(f1, state, TAAParams(), config=config)
    np.testing.assert_allclose(np.asarray(out)[square], green[square], atol=1e-5)
    stale, _ = _update(
        f1, state, TAAParams(), config=TAAConfig(clip="none", reject=False)
    )
    assert np.abs(np.asarray(stale)[square] - green[square]).max() > 0.5


def test_history_read_off_screen_is_rejected():
    frames, _ = jittered_sequence(2)
    f0, f1 = (jax.tree.map(lambda x, i=i: x[i], frames) for i in range(2))
    f1 = eqx.tree_at(lambda f: f.motion, f1, jnp.full((H, W, 2), -100.0))
    _, state = _update(f0, taa_init(f0), TAAParams())
    out, _ = _update(f1, state, TAAParams())
    np.testing.assert_allclose(np.asarray(out), np.asarray(f1.color), atol=1e-6)


def gradient_sequence(n=3, h=8, w=10):
    """Jittered noisy frames whose depths and normals sit near the rejection
    thresholds, so that every parameter has a gradient."""
    rng = np.random.default_rng(3)
    frames = []
    for i, j in enumerate(halton_jitter(n)):
        c = halfplane(h, w, 0.4, 2.1, jitter=j) + rng.uniform(0, 0.05, (h, w, 3))
        z = 3.0 + rng.uniform(0, 0.05, (h, w))
        prev_z = z * (1 + rng.uniform(0.02, 0.08, (h, w))) if i else z
        tilt = rng.uniform(0.3, 0.8, (h, w))
        normal = np.stack([np.sin(tilt), np.zeros_like(tilt), -np.cos(tilt)], -1)
        motion = rng.uniform(-0.4, 0.4, (h, w, 2))
        frames.append(
            TAAFrame(
                color=c,
                motion=motion,
                view_z=z,
                prev_view_z=prev_z,
                normal=normal,
                sky=np.zeros((h, w)),
            )  # fmt: skip
        )
    return stack(frames)


def test_gradients_through_the_sequence_match_finite_differences_float64():
    with jax.enable_x64(True):
        frames = to_float64(gradient_sequence())
        params = to_float64(
            TAAParams(alpha=0.3, gamma=0.8, depth_threshold=0.05, normal_threshold=0.05)
        )
        fields = list(TAAParams.specs())
        rng = np.random.default_rng(0)
        u = jnp.asarray(rng.standard_normal(frames.color.shape))

        @jax.jit
        def scalar(p):
            out, _ = taa_sequence(frames, p, config=TAAConfig())
            return jnp.sum(u * out)

        grad = jax.jit(jax.grad(scalar))(params)
        eps = 1e-6
        for name in fields:
            v = getattr(params, name)
            plus = eqx.tree_at(lambda p, n=name: getattr(p, n), params, v + eps)
            minus = eqx.tree_at(lambda p, n=name: getattr(p, n), params, v - eps)
            fd = (float(scalar(plus)) - float(scalar(minus))) / (2 * eps)
            ad = float(getattr(grad, name))
            assert abs(fd - ad) <= 1e-9 + 1e-5 * max(abs(fd), abs(ad)), (name, ad, fd)
            assert abs(fd) > 1e-6, f"{name} does not move the output"


@pytest.mark.slow  # 7 s; the memory it saves is in benchmarks/bench_aa.py
def test_checkpointing_gives_the_same_gradient():
    frames = gradient_sequence(n=4)
    frames = jax.tree.map(lambda x: x.astype(jnp.float32), frames)

    def loss(p, config):
        return jnp.sum(taa_sequence(frames, p, config=config)[0] ** 2)

    g_ck = jax.jit(jax.grad(lambda p: loss(p, TAAConfig())))(TAAParams())
    g_no = jax.jit(jax.grad(lambda p: loss(p, TAAConfig(checkpoint=False))))(
        TAAParams()
    )
    for a, b in zip(jax.tree.leaves(g_ck), jax.tree.leaves(g_no), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


MINMAX = TAAConfig(box="minmax", clip="clamp", resample="bilinear")


@pytest.mark.parametrize(
    "shape, minmax",
    [
        ((1, 1), False),
        ((7, 9), False),
        pytest.param((7, 9), True, marks=pytest.mark.slow),
    ],
)
def test_finite_on_hostile_input(shape, minmax):
    h, w = shape
    rng = np.random.default_rng(4)
    color = rng.uniform(0, 1e4, (2, h, w, 3)).astype(np.float32)
    color[:, ::2] = 0.0
    z = rng.uniform(0.5, 1e4, (2, h, w)).astype(np.float32)
    sky = (rng.uniform(size=(2, h, w)) < 0.3).astype(np.float32)
    normal = rng.standard_normal((2, h, w, 3)).astype(np.float32)
    normal[:, 1::2] = 0.0  # zero normals
    motion = rng.uniform(-50, 50, (2, h, w, 2)).astype(np.float32)  # off-screen
    frames = TAAFrame(color=color, motion=motion, view_z=z, prev_view_z=z[::-1],
                      normal=normal, sky=sky)  # fmt: skip
    for config in [MINMAX] if minmax else [TAAConfig()]:

        def loss(p, c, config=config):
            f = eqx.tree_at(lambda f: f.color, frames, c)
            out = taa_sequence(f, p, config=config)[0]
            return jnp.sum(out), out

        run = jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))
        (_, out), grads = run(TAAParams(), frames.color)
        assert bool(jnp.all(jnp.isfinite(out)))
        for leaf in jax.tree.leaves(grads):
            assert bool(jnp.all(jnp.isfinite(leaf)))


def test_frames_from_hostile_gbuffers_are_finite():
    from .test_mlaa import hostile

    img, gb = hostile(7, 9)  # sky (inf depth), depth steps of 1e4, zero normals
    cam = tilted_camera(9, 7)
    prev = tilted_camera(9, 7, jitter_px=(0.3, 0.1))
    frame = TAAFrame.from_gbuffer(img, gb, cam, prev)
    for leaf in jax.tree.leaves(frame):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert float(frame.sky[0].min()) == 1.0


def test_nan_and_zero_depth_are_sky_and_do_not_spread():
    """A covered pixel whose depth is NaN or 0 (a broken depth buffer) is sky,
    as for every effect (`GBuffer.sky`): the frame stays finite, and so does
    the TAA output everywhere, the pixels that read it included."""
    cam = tilted_camera(W, H)
    cam1 = tilted_camera(W, H, jitter_px=(0.3, 0.1))
    normal = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), (H, W, 3))
    gb = ssfx.GBuffer.from_view_z(cam, jnp.full((H, W), 3.0), normal)
    bad = ((5, 7), (9, 12))
    z = gb.view_z.at[bad[0]].set(jnp.nan).at[bad[1]].set(0.0)
    gb = eqx.tree_at(lambda g: g.view_z, gb, z)
    assert all(float(gb.coverage[p]) > 0 for p in bad)  # only the depth is bad
    color = halfplane(H, W, 0.3, 5.3)
    f0 = TAAFrame.from_gbuffer(color, gb, cam, None)
    f1 = TAAFrame.from_gbuffer(color, gb, cam1, cam)
    for frame in (f0, f1):
        for leaf in jax.tree.leaves(frame):
            assert bool(jnp.all(jnp.isfinite(leaf)))
        for p in bad:
            assert float(frame.sky[p]) == 1.0
    out = _sequence(stack([f0, f1]), TAAParams(), TAAConfig())
    assert bool(jnp.all(jnp.isfinite(out)))


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_jit_eager_vmap_no_recompile_deterministic():
    frames, _ = jittered_sequence(3, 8, 10)
    eager = taa_sequence(frames, TAAParams())[0]
    traces = []

    @jax.jit
    def run(f, p):
        traces.append(1)
        return taa_sequence(f, p)[0]

    np.testing.assert_allclose(run(frames, TAAParams()), eager, rtol=1e-6, atol=1e-6)
    run(frames, TAAParams(alpha=0.5, gamma=1.5, depth_threshold=0.1))
    assert len(traces) == 1, "new Params values must not recompile"
    np.testing.assert_array_equal(run(frames, TAAParams()), run(frames, TAAParams()))
    other = eqx.tree_at(lambda f: f.color, frames, frames.color[:, ::-1])
    batched = jax.vmap(lambda f: taa_sequence(f, TAAParams())[0])(
        stack([frames, other])
    )
    for i, f in enumerate((frames, other)):
        np.testing.assert_allclose(
            batched[i], run(f, TAAParams()), rtol=1e-6, atol=1e-6
        )
    # taa_update, frame by frame, is the scan.
    state = taa_init(jax.tree.map(lambda x: x[0], frames))
    for i in range(3):
        out, state = taa_update(
            jax.tree.map(lambda x, i=i: x[i], frames), state, TAAParams()
        )
        np.testing.assert_allclose(out, eager[i], rtol=1e-6, atol=1e-6)


def test_flicker_counts_changes_in_static_regions_only():
    frames, truth = jittered_sequence(6)
    refs = jnp.broadcast_to(jnp.asarray(truth), frames.color.shape)
    mask = static_mask(refs)
    assert float(mask.mean()) == 1.0
    raw = float(flicker(frames.color, mask=mask))
    taa = float(flicker(_sequence(frames, TAAParams(), TAAConfig()), mask=mask))
    assert raw > 0 and taa < raw
    assert float(flicker(refs, mask=mask)) == 0.0


def test_bad_input_is_named():
    frames, _ = jittered_sequence(2)
    f0 = jax.tree.map(lambda x: x[0], frames)
    with raises_named("alpha"):
        TAAParams(alpha=0.0)
    with raises_named("alpha"):
        TAAParams(alpha=1.5)
    with pytest.raises(Exception, match="alpha"):
        jax.jit(lambda a: taa_sequence(frames, TAAParams(alpha=a))[0])(1.5)
    with raises_named("gamma"):
        TAAParams(gamma=-1.0)
    with raises_named("motion"):
        TAAFrame(color=f0.color, view_z=f0.view_z, prev_view_z=f0.view_z,
                 normal=f0.normal, sky=f0.sky)  # fmt: skip
    with raises_named("motion"):
        eqx.tree_at(lambda f: f.motion, f0, jnp.zeros((H, W - 1, 2)))
        TAAFrame(color=f0.color, motion=jnp.zeros((H, W - 1, 2)), view_z=f0.view_z,
                 prev_view_z=f0.view_z, normal=f0.normal, sky=f0.sky)  # fmt: skip
    small = flat_frame(np.zeros((H - 2, W, 3), np.float32))
    with raises_named("state"):
        taa_update(small, taa_init(f0), TAAParams())
    with raises_named("previous"):
        cam = tilted_camera(W, H)
        gb = ssfx.GBuffer.from_view_z(cam, jnp.full((H, W), 3.0), jnp.zeros((H, W, 3)))
        TAAFrame.from_gbuffer(jnp.zeros((H, W, 3)), gb, cam, tilted_camera(W + 2, H))
    with raises_named("frames"):
        taa_sequence(f0, TAAParams())
    with raises_named("resample"):
        TAAConfig(resample="bicubic")
    with raises_named("tile_rows"):
        TAAConfig(tile_rows=0)


# -- the neighbourhood boxes ----------------------------------------------------------


def _taps(img):
    """`(9, h, w, c)`: the edge-clamped 3x3 neighbourhood of every pixel."""
    h, w = img.shape[:2]
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    return np.stack(
        [p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1)
         for dx in (-1, 0, 1)]
    )  # fmt: skip


@pytest.mark.parametrize("box", ["minmax", "variance"])
def test_clamp_puts_the_history_in_the_neighbourhood_box(box):
    """Static camera, no rejection: the kept history is the previous output
    clamped per YCoCg component to the current 3x3 box: [min, max] (Karis) or
    mean +- gamma sigma (Salvi), computed here in numpy."""
    rng = np.random.default_rng(11)
    c0 = rng.uniform(0.0, 1.0, (H, W, 3)).astype(np.float32)
    c1 = rng.uniform(0.2, 0.6, (H, W, 3)).astype(np.float32)
    frames = stack([flat_frame(c0), flat_frame(c1)])
    # No rejection (its logistic steps keep 98% of the history at a perfect
    # match); bilinear taps at the pixel centres read the history exactly.
    config = TAAConfig(box=box, clip="clamp", resample="bilinear", reject=False)
    alpha, gamma = 1e-6, 0.7
    out = np.asarray(
        _sequence(frames, TAAParams(alpha=alpha, gamma=gamma), config)[1], np.float64
    )
    taps = _taps(np.asarray(rgb_to_ycocg(c1), np.float64))
    if box == "minmax":
        lo, hi = taps.min(0), taps.max(0)
    else:
        mean = taps.mean(0)
        sigma = np.sqrt(np.maximum((taps**2).mean(0) - mean**2, 0.0))
        lo, hi = mean - gamma * sigma, mean + gamma * sigma
    history = np.clip(np.asarray(rgb_to_ycocg(c0), np.float64), lo, hi)
    expected = alpha * np.asarray(rgb_to_ycocg(c1)) + (1 - alpha) * history
    np.testing.assert_allclose(np.asarray(rgb_to_ycocg(out)), expected, atol=2e-5)
    clamped = np.abs(history - np.asarray(rgb_to_ycocg(c0))).max()
    assert clamped > 0.1, "the box must bind somewhere for this test to mean much"
    other = np.asarray(_sequence(frames, TAAParams(alpha=alpha, gamma=2.5), config)[1])
    if box == "minmax":  # no width: gamma changes nothing
        np.testing.assert_array_equal(other, out.astype(np.float32))
    else:
        assert np.abs(other - out).max() > 0.01


# -- TAA over whole sequences (`taa_seq`) ---------------------------------------------


def seq_case(n=4, h=8, w=10):
    """`gradient_sequence` frames and references whose left half is still and
    right half brightens every frame (so both kinds of pixel are there)."""
    frames = gradient_sequence(n, h, w)
    truth = halfplane(h, w, 0.4, 2.1, k=16).astype(np.float64)
    refs = np.repeat(truth[None], n, axis=0)
    refs[:, :, w // 2 :] += 0.08 * np.arange(n)[:, None, None, None]
    return frames, refs


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_flicker_map_is_the_flicker_per_pixel_and_smoothing_is_bounded():
    frames, _ = jittered_sequence(4)
    c = frames.color
    change = np.asarray(flicker_map(c))
    assert change.shape == (3, H, W)
    np.testing.assert_allclose(float(flicker(c)), change.mean(), rtol=1e-6)
    s = 0.01
    smooth = np.asarray(flicker_map(c, smoothing=s))
    assert np.all(smooth <= change + 1e-7) and np.all(smooth >= change - s - 1e-7)
    # At a still pixel (no change) the smoothed term has a zero gradient.
    still = jnp.broadcast_to(c[:1], c.shape)
    g = jax.grad(lambda x: flicker(x, smoothing=s))(still)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.abs(g).max()) == 0.0
    for bad in (-1.0, float("nan"), True, "0.1"):
        with raises_named("smoothing"):
            flicker_map(c, smoothing=bad)


def test_the_sequence_loss_is_the_error_after_the_warmup_plus_weighted_flicker():
    frames, refs = seq_case()
    params, warmup, weight = TAAParams(alpha=0.3, gamma=0.8), 1, 0.7
    mask = np.asarray(static_mask(refs))
    assert 0 < mask.mean() < 1, "the case needs still and changing pixels"
    out = np.asarray(taa_sequence(frames, params)[0], np.float64)
    mse = np.mean((out[warmup:] - refs[warmup:]) ** 2)
    smooth = float(
        flicker(out[warmup:], mask=mask[warmup:], smoothing=TAA_SEQ_SMOOTHING)
    )
    exact = float(flicker(out[warmup:], mask=mask[warmup:]))
    assert exact - TAA_SEQ_SMOOTHING <= smooth <= exact
    loss = jax.jit(taa_seq_loss, static_argnames=("warmup", "flicker_weight"))
    got = float(loss(params, frames, refs, warmup=warmup, flicker_weight=weight))
    np.testing.assert_allclose(got, mse + weight * smooth, rtol=1e-5)
    scores = taa_seq_scores(params, frames, refs, warmup=warmup)
    np.testing.assert_allclose(float(scores["flicker"]), exact, rtol=1e-5)
    # The warm-up frames' references count for nothing.
    moved = refs.copy()
    moved[:warmup] += 0.5
    again = float(loss(params, frames, moved, warmup=warmup, flicker_weight=weight))
    np.testing.assert_allclose(again, got, rtol=1e-6)


def test_the_packed_sample_makes_the_engine_mse_the_sequence_loss():
    """What `ssfx.fit` minimises on `taa_seq` Samples (a weighted MSE of the
    packed prediction) is the mean sequence loss over 1 + 3 flicker_weight."""
    from ssfx.fit import MSE

    frames, refs = seq_case()
    other_refs = refs[:, ::-1] * 0.9  # a second sequence: other references
    params, warmup, weight = TAAParams(alpha=0.25, gamma=1.3), 1, 0.4
    config = TAAConfig()
    samples = [
        taa_seq_sample(frames, r, warmup=warmup, flicker_weight=weight)
        for r in (refs, other_refs)
    ]
    n, h, w = refs.shape[:3]
    for sample in samples:
        assert sample.target.shape == ((2 * n - 1) * h, w, 3)
        np.testing.assert_allclose(float(sample.weight.sum()), 1 / 3 + weight, 1e-5)
    run = jax.jit(lambda p, f: taa_seq_run(p, f, config, None)[0])
    pred = run(params, frames)
    outputs, values = _unpack(pred, n)
    np.testing.assert_array_equal(outputs, taa_sequence(frames, params)[0])
    # (jit and eager luma differ by ~1e-7: a change of 1e-4 keeps 3 digits)
    np.testing.assert_allclose(
        values**2, flicker_map(outputs, smoothing=TAA_SEQ_SMOOTHING), atol=1e-6
    )
    engine = MSE()(
        jnp.stack([pred, pred]),
        jnp.stack([s.target for s in samples]),
        jnp.stack([s.weight for s in samples]),
    )
    losses = [
        taa_seq_loss(params, frames, r, warmup=warmup, flicker_weight=weight)
        for r in (refs, other_refs)
    ]
    np.testing.assert_allclose(
        float(engine), float(np.mean(losses)) / (1 + 3 * weight), rtol=1e-4
    )


def test_sequence_loss_gradients_match_finite_differences_float64():
    with jax.enable_x64(True):
        frames, refs = seq_case()
        frames = to_float64(frames)
        params = to_float64(TAAParams(alpha=0.3, gamma=0.8))

        @jax.jit
        def loss(p):
            return taa_seq_loss(p, frames, refs, warmup=1, flicker_weight=0.5)

        grad_fn = jax.jit(jax.grad(loss))
        grad = grad_fn(params)
        for name in ("alpha", "gamma"):
            v = getattr(params, name)

            def at(t, name=name, v=v):
                return eqx.tree_at(lambda p: getattr(p, name), params, v + t)

            fd = check_directional_derivative(
                lambda t, at=at: loss(at(t)),
                lambda t, at=at, name=name: getattr(grad_fn(at(t)), name),
                rtol=1e-5,
                what=name,
            )
            assert abs(fd) > 1e-6, f"{name} does not move the loss"
            assert abs(float(getattr(grad, name)) - fd) <= 1e-9 + 1e-5 * abs(fd)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_sequence_loss_and_packed_prediction_are_finite_on_hostile_input():
    h, w, n = 7, 9, 3
    rng = np.random.default_rng(4)
    color = rng.uniform(0, 1e4, (n, h, w, 3)).astype(np.float32)
    color[:, ::2] = 0.0  # still rows: zero luma change (the square root's edge)
    z = rng.uniform(0.5, 1e4, (n, h, w)).astype(np.float32)
    normal = rng.standard_normal((n, h, w, 3)).astype(np.float32)
    normal[:, 1::2] = 0.0
    frames = TAAFrame(
        color=color, motion=rng.uniform(-50, 50, (n, h, w, 2)).astype(np.float32),
        view_z=z, prev_view_z=z[::-1], normal=normal,
        sky=(rng.uniform(size=(n, h, w)) < 0.3).astype(np.float32),
    )  # fmt: skip
    refs = np.where(rng.uniform(size=(n, h, w, 3)) < 0.5, 0.0, 1e4).astype(np.float32)
    refs[:, :, :3] = 0.2  # some still pixels

    def both(p, c):
        f = eqx.tree_at(lambda f: f.color, frames, c)
        loss = taa_seq_loss(p, f, refs, warmup=1, flicker_weight=2.0)
        u = jnp.linspace(-1.0, 1.0, (2 * n - 1) * h * w * 3).reshape(-1, w, 3)
        return loss + jnp.sum(u * taa_seq_run(p, f, TAAConfig(), None)[0])

    value, grads = jax.jit(jax.value_and_grad(both, argnums=(0, 1)))(
        TAAParams(), frames.color
    )
    assert bool(jnp.isfinite(value))
    for leaf in jax.tree.leaves(grads):
        assert bool(jnp.all(jnp.isfinite(leaf)))


def test_sequence_objective_bad_input_is_named():
    frames, refs = seq_case()
    p = TAAParams()
    with raises_named("warmup"):
        taa_seq_loss(p, frames, refs, warmup=3)  # 1 scored frame: no pair
    with raises_named("warmup"):
        taa_seq_task(warmup=-1)
    with raises_named("flicker_weight"):
        taa_seq_loss(p, frames, refs, flicker_weight=-0.1)
    with raises_named("flicker_weight"):
        taa_seq_task(flicker_weight=float("inf"))
    with raises_named("references"):
        taa_seq_sample(frames, refs[:-1])
    with raises_named("config"):
        taa_seq_task(config="variance")
    assert taa_seq_task(config=TAAConfig(box="minmax")).fit_fields == ("alpha",)
    assert taa_seq_task().fit_fields == ("alpha", "gamma")


def test_sequence_samples_of_committed_frames():
    from pathlib import Path

    from ssfx.frames import read_frame

    folder = Path(__file__).parent / "references" / "aa_camera_path"
    task = taa_seq_task(warmup=2, flicker_weight=0.5)
    assert task.samples(read_frame(folder / "frame_0006")) == {}
    (sample,) = task.samples(read_frame(folder / "frame_0007")).values()
    n, h, w = 8, 24, 32
    assert sample.inputs.color.shape == (n, h, w, 3)
    assert sample.target.shape == ((2 * n - 1) * h, w, 3)
    weight = np.asarray(sample.weight).reshape(2 * n - 1, h, w)
    assert np.all(weight[:2] == 0) and np.all(weight[2:n] > 0)  # warm-up, scored
    assert np.all(weight[n : n + 2] == 0)  # pairs touching the warm-up
    np.testing.assert_allclose(weight[n:].sum(), 0.5, rtol=1e-5)
    np.testing.assert_allclose(weight.sum(), 1 / 3 + 0.5, rtol=1e-5)
