"""The foundation against committed reference frames (through `ssfx.testing`).

`tests/references/<scene>/frame_0000/` holds small `data_gen` frames (G-buffer,
path-traced beauty with a standard-error layer, meta.json). Regenerate them
with

    .venv/bin/python -m pytest tests/test_references.py --ssfx-regenerate

which renders them through `data_gen` at the settings below.
"""

import shutil
import tempfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import ssfx.testing

SCENES = ("crease", "mirror")
RESOLUTION = (48, 36)
REFERENCE_SPP = 1024
PASSES = 8
REFERENCE_ROOT = Path(__file__).parent / "references"


def _frame_dir(scene: str) -> Path:
    return REFERENCE_ROOT / scene / "frame_0000"


def _render(scene: str, out: Path, *, spp: int, seed: int) -> Path:
    import data_gen

    (frame,) = data_gen.render_scene(
        scene,
        out,
        resolution=RESOLUTION,
        spp=spp,
        passes=PASSES,
        frames=1,
        seed=seed,
        progress=False,
    )
    return Path(frame)


def _regenerator(scene: str):
    def regenerate(target: Path) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            frame = _render(scene, Path(tmp), spp=REFERENCE_SPP, seed=0)
            shutil.copytree(frame, target)

    return regenerate


for _scene in SCENES:
    ssfx.testing.reference(_frame_dir(_scene))(_regenerator(_scene))


@pytest.mark.parametrize("scene", SCENES)
def test_committed_gbuffer_obeys_the_camera_model(scene, ssfx_reference):
    """No Mitsuba needed: the committed AOVs agree with `ssfx.Camera`."""
    frame = ssfx_reference.frame(_frame_dir(scene))
    gb, cam = frame.gbuffer, frame.camera
    covered = ~gb.sky
    assert 0.2 < float(jnp.mean(covered)) <= 1.0
    xy, view_z = cam.project(gb.position)
    err_px = jnp.abs(xy - cam.pixel_centers())[covered]
    assert float(jnp.max(err_px)) < 1e-3
    np.testing.assert_allclose(view_z[covered], gb.view_z[covered], rtol=1e-5)
    rebuilt = cam.position_from_view_z(gb.finite_view_z())
    np.testing.assert_allclose(
        rebuilt[covered], gb.position[covered], rtol=1e-4, atol=1e-4
    )
    # Normals are unit and face the viewer.
    to_eye = cam.origin - gb.position
    facing = jnp.sum(gb.normal * to_eye, axis=-1)[covered]
    assert float(jnp.min(facing)) >= 0
    np.testing.assert_allclose(
        jnp.linalg.norm(gb.normal[covered], axis=-1), 1, atol=1e-5
    )


@pytest.mark.mitsuba
@pytest.mark.parametrize("scene", SCENES)
def test_fresh_render_matches_committed_reference(scene, ssfx_reference, tmp_path):
    """Today's data_gen reproduces the committed frame (any variant)."""
    frame = ssfx_reference.frame(_frame_dir(scene))
    fresh = ssfx.testing.load_frame(_render(scene, tmp_path, spp=64, seed=1))
    # Geometry: the same up to the last bits that differ between variants.
    for field in ("position", "normal", "albedo"):
        ssfx_reference.check(
            np.asarray(getattr(fresh.gbuffer, field)),
            (frame.path / "gbuffer.exr", field),
            metric="absolute",
            mean_tol=1e-5,
            max_tol=1e-3,
            name=f"{scene}_{field}",
        )
    # Beauty: an independent render (other seed, 64 spp) must agree with the
    # reference within its noise: Mitsuba's per-pixel z-test, Student-t with
    # passes - 1 degrees of freedom for the pass-based standard errors.
    ssfx_reference.check(
        fresh.reference("beauty")[..., :3],
        frame.path / "ref_beauty.exr",
        stderr_layer="stderr",
        actual_stderr=fresh.reference("beauty", layer="stderr"),
        stderr_dof=PASSES - 1,
        actual_stderr_dof=PASSES - 1,
        # The per-pixel test is blind to a small uniform bias (a 10% brighter
        # render passes it at 64 spp); the summed z-score reaches ~6 for a 1%
        # bias on these frames (measured) and is ~N(0, 1) when unbiased.
        bias_z_tol=4.5,
        name=f"{scene}_beauty",
    )
