"""ssfx.fit over datasets: streamed frames, early stopping, several starts,
checkpoints.

The toy effect of `test_fit` carries the solver logic (cheap); SSAO on the
committed AO frames checks that frames streamed from disk fit to the same
parameters as the same frames held in memory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import optax
import pytest

import ssfx.fit as F

from .test_fit import FIELDS, START, ToyParams, toy, toy_samples

REFERENCES = Path(__file__).parent / "references"
AO_FRAMES = [REFERENCES / "crease", REFERENCES / "mirror"]

# Validation frames from other parameters than the training frames: the
# validation loss falls, then rises as the fit approaches TRUE.
VAL = ToyParams(gain=1.35, scale=0.8, alpha=0.45)


class Interrupt(Exception):
    pass


def _stop_at(step, start=0):
    def callback(info):
        if info["start"] == start and info["step"] == step:
            raise Interrupt

    return callback


def _same(a: F.FitResult, b: F.FitResult, rtol=1e-5):
    for f in a.fields:
        assert a.values[f] == pytest.approx(b.values[f], rel=rtol), f


# -- streamed frames ----------------------------------------------------------


def test_a_stream_reads_the_samples_load_frames_holds():
    stream = F.stream_frames("ssao", AO_FRAMES)
    held = F.load_frames("ssao", AO_FRAMES)
    assert list(stream) == list(held) and len(stream) == 6  # 2 frames x 3 radii
    name = list(held)[4]
    np.testing.assert_array_equal(stream[name].target, held[name].target)
    np.testing.assert_array_equal(stream[name].weight, held[name].weight)


@pytest.mark.parametrize(
    "solver, options",
    [
        pytest.param("lm", {"max_steps": 3}, marks=pytest.mark.slow),
        ("adam", {"max_steps": 4, "batch_size": 2}),  # minibatches
        # full batch, summed in chunks
        pytest.param("adam", {"max_steps": 3, "chunk_size": 4}, marks=pytest.mark.slow),
    ],
    ids=["lm", "adam-minibatch", "adam-chunked"],
)
def test_streamed_frames_fit_to_the_in_memory_parameters(solver, options):
    fields = ("intensity", "radius_multiplier")
    common = dict(fields=fields, solver=solver, **options)
    held = F.fit("ssao", None, F.load_frames("ssao", AO_FRAMES), **common)
    streamed = F.fit("ssao", None, F.stream_frames("ssao", AO_FRAMES), **common)
    _same(held, streamed, rtol=1e-5)
    assert held.values != held.values0  # the fit moved
    np.testing.assert_allclose(held.train_loss, streamed.train_loss, rtol=1e-5)


def test_subsample_fits_on_a_seeded_subset_and_scores_every_frame():
    train = toy_samples(6)
    r = F.fit(toy, START, train, fields=FIELDS, subsample=3, max_steps=40)
    assert r.fitted_frames == 3 and len(r.train_loss) == 6
    assert r.effect_evaluations == 3 * r.evaluations
    again = F.fit(toy, START, train, fields=FIELDS, subsample=3, max_steps=40)
    assert again.values == r.values  # the same frames (seeded)
    with pytest.raises(ValueError, match="subsample is for the solvers"):
        F.fit(toy, START, train, fields=FIELDS, solver="adam", subsample=3)
    with pytest.raises(ValueError, match=r"subsample must be an int in \[1, 6\]"):
        F.fit(toy, START, train, fields=FIELDS, subsample=7)


# -- early stopping and starts --------------------------------------------------


def test_early_stopping_returns_the_best_validation_iterate():
    train, val = toy_samples(3), toy_samples(2, params=VAL, seed=1)
    free = F.fit(toy, START, train, heldout=val, fields=FIELDS, max_steps=40)
    curve = free.val_history[:, 2]
    assert curve.argmin() < len(curve) - 2  # the validation loss turns up
    r = F.fit(toy, START, train, heldout=val, fields=FIELDS, max_steps=40,
              patience=2)  # fmt: skip
    assert r.result == "early_stopped" and r.steps < free.steps
    best = r.val_history[:, 2].min()
    assert r.heldout_loss.mean() == pytest.approx(best, rel=1e-5)
    assert best == pytest.approx(curve.min(), rel=1e-6)  # the same path
    with pytest.raises(ValueError, match="patience .* needs heldout"):
        F.fit(toy, START, train, fields=FIELDS, patience=2)


def test_several_starts_keep_the_best_on_validation():
    train, val = toy_samples(3), toy_samples(2, params=VAL, seed=1)
    r = F.fit(toy, START, train, heldout=val, fields=FIELDS, max_steps=5,
              starts=3, seed=4)  # fmt: skip
    assert len(r.starts) == 3
    assert r.starts[0]["values0"] == pytest.approx(
        F.Domain.of(START, FIELDS).as_dict(START)
    )
    assert r.starts[1]["values0"] != r.starts[0]["values0"]
    vals = [s["val_loss"] for s in r.starts]
    assert r.best_start == int(np.argmin(vals))
    assert r.values == pytest.approx(r.starts[r.best_start]["values"])


# -- checkpoints ------------------------------------------------------------------


@pytest.mark.parametrize(
    "options",
    [
        {"solver": "lm", "max_steps": 12},
        {"solver": optax.adam(0.05), "max_steps": 12, "batch_size": 2},
        {"solver": "lm", "max_steps": 6, "starts": 2, "patience": 3},
    ],
    ids=["lm", "adam-minibatch", "lm-starts"],
)
def test_a_resumed_fit_ends_where_an_uninterrupted_fit_ends(tmp_path, options):
    train, val = toy_samples(4), toy_samples(2, params=VAL, seed=1)
    common = dict(fields=FIELDS, heldout=val, **options)
    whole = F.fit(toy, START, train, **common)
    ckpt = tmp_path / "fit.npz"
    start = 1 if options.get("starts", 1) > 1 else 0
    with pytest.raises(Interrupt):
        F.fit(toy, START, train, checkpoint=ckpt, callback=_stop_at(3, start),
              **common)  # fmt: skip
    assert ckpt.exists()
    with pytest.raises(FileExistsError, match="pass resume=True"):
        F.fit(toy, START, train, checkpoint=ckpt, **common)
    resumed = F.fit(toy, START, train, checkpoint=ckpt, resume=True, **common)
    assert resumed.values == whole.values  # bit for bit
    assert resumed.steps == whole.steps and resumed.evaluations == whole.evaluations
    np.testing.assert_array_equal(resumed.history[:, 1], whole.history[:, 1])
    np.testing.assert_array_equal(resumed.val_history, whole.val_history)
    # A finished checkpoint resumes to the same result without stepping.
    again = F.fit(toy, START, train, checkpoint=ckpt, resume=True, **common)
    assert again.values == whole.values


def test_a_checkpoint_of_another_fit_is_refused(tmp_path):
    ckpt = tmp_path / "fit.npz"
    F.fit(toy, START, toy_samples(3), fields=FIELDS, max_steps=2, checkpoint=ckpt)
    with pytest.raises(ValueError, match="belongs to another fit .*max_steps"):
        F.fit(toy, START, toy_samples(3), fields=FIELDS, max_steps=3,
              checkpoint=ckpt, resume=True)  # fmt: skip
    with pytest.raises(ValueError, match="grid search takes no"):
        F.fit(toy, START, toy_samples(3), fields=FIELDS, solver="grid",
              checkpoint=tmp_path / "g.npz")  # fmt: skip
