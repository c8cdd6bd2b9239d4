"""Run the ssfx benchmarks and write a Markdown + JSON report.

    .venv/bin/python -m benchmarks.run [--only NAME ...] [--quick] [--out DIR]

Every `benchmarks/bench_*.py` module is imported; each registers its
benchmarks with `@benchmark` (see `benchmarks/_registry.py`). For each
benchmark and image size the runner

1. builds the case (untimed setup),
2. times the first call separately and reports it as *compile* time (for JAX:
   trace + lower + XLA compile + the first execution; for host code: the first,
   cold call),
3. times `--reps` further calls one by one, each ended by
   `jax.block_until_ready`, after one untimed warm-up call, and reports the
   median and the interquartile range (p75 - p25) in milliseconds,
4. reports memory: XLA's `memory_analysis()` of the compiled executable
   (temporaries + outputs) for JAX cases, the `tracemalloc` peak of one extra
   call for host cases (Python/NumPy allocations only),
5. divides the median by the median of the benchmark's baseline, measured in the
   same run at the same size, *interleaved* with it call by call (A B A B ...)
   so that load from other processes hits both alike.

No timing is asserted: this is a measuring tool, not a test. The exit status is
1 when a benchmark raised (skips, e.g. a module not written yet, are fine).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import fnmatch
import gc
import importlib
import json
import os
import pkgutil
import platform
import sys
import tempfile
import time
import traceback
import tracemalloc
from pathlib import Path

import numpy as np

from ._registry import Benchmark, Case, Context, Skip, registry


def discover() -> dict[str, Benchmark]:
    """Import every `benchmarks/bench_*.py` module and return the registry."""
    package = importlib.import_module("benchmarks")
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        if info.name.startswith("bench_"):
            importlib.import_module(f"benchmarks.{info.name}")
    return registry()


def _matches(name: str, pattern: str) -> bool:
    return (
        name == pattern
        or name.startswith(pattern + ".")
        or fnmatch.fnmatch(name, pattern)
    )


def select(
    benches: dict[str, Benchmark], patterns: list[str] | None
) -> list[Benchmark]:
    """Benchmarks matching `--only` (exact, dotted prefix or glob).

    Baselines need not be selected: each benchmark times its own baseline.
    """
    patterns = patterns or ["*"]
    unknown = [p for p in patterns if not any(_matches(n, p) for n in benches)]
    if unknown:
        raise SystemExit(
            f"--only: no benchmark matches {unknown}; known: {sorted(benches)}"
        )
    chosen = {n for n in benches if any(_matches(n, p) for p in patterns)}
    for name in chosen:
        base = benches[name].baseline
        if base is not None and base not in benches:
            raise SystemExit(f"{name}: unknown baseline {base!r}")
    return [b for name, b in benches.items() if name in chosen]


def write_results(out: Path, prefix: str, report: dict, md: str) -> tuple[Path, Path]:
    """`OUT/PREFIX-<time>.json` (the report) and `.md` (its table)."""
    out.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    json_path, md_path = out / f"{prefix}-{stamp}.json", out / f"{prefix}-{stamp}.md"
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    md_path.write_text(md)
    return json_path, md_path


def machine_info() -> dict:
    import jax

    info = {
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else None,
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "device_count": jax.device_count(),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        # Other processes on a shared machine skew timings: record the load.
        "load_average_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    try:
        import jaxlib

        info["jaxlib"] = jaxlib.__version__
    except Exception:  # noqa: BLE001 - informational only
        pass
    try:
        import OpenEXR

        info["OpenEXR"] = OpenEXR.__version__
    except Exception:  # noqa: BLE001
        pass
    return info


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor()


@contextlib.contextmanager
def _no_gc():
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _block(x):
    import jax

    return jax.block_until_ready(x)


class _Prepared:
    """A case made ready to time: compiled (JAX) or called once (host)."""

    def __init__(self, bench: Benchmark, case: Case):
        import jax

        self.bench, self.case = bench, case
        args = case.args
        self.memory: dict | None = None
        t0 = time.perf_counter()
        if bench.kind == "jax":
            compiled = jax.jit(case.fn).lower(*args).compile()
            _block(compiled(*args))
            self.compile_ms = 1e3 * (time.perf_counter() - t0)
            stats = compiled.memory_analysis()
            if stats is not None:
                temp = int(stats.temp_size_in_bytes)
                out = int(stats.output_size_in_bytes)
                self.memory = {
                    "source": "xla",
                    "temp_bytes": temp,
                    "output_bytes": out,
                    "argument_bytes": int(stats.argument_size_in_bytes),
                    "bytes": temp + out,
                }
            self.call = lambda: compiled(*args)
        else:
            _block(case.fn(*args))
            self.compile_ms = 1e3 * (time.perf_counter() - t0)
            self.call = lambda: case.fn(*args)

    def host_memory(self) -> None:
        """Peak Python-heap allocation of one call (host cases)."""
        tracemalloc.start()
        try:
            _block(self.call())
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        self.memory = {"source": "tracemalloc", "bytes": int(peak)}


def time_interleaved(calls, *, reps: int, max_seconds: float) -> list[list[float]]:
    """Seconds per call for each callable, calling them in turn (A B A B ...).

    Interleaving puts a benchmark and its baseline in the same time window, so
    their ratio survives other load on a shared machine better than two
    separate blocks of repetitions would.
    """
    times: list[list[float]] = [[] for _ in calls]
    with _no_gc():
        for call in calls:
            _block(call())  # warm-up, untimed
        start = time.perf_counter()
        while len(times[0]) < reps:
            for call, ts in zip(calls, times, strict=True):
                t0 = time.perf_counter()
                _block(call())
                ts.append(time.perf_counter() - t0)
            # A cap per case keeps slow entries (1080p file I/O) from dominating;
            # at least 3 samples so that an IQR means something.
            if len(times[0]) >= 3 and time.perf_counter() - start > max_seconds:
                break
    return times


def _stats(times: list[float]) -> dict:
    ms = 1e3 * np.asarray(times)
    q25, q50, q75 = np.percentile(ms, [25, 50, 75])
    return {
        "median_ms": float(q50),
        "iqr_ms": float(q75 - q25),
        "min_ms": float(ms.min()),
        "reps": len(times),
    }


def _info(case: Case) -> dict:
    info = case.info() if callable(case.info) else case.info
    return dict(info or {})


def measure_one(
    bench: Benchmark,
    ctx: Context,
    baseline: Benchmark | None,
    baseline_ctx: Context | None,
    *,
    reps: int,
    max_seconds: float,
) -> dict:
    """Set up, compile and time one benchmark (and its baseline) at one size."""
    row: dict = {}
    cases: list[Case] = []
    try:
        case = bench.setup(ctx)
        cases.append(case)
        subject = _Prepared(bench, case)
        prepared = [subject]
        if baseline is not None:
            try:
                base_case = baseline.setup(baseline_ctx)
                cases.append(base_case)
                prepared.append(_Prepared(baseline, base_case))
            except (Skip, ImportError) as e:
                row["baseline_status"] = f"skipped: {type(e).__name__}: {e}"
        times = time_interleaved(
            [p.call for p in prepared], reps=reps, max_seconds=max_seconds
        )
        if bench.kind == "host":
            subject.host_memory()
        row.update(_stats(times[0]), compile_ms=subject.compile_ms)
        row["memory"] = subject.memory
        row["info"] = _info(case)
        if len(prepared) == 2:
            base = _stats(times[1])
            row["baseline_median_ms"] = base["median_ms"]
            row["baseline_iqr_ms"] = base["iqr_ms"]
            row["ratio"] = row["median_ms"] / base["median_ms"]
    finally:
        for c in cases:
            if c.cleanup is not None:
                c.cleanup()
    return row


def run(
    benches: list[Benchmark],
    *,
    quick: bool,
    reps: int,
    max_seconds: float,
    sizes: tuple[tuple[int, int], ...] | None = None,
    log=print,
) -> list[dict]:
    """Measure every benchmark at each of its sizes (the first only if `quick`).

    `sizes` (`(width, height)` pairs), when given, replaces every benchmark's
    own sizes (`benchmarks.gpu` runs them all at 1920x1080 only).

    A benchmark with a baseline is timed interleaved with it, call by call, at
    the same size; the ratio is `median / baseline median` of that joint run.
    """
    all_benches = registry()
    rows = []
    for bench in benches:
        own = bench.sizes if sizes is None else sizes
        own = own[:1] if quick else own
        baseline = all_benches[bench.baseline] if bench.baseline else None
        for width, height in own:
            row = {
                "name": bench.name,
                "kind": bench.kind,
                "width": width,
                "height": height,
                "config": bench.config,
                "baseline": bench.baseline,
                "description": bench.description,
                "module": bench.module,
                "ratio": None,
            }
            label = f"{bench.name} @ {width}x{height}"
            with (
                tempfile.TemporaryDirectory(prefix="ssfx-bench-") as tmp,
                tempfile.TemporaryDirectory(prefix="ssfx-bench-base-") as tmp_base,
            ):
                try:
                    row.update(
                        measure_one(
                            bench,
                            Context(width, height, Path(tmp)),
                            baseline,
                            Context(width, height, Path(tmp_base)),
                            reps=reps,
                            max_seconds=max_seconds,
                        )
                    )
                    row["status"] = "ok"
                    ratio = f", {row['ratio']:.2f}x baseline" if row["ratio"] else ""
                    log(
                        f"  {label}: {row['median_ms']:.3f} ms "
                        f"(compile {row['compile_ms']:.0f} ms, n={row['reps']}"
                        f"{ratio})"
                    )
                except (Skip, ImportError) as e:
                    row["status"] = "skipped"
                    row["reason"] = f"{type(e).__name__}: {e}"
                    log(f"  {label}: skipped ({row['reason']})")
                except Exception as e:  # noqa: BLE001 - report and go on
                    row["status"] = "error"
                    row["reason"] = f"{type(e).__name__}: {e}"
                    row["traceback"] = traceback.format_exc()
                    log(f"  {label}: ERROR {row['reason']}")
            rows.append(row)
    return rows


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def markdown(rows: list[dict], machine: dict, command: str) -> str:
    lines = [
        "# ssfx benchmarks",
        "",
        f"Command: `{command}`  ",
        f"Date: {machine['date']}  ",
        f"Machine: {machine['cpu_count']} CPUs ({machine['cpu_affinity']} usable), "
        f"{machine['cpu_model']}; jax {machine['jax']} on "
        f"{machine['jax_backend']} ({machine['device']}); "
        f"OpenEXR {machine.get('OpenEXR', '-')}; Python {machine['python']}; "
        f"load average (1 min) {_fmt(machine['load_average_1m'], '.2f')} at start, "
        f"{_fmt(machine.get('load_average_1m_end'), '.2f')} at end",
        "",
        "| benchmark | size | kind | compile / first call (ms) | median (ms) "
        "| IQR (ms) | n | memory (MiB) | baseline | baseline median (ms) "
        "| x baseline |",
        "|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for r in rows:
        size = f"{r['width']}x{r['height']}"
        if r["status"] != "ok":
            lines.append(
                f"| {r['name']} | {size} | {r['kind']} | {r['status']}: "
                f"{r['reason'][:80]} | | | | | {r.get('baseline') or ''} | | |"
            )
            continue
        mem = r.get("memory")
        mem_s = "-" if mem is None else f"{mem['bytes'] / 2**20:.3g} ({mem['source']})"
        lines.append(
            f"| {r['name']} | {size} | {r['kind']} | {r['compile_ms']:.1f} "
            f"| {r['median_ms']:.3f} | {r['iqr_ms']:.3f} | {r['reps']} | {mem_s} "
            f"| {r['baseline'] or ''} | {_fmt(r.get('baseline_median_ms'), '.3f')} "
            f"| {_fmt(r['ratio'], '.2f')} |"
        )
    lines += ["", "Benchmarks:", ""]
    seen = set()
    for r in rows:
        if r["name"] in seen:
            continue
        seen.add(r["name"])
        config = ", ".join(f"{k}={v}" for k, v in r["config"].items())
        lines.append(
            f"- `{r['name']}`: {r['description']}" + (f" ({config})" if config else "")
        )
    facts = [
        f"- `{r['name']}` @ {r['width']}x{r['height']}: "
        + ", ".join(f"{k}={v}" for k, v in r["info"].items())
        for r in rows
        if r.get("info")
    ]
    if facts:
        lines += ["", "Case facts:", "", *facts]
    return "\n".join(lines) + "\n"


def start_report(prog: str, argv: list[str] | None) -> tuple[dict, str, float]:
    """The machine, the command line and the start time of a benchmark run."""
    args = sys.argv[1:] if argv is None else argv
    command = f"python -m {prog} " + " ".join(args)
    machine = machine_info()
    machine["date"] = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    return machine, command.strip(), time.perf_counter()


def finish_report(
    out: Path, prefix: str, rows, machine, command, t0, to_markdown, **extra
) -> int:
    """Print and write a run's report; the exit status (1 if a case raised).

    `to_markdown(rows, machine, command)` renders the table once the end load
    is recorded; `extra` goes into the JSON beside the rows.
    """
    total_s = time.perf_counter() - t0
    if hasattr(os, "getloadavg"):
        machine["load_average_1m_end"] = os.getloadavg()[0]
    md = to_markdown(rows, machine, command)
    print()
    print(md)
    report = {
        "command": command,
        "machine": machine,
        "total_seconds": total_s,
        **extra,
        "results": rows,
    }
    json_path, md_path = write_results(out, prefix, report, md)
    print(f"Wrote {json_path} and {md_path} ({total_s:.1f} s)")
    return 1 if any(r["status"] == "error" for r in rows) else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.run", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--only",
        action="append",
        metavar="NAME",
        help="run only benchmarks named NAME (exact, dotted prefix or glob; "
        "repeatable); each is timed together with its baseline",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="first size only and few repetitions (a smoke run, < 30 s)",
    )
    parser.add_argument(
        "--reps", type=int, help="timed calls per case (default 20, --quick 5)"
    )
    parser.add_argument(
        "--max-seconds",
        type=float,
        help="stop timing a case after this long, once it has 3 samples "
        "(default 5, --quick 1)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results"),
        help="directory for the JSON and Markdown report (default benchmarks/results/)",
    )
    parser.add_argument("--list", action="store_true", help="list benchmarks and exit")
    args = parser.parse_args(argv)

    benches = discover()
    if args.list:
        for b in benches.values():
            sizes = ", ".join(f"{w}x{h}" for w, h in b.sizes)
            base = f"  [baseline: {b.baseline}]" if b.baseline else ""
            print(f"{b.name:34s} {b.kind:4s} {sizes}{base}")
        return 0
    chosen = select(benches, args.only)
    reps = args.reps or (5 if args.quick else 20)
    max_seconds = args.max_seconds or (1.0 if args.quick else 5.0)

    machine, command, t0 = start_report("benchmarks.run", argv)
    print(f"Running {len(chosen)} benchmarks ({'quick' if args.quick else 'full'})")
    rows = run(chosen, quick=args.quick, reps=reps, max_seconds=max_seconds)
    return finish_report(
        args.out,
        "bench",
        rows,
        machine,
        command,
        t0,
        markdown,
        reps=reps,
        max_seconds=max_seconds,
    )


if __name__ == "__main__":
    sys.exit(main())
