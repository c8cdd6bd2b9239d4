"""Depth of field against Mitsuba's thin-lens renders (ssfx.testing).

The committed frame `tests/references/dof_depth_range/frame_0000/` holds the
`depth_range` scene at 64x48: G-buffer, pinhole `ref_beauty.exr` (the
effect's input) and thin-lens `ref_dof.exr` (aperture 0.025, focus 3 m;
`data_gen.scenes.DEPTH_RANGE_DOF`), both 4096 spp in 8 passes, about 220 KB.
Regenerate with

    .venv/bin/python -m pytest tests/test_dof_references.py --ssfx-regenerate

The threshold is the mean absolute error measured at commit time with a 30%
margin (mitsuba-style per-scene thresholds); the pinhole image itself is the
baseline the effect must beat. The reference's own noise: its stderr layer
averages 0.0023, so noise alone gives an MAE of about 0.0019
(`sqrt(2/pi)` times it) and a mean squared error of 1.2e-5.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx.testing
from data_gen.dof import read_dof_settings
from ssfx.dof import SPIRAL_TAPS, DoFConfig, DoFParams, dof

FRAME = Path(__file__).parent / "references" / "dof_depth_range" / "frame_0000"
RESOLUTION = (64, 48)
SPP = 4096
PASSES = 8

#: MAE of `dof` at the reference's lens and default blend parameters (the
#: default exact gather, and the 48-tap spiral), and of the pinhole input, on
#: the committed frame (`python -m tests.test_dof_references` prints them).
MEASURED_MAE = {
    "dof": 0.0068,
    "dof_mip2": 0.0071,
    "dof_taps": 0.0064,
    "dof_taps_mip2": 0.0072,
    "pinhole": 0.0108,
}


def _render(out: Path, *, resolution, spp: int, seed: int) -> Path:
    import data_gen

    (frame,) = data_gen.render_scene(
        "depth_range",
        out,
        resolution=resolution,
        spp=spp,
        passes=PASSES,
        frames=1,
        seed=seed,
        progress=False,
        refs=("beauty", "dof"),
    )
    return Path(frame)


@ssfx.testing.reference(FRAME)
def _regenerate(target: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        frame = _render(Path(tmp), resolution=RESOLUTION, spp=SPP, seed=0)
        shutil.copytree(frame, target)


def _inputs(frame):
    beauty = frame.color("beauty")
    target = frame.image("dof")[..., :3]
    lens = read_dof_settings(frame.reference_path("dof"))
    return beauty, target, DoFParams(**lens)


def _mae(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).mean())


def test_committed_reference_is_what_it_says(ssfx_reference):
    frame = ssfx_reference.frame(FRAME)
    assert frame.meta["refs"] == ["beauty", "dof"]
    lens = read_dof_settings(frame.reference_path("dof"))  # float32 in the header
    assert lens == pytest.approx({"aperture_radius": 0.025, "focus_distance": 3.0})
    assert frame.meta["spp"] == SPP and frame.meta["resolution"] == list(RESOLUTION)


@pytest.mark.parametrize(
    "downsample, taps",
    [
        (1, None),
        (2, None),
        # The spiral's, in `make test-slow` (default-suite budget).
        pytest.param(1, SPIRAL_TAPS, marks=pytest.mark.slow),
        pytest.param(2, SPIRAL_TAPS, marks=pytest.mark.slow),
    ],
    ids=["exact", "exact-mip2", "taps", "taps-mip2"],
)
def test_dof_matches_the_thin_lens_reference(downsample, taps, ssfx_reference):
    frame = ssfx_reference.frame(FRAME)
    beauty, target, lens = _inputs(frame)
    out = np.asarray(
        dof(
            frame.gbuffer,
            frame.camera,
            beauty,
            lens,
            config=DoFConfig(downsample=downsample, taps=taps),
        )
    )
    name = "dof" if taps is None else "dof_taps"
    name += "" if downsample == 1 else f"_mip{downsample}"
    ssfx_reference.check(
        out,
        FRAME / "ref_dof.exr",
        metric="absolute",
        mean_tol=1.3 * MEASURED_MAE[name],
        name=f"depth_range_{name}",
    )
    # And it is closer to the thin lens than the pinhole image it started from.
    assert _mae(out, target) < 0.8 * _mae(beauty, target)


def test_fit_recovers_the_aperture_of_the_thin_lens_reference(ssfx_reference):
    """Adam on the aperture (from 2.5x too small) and the two rim/blend
    parameters (focus known) against the Mitsuba thin-lens render. With the
    blend parameters fixed at their defaults the aperture comes out 19% too
    large (0.0298: the fit widens the lens to make up for sub-pixel blur the
    default rim misses); fitted with them, 7% too small (0.0232, measured)."""
    import optax

    frame = ssfx_reference.frame(FRAME)
    beauty, target, lens = _inputs(frame)
    gb, cam = frame.gbuffer, frame.camera

    def loss(theta):
        p = DoFParams(
            aperture_radius=jnp.exp(theta[0]),
            focus_distance=lens.focus_distance,
            edge_px=2.0 * jax.nn.sigmoid(theta[1]),
            near_transition_px=jnp.exp(theta[2]),
        )
        return jnp.mean((dof(gb, cam, beauty, p) - target) ** 2)

    step = jax.jit(jax.value_and_grad(loss))
    theta = jnp.array([np.log(0.01), 0.0, 0.0], jnp.float32)
    opt = optax.adam(0.05)
    state = opt.init(theta)
    first = None
    for _ in range(100):
        value, grad = step(theta)
        first = value if first is None else first
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
    a = float(jnp.exp(theta[0]))
    assert abs(a - 0.025) < 0.15 * 0.025, a
    assert float(loss(theta)) < 0.5 * float(first)


@pytest.mark.slow
@pytest.mark.mitsuba
def test_fit_recovers_aperture_and_focus_at_128x96(tmp_path):
    """Both lens parameters from a wrong start (0.01, 1.5 m), against a fresh
    128x96 thin-lens render (the far field's CoC reaches ~1 px there; at 64x48
    the focus distance is barely identifiable)."""
    import optax

    frame = ssfx.testing.load_frame(
        _render(tmp_path, resolution=(128, 96), spp=1024, seed=3)
    )
    beauty, target, _ = _inputs(frame)
    gb, cam = frame.gbuffer, frame.camera

    def loss(theta):
        p = DoFParams(
            aperture_radius=jnp.exp(theta[0]), focus_distance=jnp.exp(theta[1])
        )
        return jnp.mean((dof(gb, cam, beauty, p) - target) ** 2)

    step = jax.jit(jax.value_and_grad(loss))
    theta = jnp.log(jnp.array([0.01, 1.5]))
    opt = optax.adam(0.05)
    state = opt.init(theta)
    for _ in range(150):
        _, grad = step(theta)
        updates, state = opt.update(grad, state)
        theta = optax.apply_updates(theta, updates)
    a, f = np.exp(np.asarray(theta))
    assert abs(a - 0.025) < 0.1 * 0.025 and abs(f - 3.0) < 0.2 * 3.0, (a, f)


if __name__ == "__main__":  # print the table MEASURED_MAE comes from
    frame = ssfx.testing.load_frame(FRAME)
    beauty, target, lens = _inputs(frame)
    stderr = frame.layers("dof")["stderr"][..., :3]
    noise = float((stderr**2).mean())
    print(f"reference noise: mean stderr {stderr.mean():.4f}, mean se^2 {noise:.2e}")
    print(f"pinhole MAE {_mae(beauty, target):.4f}")
    for taps in (None, 16, 32, SPIRAL_TAPS, 64):
        for k in (1, 2, 4):
            config = DoFConfig(downsample=k, taps=taps)
            out = np.asarray(
                dof(frame.gbuffer, frame.camera, beauty, lens, config=config)
            )
            mse = float(((out - target) ** 2).mean())
            print(
                f"dof taps={taps} downsample={k} MAE {_mae(out, target):.5f} "
                f"bias^2 {mse - noise:.3e} (MSE less the reference's noise)"
            )


def test_task_loads_the_frame_and_applies(ssfx_reference, tmp_path):
    from ssfx.dof._task import DOF_TASK, TASKS
    from ssfx.frames import FrameError, read_frame
    from ssfx.tasks import get_task

    assert get_task("dof") is DOF_TASK and TASKS == (DOF_TASK,)
    assert DOF_TASK.config == DoFConfig() and DOF_TASK.options == ("color",)
    frame = ssfx_reference.frame(FRAME)
    (sample,) = DOF_TASK.samples(frame).values()
    beauty, target, lens = _inputs(frame)
    np.testing.assert_array_equal(sample.target, target)
    np.testing.assert_array_equal(sample.inputs["color"], beauty)  # the pinhole input
    assert sample.weight.shape == frame.gbuffer.shape
    assert set(DOF_TASK.fit_fields) <= set(DoFParams.bounds())
    apply = jax.jit(DOF_TASK.apply)
    out = apply(lens, sample.inputs, jax.random.key(0))
    np.testing.assert_allclose(
        out, dof(frame.gbuffer, frame.camera, beauty, lens), atol=1e-6
    )
    image, layers = DOF_TASK.outputs(lens, DOF_TASK.inputs(frame))
    np.testing.assert_array_equal(image, out)
    assert layers == {}
    # `inputs` takes another colour image (`ssfx apply dof --color`).
    grey = np.full(beauty.shape, 0.25, np.float32)
    np.testing.assert_array_equal(DOF_TASK.inputs(frame, color=grey)["color"], grey)
    # The default start is not the reference's lens, and is worse than it.
    start = apply(DOF_TASK.params(), sample.inputs, jax.random.key(0))
    assert _mae(start, target) > _mae(out, target)
    # A frame without the thin-lens reference says how to render it.
    shutil.copy(FRAME / "gbuffer.exr", tmp_path / "gbuffer.exr")
    shutil.copy(FRAME / "ref_beauty.exr", tmp_path / "ref_beauty.exr")
    with pytest.raises(FrameError, match=r"ref_dof.exr.*--refs beauty,dof"):
        DOF_TASK.samples(read_frame(tmp_path))


@pytest.mark.mitsuba
def test_render_hook_selects_the_thin_lens_reference(tmp_path):
    import json

    import data_gen

    small = dict(resolution=(16, 12), spp=4, passes=2, progress=False)
    # Asked for explicitly, and by default for a scene that defines a lens; a
    # jittered frame (frame 1) says why it has none.
    folders = data_gen.render_scene(
        "depth_range", tmp_path / "a", frames=2, refs=("beauty", "dof"), **small
    )
    metas = [json.loads((f / "meta.json").read_text()) for f in folders]
    assert (folders[0] / "ref_dof.exr").is_file() and metas[0]["refs"] == [
        "beauty",
        "dof",
    ]
    assert not (folders[1] / "ref_dof.exr").exists()
    assert "principal point" in metas[1]["references"]["dof"]["skipped"]
    (default,) = data_gen.render_scene("depth_range", tmp_path / "b", **small)
    assert (default / "ref_dof.exr").is_file()
    # A beauty-only request matches the frame that also holds the lens.
    data_gen.render_scene("depth_range", tmp_path / "b", **small)
    with pytest.raises(ValueError, match="thin-lens"):
        data_gen.render_scene("crease", tmp_path / "c", refs="beauty,dof", **small)
