"""The shipped presets (`ssfx.presets`): loadable, provenance recorded, and
their recorded score recomputed from the committed check references (a
changed effect cannot leave a stale preset behind)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ssfx.fit as F
import ssfx.presets as P
from ssfx.tasks import get_task

ROOT = Path(__file__).resolve().parent.parent
AO = ("gtao", "hbao", "sao", "ssao")


def test_every_ao_effect_ships_a_preset():
    assert set(AO) <= set(P.available())


@pytest.mark.parametrize("task", AO)
def test_preset_records_its_provenance_and_its_check_score_recomputes(task):
    params, config = P.load(task)
    info = P.info(task)
    assert info["ssfx_version"] and info["command"].startswith("python -m")
    assert info["dataset"]["seed"] is not None and info["dataset"]["families"]
    assert info["samples"]["test"] > 0 and info["fit_seconds"] > 0
    assert config == get_task(task).config
    assert type(params).fitted().to_dict() == params.to_dict()
    check = info["check"]
    samples = F.load_frames(task, [ROOT / f for f in check["frames"]])
    assert sorted(samples) == check["samples"]
    for which, p in (("defaults", get_task(task).params()), ("fitted", params)):
        rows = F.evaluate(task, p, samples, metrics=("mse",))
        mse = float(np.mean([r["mse"] for r in rows.values()]))
        assert mse == pytest.approx(check[which]["mse"], rel=1e-4), which


def test_missing_presets_are_named():
    from ssfx.dof import DoFParams

    with pytest.raises(ValueError, match="'nope' ships no fitted preset; presets: "):
        P.path("nope")
    with pytest.raises(ValueError, match="DoFParams has no fitted preset"):
        DoFParams.fitted()
