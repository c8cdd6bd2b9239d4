"""`ssfx apply ao`: an effect on a G-buffer file, written as EXR."""

import json
from pathlib import Path

import numpy as np
import pytest

import ssfx.io
from ssfx._cli import main

FRAME = Path(__file__).parent / "references" / "crease" / "frame_0000"


@pytest.mark.parametrize("method", ["ssao", "hbao", "gtao"])
def test_apply_writes_visibility_with_camera(method, tmp_path):
    out = tmp_path / "ao.exr"
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"params": {"radius": 0.25}}))
    assert (
        main(
            [
                "apply",
                "ao",
                "--method",
                method,
                "--gbuffer",
                str(FRAME),
                "--out",
                str(out),
                "--params",
                str(params),
            ]
        )
        == 0
    )
    av = ssfx.io.read_image(out)
    gb, cam = ssfx.io.read_gbuffer(FRAME / "gbuffer.exr")
    assert av.shape == gb.shape
    assert np.all((av >= 0) & (av <= 1))
    assert float(av.mean()) < 1.0  # the crease scene has occlusion
    assert ssfx.io.read_camera(out).width == cam.width
    info = ssfx.io.exr_info(out)
    assert json.loads(info["attributes"]["effectParams"])["radius"] == 0.25


def test_apply_errors(tmp_path, capsys):
    out = tmp_path / "ao.exr"
    base = ["apply", "ao", "--gbuffer", str(FRAME), "--out", str(out)]
    assert main([*base, "--method", "xyz"]) == 2
    assert "ssao, hbao, gtao" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"radius": 1.0, "nope": 2}))
    assert main([*base, "--method", "ssao", "--params", str(bad)]) == 2
    assert "no field(s) nope" in capsys.readouterr().err
    out.write_bytes(b"x")
    assert main([*base, "--method", "ssao"]) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == b"x"


def test_apply_dof_matches_the_library_and_reads_fitted_params(tmp_path):
    """`ssfx apply dof` with an `ssfx fit`-style params.json equals `ssfx.dof.dof`."""
    import jax

    from ssfx import dof

    frame = Path(__file__).parent / "references" / "dof_depth_range" / "frame_0000"
    values = {"aperture_radius": 0.02, "focus_distance": 2.5}
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"format": "ssfx.params", "params": values}))
    out = tmp_path / "dof.exr"
    argv = ["apply", "dof", "--gbuffer", str(frame), "--out", str(out),
            "--params", str(params)]  # fmt: skip
    assert main(argv) == 0
    got = ssfx.io.read_image(out)
    gb, cam = ssfx.io.read_gbuffer(frame / "gbuffer.exr")
    color = ssfx.io.read_image(frame / "ref_beauty.exr")[..., :3]
    want = jax.jit(lambda c, g, k, p: dof.dof(c, g, k, p))(
        color, gb, cam, dof.DoFParams(**values)
    )
    np.testing.assert_allclose(got[..., :3], np.asarray(want), atol=1e-6)
    assert main(argv) == 2  # exists: not overwritten without --force
    bad = tmp_path / "c.exr"
    assert main(["apply", "dof", "--gbuffer", str(frame), "--out", str(bad),
                 "--color", str(tmp_path / "none.exr")]) == 2  # fmt: skip
