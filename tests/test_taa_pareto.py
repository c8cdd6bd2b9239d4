"""`experiments/taa_pareto.py`: the front's geometry, its outputs, and a tiny run
on committed frames whose training front must be monotone."""

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import taa_pareto as tp

FRAMES = Path(__file__).parent / "references" / "aa_camera_path"


def test_knee_is_the_corner_of_an_l_shaped_front():
    # error rises, flicker falls; the corner (index 2) is far from the chord.
    front = [(1.0, 10.0), (1.1, 4.0), (1.3, 1.2), (4.0, 1.0), (9.0, 0.9)]
    assert tp.knee(front) == 2
    # Scaling an axis does not move the knee (both are scaled to their range).
    assert tp.knee([(1e-3 * x, y) for x, y in front]) == 2
    # A straight front has no interior knee: the end nearer the origin after
    # scaling (both ends are at 1 here: the first), nor has a concave one.
    assert tp.knee([(0.0, 1.0), (0.5, 0.5), (1.0, 0.0)]) == 0
    assert tp.knee([(0.0, 1.0), (0.8, 0.8), (1.0, 0.0)]) == 0
    assert tp.knee([(0.0, 1.0), (0.8, 0.8), (1.0, 0.0), (1.2, 0.0)]) == 2
    assert tp.knee([(2.0, 3.0)]) == 0
    with pytest.raises(ValueError, match="points"):
        tp.knee([])


def test_dominance_and_hypervolume():
    front = [(1.0, 3.0), (2.0, 1.0)]
    assert tp.dominated((2.0, 3.0), front)
    assert not tp.dominated((1.0, 3.0), front)  # equal is not dominated
    assert not tp.dominated((0.5, 5.0), front)
    # Up to (3, 4): the union of [1, 3] x [3, 4] and [2, 3] x [1, 4].
    assert tp.hypervolume(front, (3.0, 4.0)) == pytest.approx(2 * 1 + 1 * 2)
    assert tp.hypervolume([(5.0, 5.0)], (3.0, 4.0)) == 0.0
    # A dominated point adds nothing.
    assert tp.hypervolume([*front, (2.5, 3.5)], (3.0, 4.0)) == pytest.approx(4.0)


def test_monotone_allows_the_tolerance_only():
    assert tp.monotone([3.0, 2.0, 2.0, 1.0], rtol=0.0) == (True, 0.0)
    ok, worst = tp.monotone([3.0, 2.0, 2.001], rtol=1e-3)
    assert ok and worst == pytest.approx(5e-4)
    ok, worst = tp.monotone([3.0, 2.0, 2.1], rtol=1e-3)
    assert not ok and worst == pytest.approx(0.05)


def test_bad_arguments_are_named_before_any_work(tmp_path):
    for text in ("0,x", "-1,2", "1,0.5", "0,0", "nan"):
        with pytest.raises(ValueError, match="--weights"):
            tp.parse_weights(text)
    assert tp.parse_weights("0, 0.1,1") == (0.0, 0.1, 1.0)
    with pytest.raises(ValueError, match="--boxes"):
        tp.parse_boxes("variance,aabb")
    with pytest.raises(ValueError, match="--pick"):
        tp.main(["--weights", "0,1", "--pick", "0.5", "--out", str(tmp_path)])
    # Existing outputs are never replaced without --force (checked first).
    (tmp_path / tp.JSON_NAME).write_text("{}")
    with pytest.raises(ValueError, match="--force"):
        tp.main(["--out", str(tmp_path), "--train", "nowhere", "--heldout", "x"])
    assert (tmp_path / tp.JSON_NAME).read_text() == "{}"


@pytest.mark.slow  # three fits through the scan (~2 min on 2 shared cores)
def test_tiny_run_on_committed_frames_gives_a_monotone_front(tmp_path):
    out = tmp_path / "pareto"
    argv = ["--train", str(FRAMES), "--heldout", str(FRAMES), "--weights",
            "0,0.3,3", "--boxes", "variance", "--max-steps", "8", "--out",
            str(out)]  # fmt: skip
    doc = tp.main(argv)
    points = doc["fronts"]["variance"]
    assert [p["weight"] for p in points] == [0.0, 0.3, 3.0]
    smooth = [p["train"]["flicker_smooth"] for p in points]
    # More flicker weight never increases the training flicker (the term the
    # fit minimises), up to the solver's tolerance.
    ok, worst = tp.monotone(smooth, rtol=1e-3)
    assert ok, (smooth, worst)
    assert doc["monotone"]["variance"]["flicker_smooth_monotone"]
    assert smooth[-1] < smooth[0], "the flicker weight changed nothing"
    errors = [p["train"]["mse"] for p in points]
    assert errors[-1] >= errors[0] * (1 - 1e-3), "lower flicker came for free?"
    for p in points:  # the exact metric is within the smoothing of the term
        assert 0 <= p["train"]["flicker"] - p["train"]["flicker_smooth"] <= 1e-4
    written = json.loads((out / tp.JSON_NAME).read_text())
    assert written["knee"] == doc["knee"]
    assert (out / tp.FIGURE_NAME).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    params = json.loads((out / "params_knee_variance.json").read_text())
    k = doc["knee"]["variance"]["index"]
    assert params["effect"] == "taa" and params["config"]["box"] == "variance"
    assert np.isclose(params["params"]["alpha"], points[k]["alpha"])
    d = doc["defaults"]["variance"]
    assert d["alpha"] == 0.1 and d["gamma"] == 1.0 and d["train"]["mse"] > 0
    with pytest.raises(ValueError, match="--force"):
        tp.main(argv)
