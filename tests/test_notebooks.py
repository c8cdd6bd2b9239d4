"""The AO error-study notebook runs end to end, and its numbers hold together.

`experiments/ao_error_study.ipynb` is executed with nbclient (ipykernel's
`python3` kernel, started by jupyter_client with this interpreter) at 32x24,
16 AO rays, two radii and two scenes, in a temporary folder. Then the
`study.json` it writes is checked against what must hold whatever the
scenes: the cause fractions reproduce the reference AV, pixels whose whole
ball is on screen have no off-screen occluder, the split by cause adds up to
the pooled error, the information bounds relate as their definitions say, and
off-screen occluders, which no method can see, make every method too bright.

The executed notebook the docs publish (`docs/notebooks/ao_error_study/`,
written by `make notebook`) is checked without running anything: it is the
current notebook, executed, with its figures in `docs/figures/`.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from experiments import _study

ROOT = _study.ROOT
PUBLISHED = ROOT / "docs" / "notebooks" / "ao_error_study" / "index.ipynb"

RADII = [0.25, 1.0]
SCENES = ["crease", "thin"]
CAUSES = ("visible", "off_screen", "hidden", "thin")


def _finite(x, where="study.json"):
    if isinstance(x, dict):
        for k, v in x.items():
            _finite(v, f"{where}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            _finite(v, f"{where}[{i}]")
    elif isinstance(x, float):
        assert math.isfinite(x), where


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    pytest.importorskip("mitsuba")
    import data_gen

    variant = data_gen.choose_variant()
    if variant.startswith("scalar"):
        pytest.skip("the study needs a vectorised Mitsuba variant")
    out = tmp_path_factory.mktemp("ao_study")
    nb = _study.run_notebook(
        {
            "SIZE": [32, 24],
            "SPP": 1,
            "AO_SPP": 16,
            "RADII": RADII,
            "STUDY_RADIUS": 1.0,
            "SCENES": SCENES,
            "STEPS": 8,
            "OUT": str(out),
            "VARIANT": variant,
        }
    )
    return nb, out, json.loads((out / "study.json").read_text())


@pytest.mark.slow  # 10-40 s: in `make test-slow` (default-suite budget)
@pytest.mark.mitsuba
def test_notebook_runs_and_writes_its_outputs(study):
    nb, out, data = study
    assert data["settings"]["python"] == sys.executable  # the venv's kernel
    assert data["settings"]["radii"] == RADII and data["settings"]["scenes"] == SCENES
    for name in ("error_vs_radius", "causes", "error_by_cause", "error_maps"):
        assert (out / f"ao_study_{name}.png").stat().st_size > 5000, name
    table = (out / "table.md").read_text()
    assert table.count("| gtao |") == 2 and "height field" in table
    shown = [
        o["data"]["text/markdown"]
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if "text/markdown" in o.get("data", {})
    ]
    assert shown and shown[-1].strip() == table.strip()
    images = [
        o
        for c in nb.cells
        for o in c.get("outputs", [])
        if "image/png" in o.get("data", {})
    ]
    assert len(images) == 4  # the figures, shown in the executed notebook
    errors = [
        o for c in nb.cells for o in c.get("outputs", []) if o["output_type"] == "error"
    ]
    assert not errors
    _finite(data)
    n = len(SCENES) * len(RADII) * len(_study.METHODS)
    assert len(data["metrics"]) == n
    for m in data["metrics"]:
        assert m["n"] > 100 and 0 <= m["mse"] < 0.25 and abs(m["bias"]) <= 0.5
        assert m["bias"] ** 2 <= m["mse"] + 1e-12


@pytest.mark.mitsuba
def test_causes_reproduce_the_reference_and_respect_the_screen(study):
    _, _, data = study
    for scene, c in data["checks"].items():
        # The rays are the reference's: 1 - visible - off_screen - hidden = AV.
        assert c["max_av_identity_error"] <= 1e-6, scene
        assert c["fraction_min"] >= 0 and c["fraction_sum_max"] <= 1 + 1e-6, scene
        assert c["ball_on_screen_pixels"]["0.25"] > 50, scene
        assert c["max_off_screen_where_ball_on_screen"] == 0.0, scene
    for row in data["causes"]:
        assert all(0 <= row[c] <= 1 for c in CAUSES)
        assert sum(row[c] for c in CAUSES) <= 1 + 1e-6
    # Larger radii reach more occluders, and more of them off-screen.
    for scene in SCENES:
        small, large = (
            next(r for r in data["causes"] if r["scene"] == scene and r["radius"] == R)
            for R in RADII
        )
        assert large["visible"] + large["off_screen"] + large["hidden"] > (
            small["visible"] + small["off_screen"] + small["hidden"]
        )
        assert large["off_screen"] >= small["off_screen"]


@pytest.mark.mitsuba
def test_split_by_cause_adds_up_and_bounds_follow_their_definitions(study):
    _, _, data = study
    metrics = data["metrics"]
    for method in _study.METHODS:
        for radius in RADII:
            per_scene = [
                m for m in metrics if m["method"] == method and m["radius"] == radius
            ]
            total_n = sum(m["n"] for m in per_scene)
            pooled_sq = sum(m["n"] * m["mse"] for m in per_scene) / total_n
            pooled_bias = sum(m["n"] * m["bias"] for m in per_scene) / total_n
            split = [
                b
                for b in data["by_cause"]
                if b["method"] == method and b["radius"] == radius
            ]
            assert [b["class"] for b in split] == list(_study.CLASSES)
            assert sum(b["n"] for b in split) == total_n
            np.testing.assert_allclose(sum(b["share"] for b in split), 1.0)
            sq = sum(b["n"] * b["mse"] for b in split if b["n"]) / total_n
            bias = sum(b["n"] * b["bias"] for b in split if b["n"]) / total_n
            np.testing.assert_allclose(sq, pooled_sq, rtol=1e-9)
            np.testing.assert_allclose(bias, pooled_bias, rtol=1e-9, atol=1e-12)
            for r in data["correlation"]:
                assert r["r"] is None or -1 <= r["r"] <= 1
    n = {s: next(m["n"] for m in metrics if m["scene"] == s) for s in SCENES}
    for radius in RADII:
        bound = {b["bound"]: b for b in data["bounds"] if b["radius"] == radius}
        # 1 - visible >= AV: counting only visible occluders is never darker.
        assert bound["visible only"]["bias"] >= 0
        thin = sum(
            n[c["scene"]] * c["thin"] for c in data["causes"] if c["radius"] == radius
        ) / sum(n.values())
        np.testing.assert_allclose(
            bound["visible only"]["bias"] - bound["height field"]["bias"],
            thin,
            rtol=1e-5,
            atol=1e-6,
        )


@pytest.mark.mitsuba
def test_off_screen_occluders_make_every_method_too_bright(study):
    """Every `ssfx.ao` method drops off-screen samples (no evidence of
    occlusion), so where off-screen occluders dominate a pixel it reads too
    bright, and the more of them, the brighter. (Hidden occluders are not as
    clear-cut: a height field such as GTAO's horizons infers some of them.)"""
    _, _, data = study
    for method in _study.METHODS:
        r = next(
            x["r"]
            for x in data["correlation"]
            if x["method"] == method
            and x["radius"] == 1.0
            and x["cause"] == "off_screen"
        )
        assert r is not None and r > 0.05, (method, r)
        split = {
            b["class"]: b
            for b in data["by_cause"]
            if b["method"] == method and b["radius"] == 1.0
        }
        assert split["off_screen"]["n"] > 20
        assert split["off_screen"]["bias"] > split["clean"]["bias"] + 0.02, method
        assert split["off_screen"]["bias"] > 0, method


def _cells(nb):
    return [
        (c["cell_type"], "".join(c["source"]))
        for c in nb["cells"]
        if "injected-parameters" not in c.get("metadata", {}).get("tags", [])
    ]


def test_published_notebook_is_the_current_notebook_executed():
    """`make notebook` was run after the last change to the notebook: same
    cells, every code cell executed without error, the figures linked from
    docs/figures (not embedded), and nothing of the machine that ran it."""
    source = json.loads(_study.NOTEBOOK.read_text())
    text = PUBLISHED.read_text()
    published = json.loads(text)
    assert _cells(published) == _cells(source), "rerun `make notebook`"
    injected = [
        "".join(c["source"])
        for c in published["cells"]
        if "injected-parameters" in c.get("metadata", {}).get("tags", [])
    ]
    assert injected == ["# Injected parameters\nFIGURES = 'docs/figures'"]
    code = [c for c in published["cells"] if c["cell_type"] == "code"]
    assert all(c["execution_count"] for c in code)
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert not [o for o in outputs if o["output_type"] == "error"]
    assert not [o for o in outputs if "image/png" in o.get("data", {})]
    figures = [
        "".join(o["data"]["text/html"])  # a string, or its lines
        for o in outputs
        if "text/html" in o.get("data", {})
    ]
    names = [f.split('src="../../figures/')[1].split('"')[0] for f in figures]
    assert sorted(names) == sorted(
        f"ao_study_{n}.png"
        for n in ("error_vs_radius", "causes", "error_by_cause", "error_maps")
    )
    for name in names:  # the page and the notebook are in docs/notebooks/x/
        assert (PUBLISHED.parent / "../../figures" / name).resolve().is_file(), name
    assert any("text/markdown" in o.get("data", {}) for o in outputs)  # the table
    assert str(ROOT) not in text and "/tmp/" not in text and len(text) < 100_000
