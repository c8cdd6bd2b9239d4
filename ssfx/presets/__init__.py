"""Fitted presets: effect parameters fitted on a rendered dataset, shipped as data.

A preset is a params file (the format `ssfx fit` writes, read by
`ssfx apply --params` and `ssfx eval --params`) committed next to this module
as `<task>.json`. Besides the parameters it records where they come from
(`"preset"`): the dataset (its path, seed, families, resolution, splits), the
command and ssfx version that fitted them, their MSE and FLIP at the defaults
and fitted on the dataset's validation and test splits, and a `check`: the
MSE on small references committed with the tests, which
`tests/test_presets.py` recomputes so that a changed effect cannot leave a
stale preset behind.

    import ssfx.presets
    ssfx.presets.available()          # ('gtao', 'hbao', ...)
    params = ssfx.ao.GTAOParams.fitted()
    params, config = ssfx.presets.load("gtao")
    ssfx.presets.path("gtao")         # the file, for `ssfx apply --params`

`python -m experiments.presets` (after `make demo`) refits them.
"""

from __future__ import annotations

from pathlib import Path

from .._task import load_params, read_params_file

#: The folder holding the preset files.
FOLDER = Path(__file__).parent


def available() -> tuple[str, ...]:
    """The task names that ship a preset, sorted."""
    return tuple(sorted(p.stem for p in FOLDER.glob("*.json")))


def path(task: str) -> Path:
    """The preset file of `task` (a params file).

    **Raises:** `ValueError` naming the presets there are, when `task` has none.
    """
    p = FOLDER / f"{task}.json"
    if not isinstance(task, str) or not p.is_file():
        raise ValueError(
            f"task {task!r} ships no fitted preset; presets: "
            f"{', '.join(available()) or '(none)'}"
        )
    return p


def info(task: str) -> dict:
    """The preset's provenance and scores (its file's `"preset"` object)."""
    return read_params_file(path(task), what=f"preset {task!r}")["preset"]


def load(task: str):
    """`(params, config)` of `task`'s preset (`config` as the fit ran it)."""
    from ..tasks import get_task

    return load_params(get_task(task), path(task), what=f"preset {task!r}")


def for_params(cls: type) -> str:
    """The task whose preset holds parameters of the `Params` class `cls`.

    **Raises:** `ValueError` when no preset does.
    """
    from ..tasks import TASKS

    names = [n for n in available() if n in TASKS and TASKS[n].params is cls]
    if not names:
        raise ValueError(
            f"{cls.__name__} has no fitted preset; presets: "
            f"{', '.join(available()) or '(none)'}"
        )
    return names[0]


__all__ = ["FOLDER", "available", "for_params", "info", "load", "path"]
