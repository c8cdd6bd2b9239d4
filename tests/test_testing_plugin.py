"""The ssfx pytest plugin, run on example test files through pytest's `pytester`.

Inner runs are subprocesses (`runpytest_subprocess`): in-process inner sessions
crash pytest-xdist workers. One of them loads the plugin from its entry point
with `--jaxtyping-packages=ssfx,...` as this project's own test run does. The
inner runs have no ini file, so the project's `addopts` do not apply to them.
"""

from __future__ import annotations

import hashlib
import textwrap

import matplotlib.figure  # noqa: F401 (see below)
import matplotlib.image
import numpy as np
import pytest
import scipy.stats  # noqa: F401
import skimage.metrics  # noqa: F401

import ssfx.io
import ssfx.testing._diagnostics  # noqa: F401

# In-process pytester runs restore sys.modules afterwards, so a library first
# imported inside one is imported again by the next; matplotlib does not survive
# that (two copies of its classes). Import what the plugin uses up front.

pytest_plugins = ["pytester"]

REF = "tests/references/flat.exr"
PERTURBED = "test_example.py__test_perturbed"  # its diagnostics folder


def _reference(pytester, rel=REF, value=0.5, shape=(8, 12, 3)):
    path = pytester.path / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.full(shape, value, np.float32)
    image[:, : shape[1] // 2] *= 2  # not flat: a step, so errors have structure
    ssfx.io.write_image(path, image, overwrite=True)
    return path


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _test_file(pytester, body, name="test_example"):
    return pytester.makepyfile(**{name: textwrap.dedent(body)})


def _run(pytester, *args):
    # In a subprocess: in-process inner sessions kill pytest-xdist workers
    # ("node down: Not properly terminated") when the suite runs with -n.
    return pytester.runpytest_subprocess(
        "-p", "no:cacheprovider", "-p", "no:xdist", *args
    )


CHECKS = """
    import numpy as np

    def test_close(ssfx_reference):
        ref = ssfx_reference.image("flat")
        ssfx_reference.check(ref * 1.01, "flat", mean_tol=0.02, max_tol=0.05)

    def test_perturbed(ssfx_reference):
        ref = ssfx_reference.image("flat")
        ssfx_reference.check(ref * 1.3, "flat", mean_tol=0.05)

    def test_shape(ssfx_reference):
        ref = ssfx_reference.image("flat")
        ssfx_reference.check(ref[:, :-1], "flat", mean_tol=0.05)
"""


def test_pass_fail_and_shape_mismatch(pytester):
    _reference(pytester)
    _test_file(pytester, CHECKS)
    result = _run(pytester, "--ssfx-diagnostics", "diag")
    result.assert_outcomes(passed=1, failed=2)
    out = result.stdout.str()
    # The perturbed image: metric, value, tolerance and where the files are.
    result.stdout.fnmatch_lines(
        [
            "*image 'flat' differs from its reference: relative error (eps=0.01) over "
            "96 pixels x 3 channels",
            "*FAIL  mean relative error = 0.3 > mean_tol = 0.05",
            f"*reference: {pytester.path / REF}",
            f"*diagnostics in {pytester.path / 'diag' / PERTURBED}/:",
            "*flat.png  (actual | reference | error)",
        ]
    )
    folder = pytester.path / "diag" / PERTURBED
    for name in (
        "flat_actual.exr",
        "flat_reference.exr",
        "flat_error.exr",
        "flat.json",
    ):
        assert (folder / name).is_file(), name
    png = matplotlib.image.imread(folder / "flat.png")
    assert png.ndim == 3 and png.shape[0] > 100
    np.testing.assert_allclose(
        ssfx.io.read_image(folder / "flat_error.exr"), 0.3, rtol=1e-5
    )
    # The shape mismatch is reported as such, not as a numeric failure.
    assert "shape mismatch: actual (8, 11, 3) vs reference (8, 12, 3)" in out
    assert "cannot be compared with its reference" in out
    assert "ssfx: diagnostics of failed comparisons" in out
    assert not (pytester.path / "diag" / "test_example.py__test_close").exists()


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_default_diagnostics_folder_is_under_basetemp(pytester):
    _reference(pytester)
    _test_file(pytester, CHECKS)
    result = _run(pytester, "-k", "perturbed")
    result.assert_outcomes(failed=1)
    pngs = list(pytester.path.parent.rglob("ssfx-diagnostics/*/flat.png"))
    assert len(pngs) == 1, pngs
    assert f"diagnostics in {pngs[0].parent}/" in result.stdout.str()


REGENERATED = """
    import numpy as np
    import ssfx.io
    import ssfx.testing

    @ssfx.testing.reference("tests/references/flat.exr")
    def render_flat(target):
        # stands in for data_gen.render_scene(...) + copying its ref_*.exr
        open("regenerator_called", "a").write("flat\\n")
        ssfx.io.write_image(target, np.full((8, 12, 3), {value}, np.float32))

    def test_flat(ssfx_reference):
        actual = np.full((8, 12, 3), 0.5, np.float32)
        ssfx_reference.check(actual, "tests/references/flat.exr", max_tol=1e-6)

    def test_flat_again(ssfx_reference):
        actual = np.full((8, 12, 3), 0.5, np.float32)
        ssfx_reference.check(actual, "flat", max_tol=1e-6)
"""


def test_missing_reference_fails_and_says_how_to_regenerate(pytester):
    _test_file(pytester, REGENERATED.format(value=0.5))
    result = _run(pytester, "-k", "test_flat and not again")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(
        [
            "*reference tests/references/flat.exr does not exist.",
            "*test_example.render_flat renders it; regenerate it with:",
            "*pytest test_example.py::test_flat --ssfx-regenerate",
        ]
    )
    assert not (pytester.path / REF).exists()
    assert not (pytester.path / "regenerator_called").exists()


def test_regenerate_writes_only_when_asked(pytester):
    _test_file(pytester, REGENERATED.format(value=0.5))
    path = _reference(pytester, value=0.25)  # an outdated reference
    before = _digest(path)
    # Without the flag: compared (and failing), never touched.
    result = _run(pytester)
    result.assert_outcomes(failed=2)
    assert _digest(path) == before
    assert not (pytester.path / "regenerator_called").exists()
    # With the flag: regenerated once for both tests, comparisons skipped.
    result = _run(pytester, "--ssfx-regenerate", "-rs")
    result.assert_outcomes(skipped=2)
    result.stdout.fnmatch_lines(
        [
            "*ssfx: regenerated references*",
            "tests/references/flat.exr  (test_example.render_flat, * s, for "
            "test_example.py::test_flat)",
            "*regenerated tests/references/flat.exr with test_example.render_flat in "
            "* s; comparison skipped (--ssfx-regenerate)",
            "*tests/references/flat.exr was regenerated earlier in this session (by "
            "test_example.py::test_flat); comparison skipped (--ssfx-regenerate)",
        ]
    )
    assert (pytester.path / "regenerator_called").read_text() == "flat\n"
    assert _digest(path) != before
    np.testing.assert_array_equal(ssfx.io.read_image(path), 0.5)
    # And now the comparison passes.
    _run(pytester).assert_outcomes(passed=2)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_regenerate_without_regenerator_fails(pytester):
    _reference(pytester)
    _test_file(
        pytester,
        """
        def test_no_regenerator(ssfx_reference):
            ssfx_reference.check(ssfx_reference.image("flat"), "flat", max_tol=0)
    """,
    )
    before = _digest(pytester.path / REF)
    result = _run(pytester, "--ssfx-regenerate")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(
        [
            "*--ssfx-regenerate: no regenerator is registered for "
            "tests/references/flat.exr; register one with "
            "@ssfx.testing.reference('tests/references/flat.exr')*",
        ]
    )
    assert _digest(pytester.path / REF) == before
    # Without the flag the same test compares and passes.
    _run(pytester).assert_outcomes(passed=1)


def test_frames_and_fixture_registration(pytester):
    _test_file(
        pytester,
        """
        import json
        import numpy as np
        import ssfx
        import ssfx.io

        def render_frame(target):
            # a frame folder as data_gen writes it
            target.mkdir()
            h, w = 6, 8
            n = np.zeros((h, w, 3), np.float32)
            n[..., 2] = -1
            g = ssfx.GBuffer(
                view_z=np.full((h, w), 2.0, np.float32),
                position=np.zeros((h, w, 3), np.float32), normal=n, geo_normal=n,
                albedo=np.full((h, w, 3), 0.5, np.float32),
                roughness=np.zeros((h, w), np.float32),
                material_id=np.ones((h, w), np.int32),
                coverage=np.ones((h, w), np.float32))
            cam = ssfx.Camera(world_to_camera=np.eye(4, dtype=np.float32),
                              fov_x=1.0, width=w, height=h)
            ssfx.io.write_gbuffer(target / "gbuffer.exr", g, cam)
            ssfx.io.write_image(target / "ref_ao.exr", np.full((h, w), 0.7, np.float32))
            (target / "meta.json").write_text(json.dumps({"spp": 16}))

        def test_frame(ssfx_reference):
            ssfx_reference.regenerator("tests/references/tiny", render_frame)
            frame = ssfx_reference.frame("tiny")
            assert frame.meta == {"spp": 16} and frame.references == ("ao",)
            ao = np.full((6, 8), 0.7, np.float32)
            ssfx_reference.check(ao, frame.reference_path("ao"), max_tol=1e-6)
            gbuffer, camera = ssfx_reference.gbuffer(
                "tests/references/tiny/gbuffer.exr")
            assert camera.shape == (6, 8)
    """,
    )
    result = _run(pytester)
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*reference tests/references/tiny does not exist.*"])
    assert not (pytester.path / "tests/references/tiny").exists()
    # The folder's regenerator covers the files in it: regenerated once, then the
    # check inside the folder is skipped.
    result = _run(pytester, "--ssfx-regenerate", "-rs")
    result.assert_outcomes(skipped=1)
    result.stdout.fnmatch_lines(
        ["*regenerated tests/references/tiny with test_example.render_frame in * s*"]
    )
    assert sorted(
        p.name for p in (pytester.path / "tests/references/tiny").iterdir()
    ) == ["gbuffer.exr", "meta.json", "ref_ao.exr"]
    _run(pytester).assert_outcomes(passed=1)


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_entry_point_with_jaxtyping_instrumentation(pytester):
    """The plugin loads from its entry point without importing ssfx, so that
    `--jaxtyping-packages=ssfx,...` (this project's addopts) still instruments it."""
    _reference(pytester)
    _test_file(
        pytester,
        """
        import sys

        import jaxtyping
        import numpy as np
        import pytest

        import ssfx.testing

        def test_instrumented(ssfx_reference, ssfx_diagnostics):
            assert ssfx_diagnostics.is_dir()
            ref = ssfx_reference.image("flat")
            ssfx_reference.check(ref, "flat", max_tol=0)
            # ssfx is type-checked: beartype rejects a str tolerance before the body.
            with pytest.raises(jaxtyping.TypeCheckError):
                ssfx.testing.compare_images(ref, ref, mean_tol="0.1")
    """,
    )
    result = pytester.runpytest_subprocess(
        "-p", "no:cacheprovider", "--jaxtyping-packages=ssfx,beartype.beartype"
    )
    result.assert_outcomes(passed=1)
    result.stdout.fnmatch_lines(["ssfx: compare; reference names in tests/references*"])
