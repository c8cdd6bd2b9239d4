"""`ssfx.fit`: fit an effect's parameters to references.

One entry point in the optimistix style: `fit(effect, params0, train, ...)`
returns a `FitResult` (fitted params, loss history, per-frame errors, solver
statistics, evaluation counts). The solver decides the method:

- an optimistix least-squares solver (`optx.LevenbergMarquardt`,
  `optx.GaussNewton`, ...) works on the residual images of MSE / relative MSE;
- an optimistix minimiser (`optx.BFGS`, ...) on the scalar loss (any loss,
  SSIM included);
- an optax `GradientTransformation` (`optax.adam(...)`) takes first-order
  steps, on minibatches of frames with `batch_size=`;
- `GridSearch` is the XeGTAO-style baseline (a per-parameter grid, narrowed
  over several passes).

Frames are batched with `vmap`; with several devices the batch axis is
sharded over them with `jax.sharding` (GSPMD partitions the computation; the
result equals one device's to rounding).

The effect's PRNG key is the same at every evaluation (common random numbers),
so the objective is a deterministic function of the parameters.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jax.sharding import AxisType, NamedSharding, PartitionSpec
from jaxtyping import PRNGKeyArray

from .._task import Sample, Task
from ._domain import Bounds, Domain
from ._losses import MSE, SSIM, RelMSE, get_loss
from ._stream import FrameStream, Source


class FitError(RuntimeError):
    """A fit failed: the solver diverged or produced non-finite parameters."""


@dataclasses.dataclass(frozen=True)
class GridSearch:
    """XeGTAO's tuning method as a solver: per-parameter grids, narrowing passes.

    Each pass visits the fitted fields in order; for each, `steps` values
    evenly spaced over its current search range are evaluated (the other
    fields at their best values so far), the best is kept, and the range is
    narrowed to `shrink` times its width around it. XeGTAO tuned its defaults
    with 10 steps x 6 passes against 512-spp ray-traced AO.

    **Arguments:**

    - `steps`: grid points per field and pass (>= 2).
    - `passes`: narrowing passes (>= 1).
    - `shrink`: range width factor per pass, in (0, 1).
    - `ranges`: initial search range per field; a field without one searches
      `[x0 / 4, 4 x0]` if positive, else `x0 +- max(|x0|, 1)`, intersected
      with its bounds.
    """

    steps: int = 10
    passes: int = 6
    shrink: float = 0.5
    ranges: Mapping[str, tuple[float, float]] | None = None

    def __post_init__(self):
        if not (isinstance(self.steps, int) and self.steps >= 2):
            raise ValueError(f"GridSearch steps must be an int >= 2, got {self.steps}")
        if not (isinstance(self.passes, int) and self.passes >= 1):
            raise ValueError(
                f"GridSearch passes must be an int >= 1, got {self.passes}"
            )
        if not 0.0 < float(self.shrink) < 1.0:
            raise ValueError(f"GridSearch shrink must be in (0, 1), got {self.shrink}")


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What `fit` returns.

    - `params`: the fitted `Params` (unfitted fields as in `params0`).
    - `params0`, `fields`: the start and the fitted field names.
    - `loss`, `loss0`: training loss at `params` and at `params0`.
    - `history`: `(m, 3)` array of `(objective evaluations so far, loss,
      seconds since the solve started)`, one row per evaluation of the
      objective over the training batch (for optax, per step on its
      minibatch). The first row's seconds are mostly compilation.
    - `evaluations`: objective evaluations (each runs the effect on every
      training frame, or on a minibatch); `effect_evaluations`: effect runs
      (frames), the cost measure the grid search is compared by.
    - `steps`: solver iterations; `seconds`: wall time of the solve
      (compilation included); `result`: the solver's outcome by name
      (`"successful"`, `"max_steps_reached"`, ...); `converged`.
    - `train_names`, `train_loss0`, `train_loss`: per-frame loss before and
      after; `heldout_*` the same on the held-out (validation) frames (empty
      without).
    - `val_history`: `(m, 3)` array of `(step, objective evaluations so far,
      validation loss)` of the winning start (empty without held-out frames).
    - `starts`: one dict per start (`values0`, `values`, `steps`, `result`,
      `train_loss`, `val_loss`, `best_step`); `best_start` is the winner's
      index. `fitted_frames`: frames the solver saw at once (`subsample`).
    - `result` is `"early_stopped"` when `patience` ran out.
    """

    params: Any
    params0: Any
    fields: tuple[str, ...]
    loss_name: str
    solver_name: str
    loss0: float
    loss: float
    history: np.ndarray
    evaluations: int
    effect_evaluations: int
    steps: int
    seconds: float
    result: str
    converged: bool
    train_names: tuple[str, ...]
    train_loss0: np.ndarray
    train_loss: np.ndarray
    heldout_names: tuple[str, ...] = ()
    heldout_loss0: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    heldout_loss: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    devices: int = 1
    val_history: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((0, 3))
    )
    starts: tuple[dict, ...] = ()
    best_start: int = 0
    fitted_frames: int = 0

    @property
    def values(self) -> dict[str, float]:
        """The fitted fields as Python floats."""
        return {f: float(np.asarray(getattr(self.params, f))) for f in self.fields}

    @property
    def values0(self) -> dict[str, float]:
        return {f: float(np.asarray(getattr(self.params0, f))) for f in self.fields}

    def best_history(self) -> np.ndarray:
        """`history` with its loss column replaced by the best loss so far."""
        h = np.array(self.history, dtype=np.float64)
        if len(h):
            h[:, 1] = np.minimum.accumulate(
                np.where(np.isfinite(h[:, 1]), h[:, 1], np.inf)
            )
        return h


# -- input handling ---------------------------------------------------------------


def _named(samples, what: str) -> tuple[tuple[str, ...], list[Sample]]:
    """`(names, samples)` from a sequence or a name -> Sample mapping."""
    if isinstance(samples, Sample):
        raise TypeError(
            f"{what} must be a sequence of Samples (or a name -> Sample mapping), "
            "got a single Sample"
        )
    if isinstance(samples, Mapping):
        names, items = tuple(str(k) for k in samples), list(samples.values())
    elif isinstance(samples, Sequence):
        items = list(samples)
        names = tuple(f"{what}[{i}]" for i in range(len(items)))
    else:
        raise TypeError(
            f"{what} must be a sequence of Samples or a name -> Sample mapping, "
            f"got {type(samples).__name__}"
        )
    if not items:
        raise ValueError(f"{what} holds no frames")
    for name, s in zip(names, items, strict=True):
        if not isinstance(s, Sample):
            raise TypeError(f"{what}: {name} is a {type(s).__name__}, not a Sample")
    return names, items


def _check_sample(name: str, s: Sample, first: Sample, first_name: str) -> None:
    target = np.asarray(s.target)
    weight = np.asarray(s.weight)
    if target.ndim not in (2, 3):
        raise ValueError(
            f"{name}: target must be (h, w) or (h, w, c), got shape {target.shape}"
        )
    if weight.shape != target.shape[:2]:
        raise ValueError(
            f"{name}: weight must have the target's (h, w) = {target.shape[:2]}, "
            f"got {weight.shape}"
        )
    if target.shape != np.shape(first.target):
        raise ValueError(
            f"{name}: target shape {target.shape} differs from {first_name}'s "
            f"{np.shape(first.target)}; every frame of a fit must have the same "
            "size (render them at one resolution)"
        )
    bad = ~np.isfinite(target) & (
        weight[..., None] > 0 if target.ndim == 3 else weight > 0
    )
    if bad.any():
        raise ValueError(
            f"{name}: the reference has {int(bad.sum())} non-finite (NaN/inf) "
            "values at weighted pixels"
        )
    if not np.all(np.isfinite(weight)) or np.any(weight < 0):
        raise ValueError(f"{name}: weight must be finite and >= 0")
    if not np.any(weight > 0):
        raise ValueError(f"{name}: weight is 0 everywhere (nothing to fit)")
    a = jax.tree.structure(s.inputs)
    b = jax.tree.structure(first.inputs)
    if a != b:
        raise ValueError(
            f"{name}: inputs have another structure than {first_name}'s ({a} vs {b})"
        )
    for la, lb in zip(
        jax.tree.leaves(s.inputs), jax.tree.leaves(first.inputs), strict=True
    ):
        if np.shape(la) != np.shape(lb):
            raise ValueError(
                f"{name}: an input of shape {np.shape(la)} differs from "
                f"{first_name}'s {np.shape(lb)}; every frame of a fit must have "
                "the same size"
            )


def stack_samples(samples, what: str = "train") -> tuple[tuple[str, ...], Sample]:
    """Validate samples and stack them along a new leading frame axis."""
    names, items = _named(samples, what)
    for name, s in zip(names, items, strict=True):
        _check_sample(name, s, items[0], names[0])
    stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *items)
    return names, stacked


def _pad(batch: Sample, multiple: int) -> Sample:
    """Pad the frame axis to a multiple with weight-0 copies of frame 0."""
    n = batch.weight.shape[0]
    extra = (-n) % multiple
    if extra == 0:
        return batch

    def pad(x):
        return jnp.concatenate([x, jnp.repeat(x[:1], extra, axis=0)])

    padded = jax.tree.map(pad, batch)
    weight = padded.weight.at[n:].set(0.0)
    return padded._replace(weight=weight)


def _shard(batch: Sample, devices) -> tuple[Sample, Any]:
    """Put the frame axis of `batch` across `devices` (replicated if one)."""
    if devices is None:
        devices = jax.devices()
    devices = list(devices)
    if len(devices) <= 1:
        return batch, None
    batch = _pad(batch, len(devices))
    mesh = jax.make_mesh(
        (len(devices),), ("frames",), axis_types=(AxisType.Auto,), devices=devices
    )
    sharding = NamedSharding(mesh, PartitionSpec("frames"))
    return jax.device_put(batch, sharding), NamedSharding(mesh, PartitionSpec())


def _resolve_effect(effect, params0, fields):
    if isinstance(effect, str | Task):
        from ..tasks import get_task  # the task table (fit names no effect)

        task = get_task(effect)
        apply = task.apply
        params0 = task.params() if params0 is None else params0
        fields = task.fit_fields if fields is None else fields
        name = task.name
    elif callable(effect):
        apply = effect
        name = getattr(effect, "__name__", "effect")
        if params0 is None:
            raise ValueError("params0 is required when effect is a function")
        if fields is None:
            raise ValueError("fields is required when effect is a function")
    else:
        raise TypeError(
            f"effect must be a Task, a task name or a function "
            f"(params, inputs, key) -> prediction, got {type(effect).__name__}"
        )
    if not isinstance(params0, eqx.Module):
        raise TypeError(
            f"params0 must be the effect's Params module, got {type(params0).__name__}"
        )
    return apply, params0, fields, name


def _solver_name(solver) -> str:
    if isinstance(solver, GridSearch):
        return f"grid search ({solver.steps} steps x {solver.passes} passes)"
    if isinstance(solver, optax.GradientTransformation):
        return "optax"
    return type(solver).__name__


SOLVERS: dict[str, Callable[[float, float], Any]] = {
    "lm": lambda rtol, atol: optx.LevenbergMarquardt(rtol=rtol, atol=atol),
    "gn": lambda rtol, atol: optx.GaussNewton(rtol=rtol, atol=atol),
    "bfgs": lambda rtol, atol: optx.BFGS(rtol=rtol, atol=atol),
    "adam": lambda rtol, atol: optax.adam(0.05),
    "grid": lambda rtol, atol: GridSearch(),
}
"""Solvers by the names `ssfx fit --solver` takes."""


def get_solver(solver, *, rtol: float = 1e-5, atol: float = 1e-8):
    """A solver object from its name (`SOLVERS`) or as given."""
    if isinstance(solver, str):
        if solver not in SOLVERS:
            raise ValueError(
                f"solver must be one of {', '.join(SOLVERS)} or a solver object, "
                f"got {solver!r}"
            )
        return SOLVERS[solver](rtol, atol)
    ok = (
        optx.AbstractLeastSquaresSolver,
        optx.AbstractMinimiser,
        optax.GradientTransformation,
        GridSearch,
    )
    if not isinstance(solver, ok):
        raise TypeError(
            "solver must be an optimistix least-squares solver or minimiser, an "
            f"optax GradientTransformation or a GridSearch, got {type(solver).__name__}"
        )
    return solver


# -- the objective ----------------------------------------------------------------


class _Recorder:
    """Host-side log of objective values, fed by `jax.debug.callback`."""

    def __init__(self, progress: bool, label: str):
        self.values: list[float] = []
        self.times: list[float] = []
        self.start = time.perf_counter()
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(desc=label, unit=" evals", leave=False)

    def __call__(self, value) -> None:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
        now = time.perf_counter() - self.start
        for x in v:
            self.values.append(float(x))
            self.times.append(now)
            if self.bar is not None:
                self.bar.update(1)
                self.bar.set_postfix(loss=f"{float(x):.4g}", refresh=False)

    def restore(self, values, times) -> None:
        """Continue a resumed fit's log (its times continue from the last)."""
        self.values = [float(v) for v in np.asarray(values)]
        self.times = [float(t) for t in np.asarray(times)]
        if self.times:
            self.start = time.perf_counter() - self.times[-1]

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _predict(apply, params, inputs, key):
    return jax.vmap(apply, in_axes=(None, 0, None))(params, inputs, key)


def _source(samples, what: str) -> Source:
    """A `Source` of training/validation frames: streamed for a `FrameStream`,
    stacked in memory otherwise (both checked the same way)."""
    if isinstance(samples, FrameStream):
        return Source(tuple(samples), stream=samples)
    names, stacked = stack_samples(samples, what)
    return Source(names, stacked=stacked)


def _put(batch: Sample, devices) -> Sample:
    """A batch on the device(s): sharded over the frame axis when several."""
    sharded, replicated = _shard(jax.tree.map(jnp.asarray, batch), devices)
    return sharded


@dataclasses.dataclass
class _Run:
    """One start's solve, as the step loop and its checkpoint see it."""

    z: Any
    leaves: list  # the solver state's arrays
    step: int = 0
    done: bool = False
    result: str = "max_steps_reached"
    best_val: float = math.inf
    best_z: Any = None
    best_step: int = 0
    bad: int = 0  # validation evaluations without improvement
    val_history: list = dataclasses.field(default_factory=list)
    scale: float = 1.0


class _Checkpoint:
    """A fit's progress in one `.npz` file, written atomically after each step.

    It holds the fingerprint of the fit (effect, fields, solver, loss, frames,
    start values, every option that changes the iterates), the finished
    starts, and the running start's iterate, solver state, validation state
    and loss history. `resume` continues a fit whose fingerprint matches;
    any other existing file is refused (nothing is overwritten unasked).
    """

    def __init__(self, path, fingerprint: dict, resume: bool):
        self.path = Path(path)
        self.fingerprint = json.dumps(fingerprint, sort_keys=True)
        self.saved: dict | None = None
        if self.path.exists():
            if not resume:
                raise FileExistsError(
                    f"checkpoint {self.path} exists: pass resume=True (ssfx fit "
                    "--resume) to continue that fit, or remove it"
                )
            with np.load(self.path, allow_pickle=False) as f:
                saved = {k: f[k] for k in f.files}
            meta = json.loads(str(saved.pop("meta")))
            if meta["fingerprint"] != self.fingerprint:
                old, new = json.loads(meta["fingerprint"]), json.loads(self.fingerprint)
                diff = sorted(k for k in new if old.get(k) != new.get(k))
                raise ValueError(
                    f"checkpoint {self.path} belongs to another fit (it differs "
                    f"in {', '.join(diff)}): remove it or fit as it was started"
                )
            self.saved = {"meta": meta, **saved}
        else:
            from .._files import check_target

            check_target(self.path, overwrite=False)

    def save(self, finished: list[dict], run: _Run | None, recorder: _Recorder) -> None:
        """Write the progress: the finished starts and the running one (None
        between starts)."""
        from .._files import atomic_write

        arrays = {
            "values": np.asarray(recorder.values, np.float64),
            "times": np.asarray(recorder.times, np.float64),
        }
        meta = {"fingerprint": self.fingerprint, "finished": finished, "run": None}
        if run is not None:
            meta["run"] = {
                "step": run.step,
                "done": run.done,
                "result": run.result,
                "best_val": run.best_val,
                "best_step": run.best_step,
                "bad": run.bad,
                "val_history": run.val_history,
                "scale": run.scale,
                "leaves": len(run.leaves),
                "has_best": run.best_z is not None,
            }
            arrays["z"] = np.asarray(run.z)
            arrays["best_z"] = np.asarray(run.z if run.best_z is None else run.best_z)
            for i, leaf in enumerate(run.leaves):
                arrays[f"s{i}"] = np.asarray(leaf)
        arrays["meta"] = np.asarray(json.dumps(meta))
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write(self.path, buf.getvalue(), overwrite=True)

    def restore(self, recorder: _Recorder) -> tuple[list[dict], _Run | None]:
        """The finished starts and the running start (None: none saved)."""
        if self.saved is None:
            return [], None
        meta, saved = self.saved["meta"], self.saved
        recorder.restore(saved["values"], saved["times"])
        r = meta["run"]
        if r is None:
            return list(meta["finished"]), None
        run = _Run(
            z=jnp.asarray(saved["z"]),
            leaves=[jnp.asarray(saved[f"s{i}"]) for i in range(r["leaves"])],
            step=r["step"],
            done=r["done"],
            result=r["result"],
            best_val=r["best_val"],
            best_z=jnp.asarray(saved["best_z"]) if r["has_best"] else None,
            best_step=r["best_step"],
            bad=r["bad"],
            val_history=[list(v) for v in r["val_history"]],
            scale=r["scale"],
        )
        return list(meta["finished"]), run


def _start_points(z0, starts: int, spread: float, seed: int) -> list:
    """`z0` and `starts - 1` points around it in the unconstrained space (a
    normal of scale `spread`: positive fields vary by factors e^(+-spread))."""
    points = [z0]
    key = jax.random.key(seed)
    for k in range(1, starts):
        noise = jax.random.normal(jax.random.fold_in(key, k), z0.shape, z0.dtype)
        points.append(z0 + spread * noise)
    return points


def fit(
    effect: Task | str | Callable,
    params0: eqx.Module | None = None,
    train: Sequence[Sample] | Mapping[str, Sample] = (),
    *,
    fields: Sequence[str] | str | None = None,
    loss: str | MSE | RelMSE | SSIM = "mse",
    solver: Any = "lm",
    heldout: Sequence[Sample] | Mapping[str, Sample] | None = None,
    key: PRNGKeyArray | None = None,
    max_steps: int = 50,
    bounds: Mapping[str, Bounds] | None = None,
    batch_size: int | None = None,
    subsample: int | None = None,
    patience: int | None = None,
    val_every: int = 1,
    starts: int = 1,
    start_spread: float = 0.5,
    seed: int = 0,
    chunk_size: int = 16,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    callback: Callable[[dict], Any] | None = None,
    devices: Sequence[jax.Device] | None = None,
    rtol: float = 1e-5,
    atol: float = 1e-8,
    damping0: float = 1e-2,
    progress: bool = False,
    throw: bool = True,
) -> FitResult:
    """Fit `fields` of `params0` so that `effect` matches the `train` references.

    **Arguments:**

    - `effect`: a `Task` (or its name in `ssfx.tasks.TASKS`), or a function
      `(params, inputs, key) -> prediction` (unbatched, jittable).
    - `params0`: the start (default: the task's defaults). Fields not fitted
      keep its values.
    - `train`: the frames, `Sample`s (a sequence, or a name -> Sample mapping
      whose names appear in the result; a `FrameStream` is read from disk as
      needed instead of held in memory). All of one size.
    - `fields`: the `Params` fields to fit (default: the task's `fit_fields`).
    - `loss`: `"mse"`, `"relmse"`, `"ssim"` or a loss object (`MSE`,
      `RelMSE(eps)`, `SSIM(tonemap)`); SSIM needs a minimiser or optax.
    - `solver`: `"lm"` (Levenberg-Marquardt, the default), `"gn"`, `"bfgs"`,
      `"adam"`, `"grid"`, or a solver object (see the module docstring).
    - `heldout`: the validation frames (never fitted to; a `FrameStream` is
      streamed): their loss is tracked after every `val_every` steps, stops
      the fit with `patience`, and picks the best of several `starts`.
    - `key`: the effect's PRNG key, fixed for the whole fit (default
      `jax.random.key(0)`).
    - `max_steps`: solver iterations (optax: steps) per start.
    - `bounds`: per-field `(lo, hi)` overriding the intervals the `Params`
      fields declare.
    - `batch_size`: frames per optax step, a fresh random minibatch each step
      (default: all frames; a streamed full batch is summed `chunk_size`
      frames at a time).
    - `subsample`: the least-squares solvers, minimisers and the grid search
      need every frame's residuals at once: fit on this many training frames
      drawn at random (`seed`) instead of all of them. The reported training
      losses are over every training frame.
    - `patience`: early stopping: stop when the validation loss has not
      improved for `patience` validation evaluations, and return the
      parameters of the best validation loss (needs `heldout`).
    - `val_every`: steps between validation evaluations.
    - `starts`: independent fits from `params0` and `starts - 1` random points
      around it (normal of scale `start_spread` in the unconstrained
      coordinates, seeded by `seed`); the best on the validation loss wins (on
      the training loss without `heldout`).
    - `chunk_size`: frames per evaluation when scoring losses (and per
      gradient evaluation of a streamed full batch).
    - `checkpoint`: a `.npz` file the fit's progress is written to (atomically)
      after every step; with `resume=True` an interrupted fit continues from
      it and ends where an uninterrupted one ends. An existing checkpoint is
      never overwritten without `resume`. Not for the grid search.
    - `callback`: called after every step with a dict (`start`, `step`,
      `values`, `val_loss`); what it raises stops the fit (the checkpoint is
      already written).
    - `devices`: devices to shard the frames over (default `jax.devices()`).
    - `rtol`, `atol`: convergence tolerances of named optimistix solvers.
    - `damping0`: initial Levenberg-Marquardt damping relative to the largest
      diagonal entry of `J^T J` (Nielsen's tau): the residuals are scaled so
      that optimistix's unit initial damping means this (see
      `_residual_scale`). Least-squares solvers only.
    - `progress`: show a progress bar of objective evaluations.
    - `throw`: raise `FitError` when the solver fails (reaching `max_steps`
      or stopping early is not a failure: see `FitResult.converged`) or the
      fitted values are not finite.

    **Returns:** a `FitResult`.

    Every input error (unknown field, frames of different sizes, a
    non-finite reference, a start outside the bounds, a foreign checkpoint)
    raises before any optimisation starts.
    """
    apply, params0, fields, effect_name = _resolve_effect(effect, params0, fields)
    domain = Domain.of(params0, fields, bounds)
    loss = get_loss(loss)
    solver = get_solver(solver, rtol=rtol, atol=atol)
    grid = isinstance(solver, GridSearch)
    first_order = isinstance(solver, optax.GradientTransformation)
    least_squares = isinstance(solver, optx.AbstractLeastSquaresSolver)
    for name, value, low in (
        ("max_steps", max_steps, 1),
        ("val_every", val_every, 1),
        ("starts", starts, 1),
        ("chunk_size", chunk_size, 1),
    ):
        if not (isinstance(value, int) and value >= low):
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    if least_squares and not loss.least_squares:
        raise ValueError(
            f"loss {loss.name!r} is not a sum of squares: use a minimiser "
            "(solver='bfgs'), optax or the grid search"
        )
    train_src = _source(train, "train")
    n_train = train_src.n
    val_src = (
        _source(heldout, "heldout") if heldout is not None and len(heldout) else None
    )
    if batch_size is not None:
        if not first_order:
            raise ValueError("batch_size is for optax solvers only")
        if not (isinstance(batch_size, int) and 1 <= batch_size <= n_train):
            raise ValueError(
                f"batch_size must be an int in [1, {n_train}] (the training "
                f"frames), got {batch_size!r}"
            )
    if subsample is not None:
        if first_order:
            raise ValueError(
                "subsample is for the solvers that need every frame "
                "at once; optax takes minibatches: use batch_size"
            )
        if not (isinstance(subsample, int) and 1 <= subsample <= n_train):
            raise ValueError(
                f"subsample must be an int in [1, {n_train}] (the training "
                f"frames), got {subsample!r}"
            )
    if patience is not None:
        if not (isinstance(patience, int) and patience >= 1):
            raise ValueError(f"patience must be an int >= 1, got {patience!r}")
        if val_src is None:
            raise ValueError("patience (early stopping) needs heldout frames")
    if grid and (starts > 1 or patience is not None or checkpoint is not None):
        raise ValueError(
            "the grid search takes no starts, patience or checkpoint (it "
            "searches its ranges exhaustively)"
        )
    if not (math.isfinite(start_spread) and start_spread > 0):
        raise ValueError(f"start_spread must be > 0, got {start_spread!r}")
    key = jax.random.key(0) if key is None else key
    z0 = domain.to_z(params0)

    # Trace once on the first frame, so effect errors surface before the solve.
    first = jax.tree.map(lambda x: x[0], train_src.take([0]))
    pred_shape = jax.eval_shape(apply, params0, first.inputs, key).shape
    if pred_shape != np.shape(first.target):
        raise ValueError(
            f"the effect returns shape {pred_shape} but the references have "
            f"{np.shape(first.target)}"
        )

    # The batch of the solvers that see every frame at once.
    fitted_idx = np.arange(n_train)
    if subsample is not None and subsample < n_train:
        pick = jax.random.choice(
            jax.random.key(seed), n_train, (subsample,), replace=False
        )
        fitted_idx = np.sort(np.asarray(pick))

    recorder = _Recorder(progress, f"fit {effect_name}")

    def record(value):
        jax.debug.callback(recorder, value)

    def residuals(z, data: Sample, scale=1.0):
        params = domain.to_params(z, params0)
        pred = _predict(apply, params, data.inputs, key)
        r = loss.residuals(pred, data.target, data.weight)
        record(jnp.sum(r**2))
        return r * scale

    def objective(z, data: Sample):
        params = domain.to_params(z, params0)
        pred = _predict(apply, params, data.inputs, key)
        value = loss(pred, data.target, data.weight)
        record(value)
        return value

    def chunk_num(z, data: Sample):
        """`(sum num, sum den)` of the loss over `data` (not recorded)."""
        params = domain.to_params(z, params0)
        pred = _predict(apply, params, data.inputs, key)
        num, den = loss.parts(pred, data.target, data.weight)
        return jnp.sum(num), jnp.sum(den)

    @eqx.filter_jit
    def parts(params, data: Sample):
        pred = _predict(apply, params, data.inputs, key)
        return loss.parts(pred, data.target, data.weight)

    def frame_parts(params, src: Source):
        nums, dens = [], []
        # Chunked in memory too: scoring all frames in one batch would hold
        # every frame's intermediates at once.
        for data in src.chunks(chunk_size):
            num, den = parts(params, _put(data, devices))
            nums.append(np.asarray(num, np.float64)[: len(data.weight)])
            dens.append(np.asarray(den, np.float64)[: len(data.weight)])
        return np.concatenate(nums), np.concatenate(dens)

    def source_loss(params, src: Source) -> float:
        num, den = frame_parts(params, src)
        return float(loss.from_parts(num.sum(), den.sum()))

    # Per-frame training parts by the unconstrained point they were scored
    # at: the winner's end-of-start score is reused by the result's (a
    # streamed training set is then read once less).
    train_parts: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def train_parts_at(z):
        k = np.asarray(z).tobytes()
        if k not in train_parts:
            train_parts[k] = frame_parts(domain.to_params(z, params0), train_src)
        return train_parts[k]

    def train_parts_loss(z) -> float:
        num, den = train_parts_at(z)
        return float(loss.from_parts(num.sum(), den.sum()))

    def val_loss(z) -> float:
        return source_loss(domain.to_params(z, params0), val_src)

    fingerprint = {
        "effect": effect_name,
        "fields": list(domain.fields),
        "z0": np.asarray(z0, np.float64).tolist(),
        "fixed": {k: np.asarray(v).tolist() for k, v in _fixed(params0, domain)},
        "loss": repr(loss),
        "solver": _solver_name(solver),
        "tolerances": [getattr(solver, "rtol", None), getattr(solver, "atol", None)],
        "max_steps": max_steps,
        "batch_size": batch_size,
        "subsample": subsample,
        "patience": patience,
        "val_every": val_every,
        "starts": starts,
        "start_spread": start_spread,
        "seed": seed,
        "damping0": damping0,
        "train": list(train_src.names),
        "heldout": [] if val_src is None else list(val_src.names),
        "key": np.asarray(jax.random.key_data(key)).tolist(),
    }
    ckpt = _Checkpoint(checkpoint, fingerprint, resume) if checkpoint else None

    start_time = time.perf_counter()
    per_eval_frames = (batch_size or n_train) if first_order else len(fitted_idx)
    finished, resumed = ckpt.restore(recorder) if ckpt else ([], None)
    try:
        if grid:
            batch = _put(train_src.take(fitted_idx), devices)
            z = _grid_solve(objective, solver, domain, params0, z0, batch)
            steps = solver.passes * len(domain.fields)
            finished = [_start_summary(z, steps, "successful", math.inf, 0, [])]
        else:
            points = _start_points(z0, starts, start_spread, seed)
            fixed_batch = None
            if not first_order:
                fixed_batch = _put(train_src.take(fitted_idx), devices)
            for k in range(len(finished), starts):
                run, resumed = resumed, None
                summary = _solve_start(
                    k,
                    points[k],
                    run,
                    solver=solver,
                    least_squares=least_squares,
                    first_order=first_order,
                    residuals=residuals,
                    objective=objective,
                    fixed_batch=fixed_batch,
                    train_src=train_src,
                    devices=devices,
                    chunk_num=chunk_num,
                    train_loss=lambda z: train_parts_loss(z),
                    domain=domain,
                    params0=params0,
                    loss=loss,
                    batch_size=batch_size,
                    chunk_size=chunk_size,
                    max_steps=max_steps,
                    key=key,
                    damping0=damping0,
                    val_loss=val_loss if val_src is not None else None,
                    patience=patience,
                    val_every=val_every,
                    recorder=recorder,
                    ckpt=ckpt,
                    finished=finished,
                    callback=callback,
                )
                finished.append(summary)
                if ckpt is not None:
                    ckpt.save(finished, None, recorder)
    finally:
        recorder.close()
    seconds = time.perf_counter() - start_time

    # The winner: best validation loss, else best training loss of the start.
    def rank(s):
        v = s["val_loss"] if val_src is not None else s["train_loss"]
        return v if math.isfinite(v) else math.inf

    best = min(range(len(finished)), key=lambda i: rank(finished[i]))
    win = finished[best]
    z = jnp.asarray(np.asarray(win["z"]), z0.dtype)
    steps, result = int(win["steps"]), str(win["result"])
    params = domain.to_params(z, params0)
    finite = all(np.isfinite(v) for v in domain.as_dict(params).values())
    ok = ("successful", "max_steps_reached", "early_stopped")
    failed = result not in ok or not finite
    if failed and throw:
        raise FitError(
            f"fitting {effect_name} with {_solver_name(solver)} failed: "
            f"{result if finite else 'non-finite parameters'} "
            f"(values {domain.as_dict(params)})"
        )
    evaluations = len(recorder.values)
    history = (
        np.column_stack(
            [
                np.arange(1, evaluations + 1),
                np.asarray(recorder.values, np.float64),
                np.asarray(recorder.times, np.float64),
            ]
        )
        if evaluations
        else np.zeros((0, 3))
    )

    def scores(p, src, z_at=None):
        num, den = frame_parts(p, src) if z_at is None else train_parts_at(z_at)
        per = np.asarray(loss.from_parts(num, den), np.float64)
        return float(loss.from_parts(num.sum(), den.sum())), per

    total0, train_loss0 = scores(params0, train_src)
    total1, train_loss1 = scores(params, train_src, z_at=z)
    if val_src is not None:
        held0 = scores(params0, val_src)[1]
        held1 = scores(params, val_src)[1]
    else:
        held0 = held1 = np.zeros(0)
    return FitResult(
        params=params,
        params0=params0,
        fields=domain.fields,
        loss_name=loss.name,
        solver_name=_solver_name(solver),
        loss0=total0,
        loss=total1,
        history=history,
        evaluations=evaluations,
        effect_evaluations=evaluations * per_eval_frames,
        steps=steps,
        seconds=seconds,
        result=result,
        converged=result == "successful" and finite,
        train_names=train_src.names,
        train_loss0=train_loss0,
        train_loss=train_loss1,
        heldout_names=() if val_src is None else val_src.names,
        heldout_loss0=held0,
        heldout_loss=held1,
        devices=_device_count(devices),
        val_history=np.asarray(win["val_history"], np.float64).reshape(-1, 3),
        starts=tuple(
            {
                "values0": _values(domain, points_k, params0),
                **{k: v for k, v in s.items() if k not in ("z", "val_history")},
                "values": _values(
                    domain, jnp.asarray(np.asarray(s["z"]), z0.dtype), params0
                ),
            }
            for s, points_k in zip(
                finished,
                [z0] if grid else _start_points(z0, starts, start_spread, seed),
                strict=True,
            )
        ),
        best_start=best,
        fitted_frames=len(fitted_idx),
    )


def _device_count(devices) -> int:
    devices = jax.devices() if devices is None else list(devices)
    return max(1, len(devices))


def _fixed(params0, domain: Domain):
    """The values of the fields that are not fitted (part of a fit's identity)."""
    from ._domain import param_fields

    for f in param_fields(params0):
        if f not in domain.fields:
            yield f, getattr(params0, f)


def _values(domain: Domain, z, params0) -> dict[str, float]:
    return domain.as_dict(domain.to_params(z, params0))


def _start_summary(z, steps, result, val, best_step, val_history, train=math.inf):
    return {
        "z": np.asarray(z, np.float64).tolist(),
        "steps": int(steps),
        "result": result,
        "val_loss": float(val),
        "train_loss": float(train),
        "best_step": int(best_step),
        "val_history": val_history,
    }


def _solve_start(
    k,
    z_start,
    run,
    *,
    solver,
    least_squares,
    first_order,
    residuals,
    objective,
    fixed_batch,
    train_src,
    devices,
    chunk_num,
    train_loss,
    domain,
    params0,
    loss,
    batch_size,
    chunk_size,
    max_steps,
    key,
    damping0,
    val_loss,
    patience,
    val_every,
    recorder,
    ckpt,
    finished,
    callback,
) -> dict:
    """One start: the step loop with validation, early stopping, checkpoints."""
    if first_order:
        stepper = _OptaxStepper(
            solver,
            objective,
            chunk_num,
            loss,
            train_src,
            devices,
            batch_size,
            chunk_size,
            key,
            recorder,
        )
    else:
        if run is not None:
            scale = run.scale
        elif least_squares:
            scale = _residual_scale(residuals, z_start, fixed_batch, damping0)
        else:
            scale = 1.0
        if least_squares:
            fn = lambda z, data: (residuals(z, data, scale), None)  # noqa: E731
        else:
            fn = lambda z, data: (objective(z, data), None)  # noqa: E731
        stepper = _OptimistixStepper(solver, fn, z_start, fixed_batch)
    if run is None:
        run = _Run(z=z_start, leaves=stepper.init(z_start))
        if least_squares:
            run.scale = scale
    while not run.done and run.step < max_steps:
        run.z, run.leaves, run.done, result = stepper.step(run.step, run.z, run.leaves)
        run.step += 1
        if result != "successful":
            run.done, run.result = True, result
        elif run.done:
            run.result = "successful"
        val = None
        if val_loss is not None and (
            run.step % val_every == 0 or run.done or run.step == max_steps
        ):
            val = val_loss(run.z)
            run.val_history.append([run.step, len(recorder.values), val])
            if val < run.best_val:
                run.best_val, run.best_z, run.best_step, run.bad = (
                    val,
                    run.z,
                    run.step,
                    0,
                )
            else:
                run.bad += 1
                if patience is not None and run.bad >= patience and not run.done:
                    run.done, run.result = True, "early_stopped"
        if ckpt is not None:
            ckpt.save(finished, run, recorder)
        if callback is not None:
            callback(
                {
                    "start": k,
                    "step": run.step,
                    "values": _values(domain, run.z, params0),
                    "val_loss": val,
                }
            )
    if run.step >= max_steps and not run.done:
        run.result = "max_steps_reached"
    z = run.z
    if patience is not None and run.best_z is not None:
        z = run.best_z  # early stopping returns the best validation iterate
    val = math.inf
    if val_loss is not None:
        val = run.best_val if patience is not None else val_loss(z)
    return _start_summary(
        z,
        run.step,
        run.result,
        val,
        run.best_step,
        run.val_history,
        train=train_loss(z),
    )


class _OptimistixStepper:
    """optimistix's solver driven one step at a time (its own init, step and
    terminate, as `optx.least_squares`/`optx.minimise` run them in their
    loop), so that a fit can validate, stop and checkpoint between steps.

    Only the state's arrays cross the jit boundary: the static part (the
    linearised function's jaxpr) is rebuilt from `init` inside each trace, as
    optimistix's own loop keeps it, so each function compiles once.
    """

    def __init__(self, solver, fn, z0, batch):
        self.solver, self.fn, self.batch = solver, fn, batch
        f_struct, aux_struct = jax.eval_shape(fn, z0, batch)
        self.structs = (f_struct, aux_struct)
        options, tags = {}, frozenset()

        def template(z, data):
            return solver.init(fn, z, data, options, f_struct, aux_struct, tags)

        def split(state):
            dynamic = eqx.filter(state, eqx.is_array)
            static = eqx.filter(state, eqx.is_array, inverse=True)
            return dynamic, static

        @eqx.filter_jit
        def init(z, data):
            return jax.tree.leaves(split(template(z, data))[0])

        @eqx.filter_jit
        def step(z, leaves, data):
            dynamic, static = split(template(z, data))
            dynamic = jax.tree.unflatten(jax.tree.structure(dynamic), leaves)
            state = eqx.combine(dynamic, static)
            new_z, state, _ = solver.step(fn, z, data, options, state, tags)
            done, result = solver.terminate(fn, z, data, options, state, tags)
            result = optx.RESULTS.where(
                jnp.all(jnp.isfinite(z)), result, optx.RESULTS.nonfinite
            )
            return new_z, jax.tree.leaves(split(state)[0]), done, result

        @eqx.filter_jit
        def value(z, data):
            return fn(z, data)[0]

        self._init, self._step, self._value = init, step, value

    def init(self, z):
        return self._init(z, self.batch)

    def step(self, i, z, leaves):
        z, leaves, done, result = self._step(z, leaves, self.batch)
        return z, leaves, bool(done), _result_name(result)


class _OptaxStepper:
    """First-order steps: a fresh random minibatch of frames per step (the
    same frames whether they are in memory or streamed), or the full batch
    (summed chunk by chunk when streamed)."""

    def __init__(
        self,
        opt,
        objective,
        chunk_num,
        loss,
        src,
        devices,
        batch_size,
        chunk_size,
        key,
        recorder,
    ):
        self.opt, self.loss, self.src, self.devices = opt, loss, src, devices
        self.batch_size, self.chunk_size = batch_size, chunk_size
        self.recorder = recorder
        self.batch_key = jax.random.fold_in(key, 0x5F17)
        self.treedef = None
        self._grad = eqx.filter_jit(jax.value_and_grad(objective))
        self._chunk_grad = eqx.filter_jit(jax.value_and_grad(chunk_num, has_aux=True))

        @eqx.filter_jit
        def update(z, state, g):
            updates, state = opt.update(g, state, z)
            return optax.apply_updates(z, updates), state

        self._update = update

    def init(self, z):
        leaves, self.treedef = jax.tree.flatten(self.opt.init(z))
        return leaves

    def step(self, i, z, leaves):
        n, bs = self.src.n, self.batch_size
        if bs is not None and bs < n:
            idx = jax.random.choice(
                jax.random.fold_in(self.batch_key, i), n, (bs,), replace=False
            )
            _, g = self._grad(z, _put(self.src.take(np.asarray(idx)), self.devices))
        elif not self.src.streamed:
            _, g = self._grad(z, _put(self.src.stacked, self.devices))
        else:
            g = self._chunked_grad(z)
        if self.treedef is None:
            self.treedef = jax.tree.structure(self.opt.init(z))
        state = jax.tree.unflatten(self.treedef, leaves)
        z, state = self._update(z, state, g)
        return z, jax.tree.leaves(state), False, "successful"

    def _chunked_grad(self, z):
        """The full-batch gradient of a streamed source, chunk by chunk: the
        loss is `from_parts(sum num, sum den)` and `den` does not depend on
        the parameters, so it is `dL/dnum` times the sum of the chunks'
        `d num / dz`."""
        num = den = 0.0
        grad = jnp.zeros_like(z)
        for data in self.src.chunks(self.chunk_size):
            (n, d), g = self._chunk_grad(z, _put(data, self.devices))
            num, den, grad = num + float(n), den + float(d), grad + g
        self.recorder(self.loss.from_parts(num, den))
        scale = jax.grad(lambda x: self.loss.from_parts(x, den))(jnp.float32(num))
        return grad * scale


def _residual_scale(residuals, z0, batch, damping0: float):
    """Residual scale that sets Levenberg-Marquardt's initial damping.

    optimistix's LM damps with `lambda = 1 / step_size`, `step_size = 1` at
    the start, and its classical trust region grows the step only when the
    quadratic model predicts the decrease to 99%: on the losses of image
    effects (`J^T J` ~ 1e-3..1e-1 for MSE) it crawled, each step a few percent
    of the Gauss-Newton step (measured: HBAO lost 2% of its loss per step for
    40 steps). Scaling the residuals by `s` scales `J^T J` by `s^2`, so
    `s^2 = 1 / (damping0 * max diag J^T J)` starts the damping at
    `damping0 * max diag J^T J`: Nielsen's initialisation (tau = damping0).
    The minimiser is unchanged; the recorded losses are unscaled.
    """
    jac = jax.jit(jax.jacfwd(residuals))(z0, batch)
    diag = jnp.sum(jnp.reshape(jac, (-1, z0.shape[0])) ** 2, axis=0)
    peak = float(jnp.max(diag))
    if not math.isfinite(peak) or peak <= 0:
        return 1.0
    return 1.0 / math.sqrt(damping0 * peak)


def _result_name(result) -> str:
    """An optimistix `RESULTS` value by name (`"successful"`, ...)."""
    for name in optx.RESULTS._name_to_item:
        if bool(result == getattr(optx.RESULTS, name)):
            return "max_steps_reached" if "max_steps" in name else name
    return "unknown"


def _grid_ranges(solver: GridSearch, domain: Domain, params0) -> list[list[float]]:
    ranges = dict(solver.ranges or {})
    unknown = [f for f in ranges if f not in domain.fields]
    if unknown:
        raise ValueError(
            f"GridSearch ranges name field(s) that are not fitted: {unknown}"
        )
    out = []
    for f, (lo, _hi) in zip(domain.fields, domain.bounds, strict=True):
        x0 = float(np.asarray(getattr(params0, f)))
        if f in ranges:
            a, b = map(float, ranges[f])
        elif x0 > 0 and (lo is None or lo >= 0):
            a, b = x0 / 4, x0 * 4
        else:
            a, b = x0 - max(abs(x0), 1.0), x0 + max(abs(x0), 1.0)
        out.append([a, b])
    return out


def _grid_solve(objective, solver: GridSearch, domain: Domain, params0, z0, batch):
    """Coordinate-wise grid search in the parameters' own (constrained) space."""

    def clamp(i, x):
        lo, hi = domain.bounds[i]
        # Stay strictly inside the open interval (its map to z must be finite).
        if lo is not None:
            x = max(x, lo + 1e-6 * max(1.0, abs(lo)))
        if hi is not None:
            x = min(x, hi - 1e-6 * max(1.0, abs(hi)))
        return x

    ranges = _grid_ranges(solver, domain, params0)
    for i, (a, b) in enumerate(ranges):
        ranges[i] = [clamp(i, a), clamp(i, b)]
        if not ranges[i][0] < ranges[i][1]:
            raise ValueError(
                f"GridSearch range of {domain.fields[i]!r} is empty inside its "
                f"bounds: {ranges[i]}"
            )

    @eqx.filter_jit
    def evaluate(zs, data):
        return jax.lax.map(lambda z: objective(z, data), zs)

    best = domain.as_dict(params0)
    best_loss = math.inf
    for _ in range(solver.passes):
        for i, f in enumerate(domain.fields):
            a, b = ranges[i]
            grid = np.linspace(a, b, solver.steps)
            candidates = []
            for x in grid:
                values = dict(best)
                values[f] = float(x)
                candidates.append(
                    domain.to_z(
                        eqx.tree_at(
                            lambda p: [getattr(p, g) for g in domain.fields],
                            params0,
                            [
                                jnp.asarray(
                                    values[g], jnp.result_type(getattr(params0, g))
                                )
                                for g in domain.fields
                            ],
                        )
                    )
                )
            losses = np.asarray(evaluate(jnp.stack(candidates), batch))
            losses = np.where(np.isfinite(losses), losses, np.inf)
            k = int(np.argmin(losses))
            if losses[k] <= best_loss:
                best_loss, best[f] = float(losses[k]), float(grid[k])
            width = (b - a) * solver.shrink
            ranges[i] = [clamp(i, best[f] - width / 2), clamp(i, best[f] + width / 2)]
    final = eqx.tree_at(
        lambda p: [getattr(p, g) for g in domain.fields],
        params0,
        [
            jnp.asarray(best[g], jnp.result_type(getattr(params0, g)))
            for g in domain.fields
        ],
    )
    return domain.to_z(final)
