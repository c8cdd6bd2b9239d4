"""The family hold-out (`experiments/generalisation.py`) on a dataset of
committed frames: folds never train on the family they test, the table has
a row pair per effect and a column per family, and its cuts are the numbers
of `results.json`."""

import json
import re
import shutil
from pathlib import Path

import pytest

from experiments import generalisation as G

REFERENCES = Path(__file__).parent / "references"


def _dataset(root: Path) -> Path:
    """Three families of the committed AO frames (48x36), five scenes, with a
    manifest (families and splits as `ssfx dataset make` writes them)."""
    plan = {
        "ridge-00001": ("crease", "train"),
        "ridge-00002": ("mirror", "test"),
        "glass-00003": ("mirror", "train"),
        "glass-00004": ("crease", "val"),
        "pit-00005": ("crease", "train"),
    }
    rows = []
    for scene, (source, split) in plan.items():
        folder = root / scene / "frame_0000"
        shutil.copytree(REFERENCES / source / "frame_0000", folder)
        family = scene.rsplit("-", 1)[0]
        rows.append({
            "path": f"{scene}/frame_0000", "scene": scene, "family": family,
            "split": split, "frame": 0,
            "files": {p.name: "" for p in folder.iterdir()},
        })  # fmt: skip
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return root


def test_family_frames_and_folds(tmp_path):
    frames = G.family_frames(_dataset(tmp_path / "ds"))
    # Every split of a family, families sorted.
    assert list(frames) == ["glass", "pit", "ridge"]
    assert [p.parent.name for p in frames["ridge"]] == ["ridge-00001", "ridge-00002"]
    folds = G.folds(list(frames))
    assert [held for held, _ in folds] == ["glass", "pit", "ridge", G.ALL]
    for held, train in folds[:-1]:
        assert held not in train and len(train) == 2
    assert folds[-1][1] == ["glass", "pit", "ridge"]
    with pytest.raises(ValueError, match="at least two families"):
        G.folds(["glass"])


def test_missing_dataset_names_make_demo(tmp_path, capsys):
    argv = ["--data", str(tmp_path / "none"), "--out", str(tmp_path / "out")]
    assert G.main(argv) == 2
    err = capsys.readouterr().err
    assert "make demo" in err and "no manifest.jsonl" in err


def test_cut():
    assert G.cut(0.02, 0.015) == pytest.approx(0.25)
    assert G.cut(0.02, 0.025) == pytest.approx(-0.25)
    # Above a floor of 0.01: 0.01 -> 0.005 above it.
    assert G.cut(0.02, 0.015, 0.01) == pytest.approx(0.5)
    assert G.cut(0.01, 0.01, 0.01) is None


@pytest.mark.slow  # three SSAO fits and the AO evaluation: ~1 min on 2 cores
def test_holdout_run_on_committed_frames(tmp_path, capsys):
    data = _dataset(tmp_path / "ds")
    out = tmp_path / "out"
    argv = ["--data", str(data), "--effects", "ssao", "--radius", "0.5",
            "--max-steps", "2", "--out", str(out)]  # fmt: skip
    assert G.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    fams = ["glass", "pit", "ridge"]
    assert list(results["families"]) == fams
    r = results["effects"]["ssao"]
    assert list(r["folds"]) == [*fams, G.ALL]
    # The fit engine's per-frame loss, ssfx.fit.evaluate and the main job's AO
    # evaluation agree on the same samples.
    assert r["check_max_rel"] < G.CHECK_RTOL
    assert r["main_check_max_rel"] < G.CHECK_RTOL
    for held in fams:
        fold = r["folds"][held]
        # Training never sees the held-out family; the test is all of it.
        assert held not in fold["train_families"]
        assert not any(n.startswith(held + "-") for n in fold["train_samples"])
        assert all(n.startswith(held + "-") for n in fold["test_samples"])
        assert all(n.endswith("@r0.5") for n in fold["test_samples"])
        assert len(fold["test_samples"]) == len(results["families"][held])
        cell = fold["test"][held]
        assert cell["cut"] == pytest.approx(
            1 - cell["fitted_mse"] / cell["defaults_mse"], rel=1e-12
        )
        assert 0 < cell["noise_floor"] < cell["defaults_mse"]
    everything = r["folds"][G.ALL]
    assert sorted(everything["test_samples"]) == sorted(everything["train_samples"])
    assert set(everything["test"]) == set(fams)
    # The fit lowers its own training loss.
    assert everything["train_loss"] < everything["train_loss0"]

    # table.md: a hold-out and an in-distribution row per effect, one column
    # per family plus the mean, and its cuts are results.json's.
    text = (out / "table.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ssao |")]
    head = next(line for line in text.splitlines() if line.startswith("| effect |"))
    assert head.split("|")[3:-2] == [f" {f} " for f in fams]
    hold, ind = rows[0], rows[1]
    assert "other families" in hold and "all families" in ind
    cells = [c.strip() for c in hold.split("|")[3:-2]]
    assert cells == [f"{100 * r['folds'][f]['test'][f]['cut']:+.1f}%" for f in fams]
    cells = [c.strip() for c in ind.split("|")[3:-2]]
    assert cells == [f"{100 * everything['test'][f]['cut']:+.1f}%" for f in fams]
    floors = next(line for line in text.splitlines() if "| noise floor |" in line)
    assert re.findall(r"\d\.\d{5}", floors) == [
        f"{results['noise_floor'][f]:.5f}" for f in fams
    ]
    # Nothing is overwritten without --force.
    assert G.main(argv) == 2
    assert "use --force" in capsys.readouterr().err
