"""SAO against SSAO, HBAO and GTAO at equal time and at equal error.

    .venv/bin/python -m experiments.ao_equal_cost --render
    .venv/bin/python -m experiments.ao_equal_cost

`--render` renders the built-in `crease` and `mirror` at 256x192 with their
ray-traced ambient visibility at radius `RADIUS` (256 rays a pixel) into
`--out`. Then every method runs at its shipped preset (`Params.fitted()`:
fitted on a rendered dataset) over a sweep of its sample budget
(`SWEEPS`: SSAO's and SAO's samples, HBAO's directions x steps, GTAO's
slices x steps; the other Config fields as the preset's), and is timed
(forward pass, jitted, the median of `--reps` calls after a warm-up, each
ended by `block_until_ready`) and scored: the MSE of the ambient visibility
against the ray-traced one over covered pixels, with the reference's noise
floor `mean(stderr^2)` beside it.

The summary answers the two questions: *equal time*: each method's error
at the budget whose time is closest to GTAO's preset budget; *equal error*:
the time each method needs to reach the error of GTAO's preset (its
cheapest budget at or below it, if any). Times are on this machine, in one
run, per frame (the sum over both scenes); prints the tables and writes
`ao_equal_cost.json` in `--out`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from ssfx import ao, frames

SCENES = ("crease", "mirror")
RADIUS = 0.5

#: (method, Config field overrides) per sample budget, cheapest first.
_HBAO = ((4, 2), (4, 4), (8, 4), (8, 8), (16, 8))
_GTAO = ((1, 2), (2, 2), (3, 3), (4, 4), (8, 6))
SWEEPS = {
    "ssao": [{"samples": n} for n in (4, 8, 16, 32, 64)],
    "hbao": [{"directions": d, "steps": s} for d, s in _HBAO],
    "gtao": [{"slices": d, "steps": s} for d, s in _GTAO],
    "sao": [{"samples": n} for n in (5, 11, 21, 41, 81)],
}

_EFFECTS = {"ssao": ao.ssao, "hbao": ao.hbao, "gtao": ao.gtao, "sao": ao.sao}


def render(out: Path) -> None:
    for scene in SCENES:
        cmd = [
            sys.executable, "-m", "ssfx", "render", scene, "--out", str(out),
            "--res", "256x192", "--spp", "16", "--refs", "beauty,ao",
            "--ao-radius", str(RADIUS), "--ao-spp", "256", "--quiet",
            "--no-previews",
        ]  # fmt: skip
        subprocess.run(cmd, check=True)


def _time(fn, *args, reps: int) -> float:
    jax.block_until_ready(fn(*args))  # compile
    jax.block_until_ready(fn(*args))  # warm
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def sweep(out: Path, reps: int) -> list[dict]:
    """Every method and budget on every scene: time and MSE."""
    from ssfx import presets

    scenes = {}
    for scene in SCENES:
        frame = frames.read_frame(frames.frame_dir(out, scene, 0))
        av, stderr = frame.ao(RADIUS)
        covered = ~np.asarray(frame.gbuffer.sky)
        scenes[scene] = (frame.gbuffer, frame.camera, av, stderr, covered)
    rows = []
    for method, budgets in SWEEPS.items():
        params, config = presets.load(method)
        for budget in budgets:
            cfg = dataclasses.replace(config, **budget)
            effect = eqx.filter_jit(
                lambda g, c, p, cfg=cfg, m=method: _EFFECTS[m](
                    g, c, p, radius=RADIUS, config=cfg
                )
            )
            seconds, sq, n, floor = 0.0, 0.0, 0, 0.0
            for gb, cam, av, stderr, covered in scenes.values():
                seconds += _time(effect, gb, cam, params, reps=reps)
                pred = np.asarray(effect(gb, cam, params))
                sq += float(np.sum((pred - av)[covered] ** 2))
                floor += float(np.sum(stderr[covered] ** 2))
                n += int(covered.sum())
            rows.append({
                "method": method,
                "budget": budget,
                "ms": 1e3 * seconds,
                "mse": sq / n,
                "noise_floor": floor / n,
            })  # fmt: skip
            print(f"{method:5s} {budget}: {1e3 * seconds:8.1f} ms, MSE {sq / n:.4g}",
                  flush=True)  # fmt: skip
    return rows


def summary(rows: list[dict]) -> dict:
    """Equal time and equal error against GTAO's preset budget."""
    from ssfx import presets

    _, gtao_config = presets.load("gtao")
    ref = next(
        r for r in rows
        if r["method"] == "gtao"
        and r["budget"] == {"slices": gtao_config.slices, "steps": gtao_config.steps}
    )  # fmt: skip
    out = {"reference": ref, "equal_time": {}, "equal_error": {}}
    for method in SWEEPS:
        mine = [r for r in rows if r["method"] == method]
        near = min(mine, key=lambda r: abs(np.log(r["ms"] / ref["ms"])))
        out["equal_time"][method] = near
        reach = [r for r in mine if r["mse"] <= ref["mse"]]
        out["equal_error"][method] = (
            min(reach, key=lambda r: r["ms"]) if reach else None
        )
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m experiments.ao_equal_cost")
    parser.add_argument("--out", type=Path, default=Path("experiments/out/ao_equal"))
    parser.add_argument("--render", action="store_true")
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args(argv)
    if args.render:
        render(args.out)
    rows = sweep(args.out, args.reps)
    s = summary(rows)
    ref = s["reference"]
    print(f"\nGTAO preset {ref['budget']}: {ref['ms']:.1f} ms, MSE {ref['mse']:.4g} "
          f"(noise floor {ref['noise_floor']:.2g})")  # fmt: skip
    print("| method | equal time: budget | ms | MSE | equal error: budget | ms | MSE |")
    print("|---|---|---:|---:|---|---:|---:|")
    for m in SWEEPS:
        t, e = s["equal_time"][m], s["equal_error"][m]
        right = (f"{e['budget']} | {e['ms']:.1f} | {e['mse']:.4g}" if e
                 else "not reached | - | -")  # fmt: skip
        print(f"| {m} | {t['budget']} | {t['ms']:.1f} | {t['mse']:.4g} | {right} |")
    result = {"radius": RADIUS, "scenes": list(SCENES), "rows": rows, "summary": s}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "ao_equal_cost.json"
    path.with_suffix(".tmp").write_text(json.dumps(result, indent=2))
    path.with_suffix(".tmp").replace(path)
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
