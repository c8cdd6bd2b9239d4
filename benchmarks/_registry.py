"""The benchmark registry: what a `bench_*.py` module declares.

A benchmark is a *setup function* registered with `@benchmark(...)`. The runner
calls it once per image size with a `Context` and gets back a `Case`: the
callable to time and its arguments. Setup work (building scenes, writing the
file a reader will read) happens in the setup function and is never timed.

    @benchmark("camera.project", baseline="baseline.matmul_4x4",
               config={"points": "one per pixel"})
    def _project(ctx: Context) -> Case:
        camera, points = ...
        return Case(lambda c, p: c.project(p), (camera, points))

`kind="jax"` cases are compiled with `jax.jit(fn).lower(*args).compile()`; the
runner times the compiled executable and reads XLA's memory analysis.
`kind="host"` cases (file I/O, NumPy) are called as they are, and their peak
Python-heap allocation is measured with `tracemalloc`.

The registry lives in its own module (not `run.py`) so that
`python -m benchmarks.run` and the `bench_*` modules share one registry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

#: The image sizes `(width, height)` of a full run; `--quick` uses the first only.
DEFAULT_SIZES: tuple[tuple[int, int], ...] = ((512, 512), (1920, 1080))


@dataclasses.dataclass(frozen=True)
class Context:
    """What a setup function gets: the image size and a scratch directory."""

    width: int
    height: int
    #: An empty directory that lives until the case has been timed.
    tmp: Path

    @property
    def shape(self) -> tuple[int, int]:
        """`(height, width)`."""
        return (self.height, self.width)


@dataclasses.dataclass
class Case:
    """A callable to time, with its arguments.

    - `fn`: for `kind="jax"` a pure function of `args` (pytrees of arrays;
      static configuration closed over); for `kind="host"` any callable.
    - `args`: positional arguments, passed on every call.
    - `cleanup`: called once after timing (optional).
    - `info`: facts about this case worth recording (file size, ...); a
      callable is called after timing, when the case's files exist.
    """

    fn: Callable[..., Any]
    args: tuple = ()
    cleanup: Callable[[], None] | None = None
    info: dict[str, Any] | Callable[[], dict[str, Any]] | None = None


@dataclasses.dataclass(frozen=True)
class Benchmark:
    name: str
    setup: Callable[[Context], Case]
    kind: Literal["jax", "host"]
    sizes: tuple[tuple[int, int], ...]
    config: dict[str, Any]
    baseline: str | None
    description: str
    module: str


class Skip(Exception):
    """Raise from a setup function when the benchmark cannot run here.

    The runner records it as skipped (so does an `ImportError`, e.g. a module
    that is not written yet) and carries on.
    """


_REGISTRY: dict[str, Benchmark] = {}


def benchmark(
    name: str,
    *,
    kind: Literal["jax", "host"] = "jax",
    sizes: tuple[tuple[int, int], ...] = DEFAULT_SIZES,
    config: dict[str, Any] | None = None,
    baseline: str | None = None,
    description: str = "",
) -> Callable[[Callable[[Context], Case]], Callable[[Context], Case]]:
    """Register a setup function as the benchmark `name`.

    **Arguments:**

    - `name`: unique, dotted (`"camera.project.grad"`); `--only` matches it.
    - `kind`: `"jax"` (jit-compiled, XLA memory analysis) or `"host"`.
    - `sizes`: image sizes `(width, height)` to run at.
    - `config`: static settings worth recording (sample counts, modes, ...).
    - `baseline`: name of another registered benchmark, timed in the same run at
      the same size; the table reports `median / baseline median`.
    - `description`: one line for the Markdown table's notes.
    """
    if kind not in ("jax", "host"):
        raise ValueError(f"`kind` must be 'jax' or 'host', got {kind!r}")

    def register(setup: Callable[[Context], Case]) -> Callable[[Context], Case]:
        if name in _REGISTRY:
            raise ValueError(f"benchmark {name!r} is registered twice")
        _REGISTRY[name] = Benchmark(
            name=name,
            setup=setup,
            kind=kind,
            sizes=tuple(sizes),
            config=dict(config or {}),
            baseline=baseline,
            description=description or (setup.__doc__ or "").strip().split("\n")[0],
            module=setup.__module__,
        )
        return setup

    return register


def registry() -> dict[str, Benchmark]:
    """All registered benchmarks, by name, in registration order."""
    return dict(_REGISTRY)
