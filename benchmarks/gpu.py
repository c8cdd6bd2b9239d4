"""Every effect's forward pass and gradient at 1920x1080, one table in milliseconds.

    .venv/bin/python -m benchmarks.gpu                        # on JAX's default backend
    JAX_PLATFORMS=cuda .venv/bin/python -m benchmarks.gpu     # on a GPU (jax[cuda12])

The same registered benchmarks as `python -m benchmarks.run` (nothing here is
GPU-specific: the cases are jitted JAX programs, and JAX picks the backend),
run at 1920x1080 only. For each effect the *gradient* benchmark is run; where
its baseline is the forward pass, the two are timed interleaved call by call
(one run), else the forward benchmark is run on its own right before. The
gradient is that of a linear loss `sum(ct * effect(...))` with respect to the
effect's parameters and the G-buffer inputs it reads, as in `benchmarks/`.

The last column is the figure a production GPU implementation of the same
technique is published with at 1080p, where one is known (a different
program on a different GPU: a scale, not a comparison of like with like).

Prints a Markdown table and writes `gpu-YYYYmmdd-HHMMSS.json` and `.md` to
`--out` (default `benchmarks/results/`). The exit status is 1 if a benchmark
raised.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .run import _fmt, discover, finish_report, run, start_report

SIZE = (1920, 1080)

#: (effect, forward benchmark, gradient benchmark, published 1080p GPU figure).
EFFECTS: tuple[tuple[str, str, str, str | None], ...] = (
    ("SSAO (high: 16 taps)", "ao.ssao.high", "ao.ssao.high.grad", None),
    ("HBAO (high)", "ao.hbao.high", "ao.hbao.high.grad", "HBAO+: 1.26 ms"),
    (
        "GTAO (high, denoised)",
        "gtao.high",
        "gtao.high.grad",
        "XeGTAO High: 0.56 ms (RTX 2060)",
    ),
    ("SAO (high)", "ao.sao.high", "ao.sao.high.grad", None),
    ("SSR (linear, 64 steps)", "ssr.linear.s64", "ssr.linear.s64.grad", "2 ms"),
    ("SSR (Hi-Z, 48 iterations)", "ssr.hiz.s48", "ssr.hiz.s48.grad", "2 ms"),
    ("DoF (48-tap spiral, taps=48)", "dof.taps48", "dof.taps48.grad", None),
    ("DoF (exact gather, default; CoC up to 8 px)", "dof.r8", "dof.r8.grad", None),
    ("MLAA", "aa.mlaa", "aa.mlaa.grad", "SMAA: 1.3-2.6 ms"),
    (
        "TAA (16-frame sequence)",
        "aa.taa.seq16",
        "aa.taa.seq16.grad",
        "TAA: 1.9 ms per frame",
    ),
)


def markdown(rows: list[dict], machine: dict, command: str, size: str) -> str:
    lines = [
        f"# ssfx at {size}: forward and gradient",
        "",
        f"Command: `{command}`  ",
        f"Date: {machine['date']}  ",
        f"Backend: {machine['jax_backend']} ({machine['device']}, "
        f"{machine['device_count']} device(s)); jax {machine['jax']}; "
        f"host {machine['cpu_count']} CPUs, {machine['cpu_model']}; "
        f"load average (1 min) {_fmt(machine['load_average_1m'], '.2f')} at start",
        "",
        "| effect | forward (ms) | gradient (ms) | gradient / forward "
        "| gradient memory (MiB) | published GPU figure |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        if r["status"] != "ok":
            lines.append(
                f"| {r['effect']} | {r['status']}: {r.get('reason', '')[:60]} "
                f"| | | | {r['published'] or ''} |"
            )
            continue
        mem = r.get("memory")
        mem_s = "-" if mem is None else f"{mem['bytes'] / 2**20:.0f}"
        lines.append(
            f"| {r['effect']} | {_fmt(r.get('baseline_median_ms'), '.2f')} "
            f"| {r['median_ms']:.2f} | {_fmt(r['ratio'], '.2f')} | {mem_s} "
            f"| {r['published'] or '-'} |"
        )
    lines += [
        "",
        "Forward: the effect's forward benchmark, timed interleaved with its "
        "gradient where that is the gradient's baseline, else in its own run "
        "just before. Memory: XLA's temporaries plus outputs of the compiled "
        "gradient.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.gpu", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--size",
        default=f"{SIZE[0]}x{SIZE[1]}",
        help="WIDTHxHEIGHT (default 1920x1080; smaller for a smoke run)",
    )
    parser.add_argument("--reps", type=int, default=10, help="timed calls per case")
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=10.0,
        help="stop timing a case after this long, once it has 3 samples",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results"),
        help="directory for the JSON and Markdown report",
    )
    args = parser.parse_args(argv)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        parser.error(
            f"--size: expected WIDTHxHEIGHT such as 1920x1080, got {args.size!r}"
        )
    if width < 16 or height < 16:
        parser.error(f"--size: width and height must be >= 16, got {args.size!r}")

    benches = discover()
    missing = [n for _, f, g, _ in EFFECTS for n in (f, g) if n not in benches]
    if missing:
        raise SystemExit(f"benchmarks.gpu: unknown benchmarks {missing}")
    machine, command, t0 = start_report("benchmarks.gpu", argv)
    print(f"Running {len(EFFECTS)} effects at {width}x{height} on {machine['device']}")
    rows = []
    for effect, forward, grad, published in EFFECTS:

        def measure(name):
            (row,) = run(
                [benches[name]],
                quick=False,
                reps=args.reps,
                max_seconds=args.max_seconds,
                sizes=((width, height),),
            )
            return row

        row = measure(grad)
        if benches[grad].baseline != forward:  # time the forward pass on its own
            fwd = measure(forward)
            row["baseline"] = forward
            row["baseline_median_ms"] = fwd.get("median_ms")
            row["ratio"] = (
                row["median_ms"] / fwd["median_ms"]
                if row["status"] == fwd["status"] == "ok"
                else None
            )
        rows.append({**row, "effect": effect, "published": published})
    size = f"{width}x{height}"
    return finish_report(
        args.out,
        "gpu",
        rows,
        machine,
        command,
        t0,
        lambda rows, machine, command: markdown(rows, machine, command, size),
    )


if __name__ == "__main__":
    sys.exit(main())
