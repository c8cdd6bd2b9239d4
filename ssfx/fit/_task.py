"""Fitting tasks: how an effect meets its references.

A `Task` names an effect, its `Params` and the references it is fitted to, and
knows how to turn one rendered frame folder (`data_gen` output) into
`Sample`s. `ssfx fit EFFECT`, `ssfx eval EFFECT` and the main job look tasks
up by name in `TASKS`; each effect package defines its task(s) in its own
`_task.py`, listed (lazily, so that `import ssfx` stays cheap) in
`_TASK_MODULES`.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
from jaxtyping import Array, Float, PRNGKeyArray, PyTree


class Sample(NamedTuple):
    """One fitting example: the effect's inputs and the reference it should match.

    **Arguments:**

    - `inputs`: pytree of arrays the task's `apply` takes (G-buffer, camera,
      colour, ...). Samples of one fit are stacked along a new leading axis,
      so every leaf must have the same shape in every sample.
    - `target`: the reference, `(h, w)` or `(h, w, c)`, same shape as the
      effect's output.
    - `weight`: `(h, w)` per-pixel weight of the loss, >= 0 (0 for pixels the
      reference does not define, such as sky in AO).
    """

    inputs: PyTree[Array]
    target: Float[Array, "h w *c"]
    weight: Float[Array, "h w"]


@dataclasses.dataclass(frozen=True)
class Task:
    """An effect as a fitting problem.

    **Arguments:**

    - `name`: the name `ssfx fit NAME` uses.
    - `summary`: one line for `--help` and reports.
    - `params`: zero-argument factory of the default `Params` (the field's
      published defaults, the starting point and the baseline of every fit).
    - `fit_fields`: the `Params` fields fitted unless the user names others.
    - `refs`: the `data_gen` references a frame folder must hold
      (`ssfx render --refs ...`).
    - `load`: frame folder -> `Sample`s, a list or a `{label: Sample}` dict
      (AO gives one per reference radius, labelled `"r0.5"`). Raises
      `ValueError` naming the folder and the missing file.
    - `apply`: `(params, inputs, key) -> prediction`, unbatched, pure and
      jittable; `key` is fixed across iterations of a fit (common random
      numbers).
    - `diagnostics`: optional `(params, inputs, key) -> {name: scalar}` of
      extra measures the evaluation reports next to the image metrics (lower
      is better), such as TAA's flicker between consecutive frames.
    - `tonemap`: how the evaluation metrics (PSNR, SSIM) map the images to
      display values: `"reinhard"` for radiance, `None` for maps already in
      [0, 1] (ambient visibility), as in `ssfx.testing`.
    """

    name: str
    summary: str
    params: Callable[[], eqx.Module]
    fit_fields: tuple[str, ...]
    refs: tuple[str, ...]
    load: Callable[[Path], list[Sample] | dict[str, Sample]]
    apply: Callable[[Any, PyTree[Array], PRNGKeyArray], Float[Array, "h w *c"]]
    tonemap: str | None = "reinhard"
    diagnostics: (
        Callable[[Any, PyTree[Array], PRNGKeyArray], dict[str, Array]] | None
    ) = None


#: Task name -> "module:attribute" defining it (imported on first use).
_TASK_MODULES: dict[str, str] = {
    "ssao": "ssfx.ao._task:SSAO_TASK",
    "hbao": "ssfx.ao._task:HBAO_TASK",
    "gtao": "ssfx.ao._task:GTAO_TASK",
    "dof": "ssfx.dof._task:DOF_TASK",
    "mlaa": "ssfx.aa._task:MLAA_TASK",
    "taa": "ssfx.aa._task:TAA_TASK",
    "ssr": "ssfx.ssr._task:SSR_TASK",
}


def task_names() -> tuple[str, ...]:
    """The names of every registered task, in registration order."""
    return tuple(_TASK_MODULES)


def get_task(name: str | Task) -> Task:
    """The `Task` called `name` (a `Task` is returned as is)."""
    if isinstance(name, Task):
        return name
    if name not in _TASK_MODULES:
        raise ValueError(
            f"effect must be one of {', '.join(_TASK_MODULES)}, got {name!r}"
        )
    module, attr = _TASK_MODULES[name].split(":")
    return getattr(importlib.import_module(module), attr)
