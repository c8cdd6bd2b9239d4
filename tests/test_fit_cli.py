"""`ssfx fit` and `ssfx eval` on the committed references."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ssfx._cli import main

REFERENCES = Path(__file__).parent / "references"


def test_fit_writes_params_and_report_then_eval_reads_them(tmp_path, capsys):
    out = tmp_path / "fit"
    argv = ["fit", "ssao", "--train", str(REFERENCES / "crease"), "--heldout",
            str(REFERENCES / "mirror"), "--out", str(out), "--max-steps", "3",
            "--fields", "radius_multiplier,intensity", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    for name in ("params.json", "report.md", "loss.png", "errors.png", "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    params = json.loads((out / "params.json").read_text())
    assert params["effect"] == "ssao" and params["fit"]["fields"] == [
        "radius_multiplier",
        "intensity",
    ]
    assert params["units"]["radius_multiplier"] == "dimensionless"
    report = (out / "report.md").read_text()
    assert "Held-out metrics" in report and "mirror/frame_0000@r0.5" in report
    # Nothing is overwritten without --force.
    assert main(argv) == 2
    assert "already holds" in capsys.readouterr().err

    ev = tmp_path / "eval"
    argv = ["eval", "ssao", "--data", str(REFERENCES / "mirror"), "--params",
            str(out / "params.json"), "--out", str(ev)]  # fmt: skip
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "| mean |" in table and "psnr" in table
    data = json.loads((ev / "eval.json").read_text())
    assert data["params"] == params["params"]
    metrics = json.loads((out / "metrics.json").read_text())
    # eval of the fitted params reproduces the report's held-out MSE.
    assert data["mean"]["mse"] == pytest.approx(
        metrics["heldout_metrics_mean"]["fitted"]["mse"], rel=1e-5
    )


def test_fit_rejects_bad_arguments(tmp_path, capsys):
    base = ["fit", "gtao", "--out", str(tmp_path / "o")]
    assert main([*base, "--train", str(tmp_path)]) == 2
    assert "holds no rendered frame" in capsys.readouterr().err
    train = ["--train", str(REFERENCES / "crease")]
    assert main([*base, *train, "--fields", "radius_multiplier,nope"]) == 2
    assert "no parameter(s) 'nope'" in capsys.readouterr().err
    bad = tmp_path / "p.json"
    bad.write_text('{"final_power": 2.0, "colour": 1}')
    assert main([*base, *train, "--params", str(bad)]) == 2
    assert "no field(s) colour" in capsys.readouterr().err


def _dataset(root: Path) -> Path:
    """A dataset folder of the committed AO frames under family scene names,
    with a manifest that puts them in train / val / test."""
    import shutil

    plan = {
        "interiors-00001": ("crease", "train"),
        "thin-00002": ("mirror", "train"),
        "terrain-00003": ("crease", "val"),
        "textured-00004": ("mirror", "test"),
        "motion-00005": ("crease", "test"),
    }
    rows = []
    for scene, (source, split) in plan.items():
        folder = root / scene / "frame_0000"
        shutil.copytree(REFERENCES / source / "frame_0000", folder)
        family, seed = scene.rsplit("-", 1)
        rows.append({
            "path": f"{scene}/frame_0000", "scene": scene, "family": family,
            "scene_seed": int(seed), "split": split, "frame": 0,
            "files": {p.name: "" for p in folder.iterdir()},
        })  # fmt: skip
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return root


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
def test_fit_on_a_dataset_reports_the_test_split_per_family(tmp_path, capsys):
    data = _dataset(tmp_path / "ds")
    out = tmp_path / "fit"
    argv = ["fit", "ssao", "--data", str(data), "--split", "train", "--val", "val",
            "--test", "test", "--out", str(out), "--max-steps", "2",
            "--fields", "intensity", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    report = (out / "report.md").read_text()
    assert "## Test split (6 frames, never fitted)" in report  # 2 frames x 3 radii
    assert "### Test MSE per family" in report and "held-out gap" in report
    metrics = json.loads((out / "metrics.json").read_text())
    by = metrics["test_by_group"]
    assert set(by["defaults"]) == {"textured", "motion"} == set(by["fitted"])
    assert by["defaults"]["motion"]["frames"] == 3
    train = set(metrics["fits"]["fitted"]["train_frames"])
    assert {n.split("/")[0] for n in train} == {"interiors-00001", "thin-00002"}
    # `eval --split test` scores the same frames: its per-family means are the
    # report's for the defaults.
    ev = tmp_path / "eval"
    capsys.readouterr()
    assert main(["eval", "ssao", "--data", str(data), "--split", "test",
                 "--out", str(ev)]) == 0  # fmt: skip
    assert "Mean per family" in capsys.readouterr().out
    scored = json.loads((ev / "eval.json").read_text())["by_family"]
    for family in ("textured", "motion"):
        assert scored[family]["mse"] == pytest.approx(
            by["defaults"][family]["mse"], rel=1e-6
        )
    # One split cannot be two roles; --test needs a dataset.
    same = ["fit", "ssao", "--data", str(data), "--val", "test", "--test", "test",
            "--out", str(tmp_path / "y")]  # fmt: skip
    assert main(same) == 2
    assert "must be different splits" in capsys.readouterr().err
    bad = ["fit", "ssao", "--train", str(REFERENCES / "crease"), "--test", "test",
           "--out", str(tmp_path / "x")]  # fmt: skip
    assert main(bad) == 2
    assert "--test names a split of --data" in capsys.readouterr().err


@pytest.mark.slow  # four fits through the CLI (~1-2 min on 2 cores)
def test_fit_streams_a_dataset_with_starts_early_stopping_and_a_checkpoint(
    tmp_path, capsys
):
    data = _dataset(tmp_path / "ds")
    out = tmp_path / "fit"
    argv = ["fit", "ssao", "--data", str(data), "--val", "val", "--test", "test",
            "--out", str(out), "--max-steps", "3", "--fields", "intensity",
            "--stream", "--starts", "2", "--patience", "1", "--checkpoint",
            "--quiet"]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    report = (out / "report.md").read_text()
    assert "### Starts of `fitted` (the best validation loss wins)" in report
    assert "### Test MSE per radius (world units)" in report
    fitted = json.loads((out / "metrics.json").read_text())["fits"]["fitted"]
    assert len(fitted["starts"]) == 2 and fitted["val_history"]
    assert (out / "checkpoint.npz").exists()
    # The report and the checkpoint are never overwritten unasked; --resume
    # reads the checkpoint back (a finished fit: no step is taken again).
    assert main(argv) == 2
    assert "already holds params.json" in capsys.readouterr().err
    assert main([*argv, "--force"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main([*argv, "--resume", "--force"]) == 0
    again = json.loads((out / "metrics.json").read_text())["fits"]["fitted"]
    assert again["values"] == fitted["values"]
