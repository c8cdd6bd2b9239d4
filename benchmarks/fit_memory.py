"""Peak memory and wall time of `ssfx.fit` over a dataset, streamed vs in memory.

    .venv/bin/python -m benchmarks.fit_memory                   # 512 frames, 256x256
    .venv/bin/python -m benchmarks.fit_memory --quick           # 48 frames, 128x128
    .venv/bin/python -m benchmarks.fit_memory --frames 1000 --size 512x512 \\
        --configs stream-adam,stream-lm

The bars (from the datasets issue): the peak memory of a 512-frame fit at
256x256 stays under 8 GiB, and a 1000-frame dataset at 512x512 fits in 24 GiB,
its frames streamed from disk.

1. **Dataset.** A dataset (`manifest.jsonl`, a `train` scene of `--frames`
   frames and a `val` scene of `--val-frames`) is written to a temporary
   folder (`--data-dir`, default the system's; removed afterwards unless
   `--keep`). `--base-frames` distinct frames of the analytic benchmark scene
   (`benchmarks/_scenes.py`, the camera moved sideways per frame) are
   written as `gbuffer.exr` and `ref_ao.exr`; every dataset frame hardlinks
   the files of one of them (a copy where hardlinks fail) and has its own
   `meta.json`, so the disk holds `--base-frames` frames whatever `--frames`
   is. The AO reference of each radius is the effect itself with other
   parameters (`_TRUE`), so the fit has a minimum to move to. The files are
   decoded at every read (the page cache holds them: no disk I/O is timed).
2. **Configurations**, each in a fresh Python process (`_CONFIGS`):
   `stream-adam` (a `FrameStream`, Adam on random minibatches of `--batch`
   samples), `stream-lm` (a `FrameStream`, Levenberg-Marquardt on a
   `--subsample` of the samples), and their in-memory counterparts
   `memory-adam` / `memory-lm` (`load_frames`, the whole set stacked), the
   baseline. Every fit has held-out frames (streamed or in memory alike),
   `patience=2`, `--steps` steps and `chunk_size=16`. `import` is a process
   that only imports jax and ssfx and runs one jitted op: the floor.
3. **Measured**: the child's peak resident memory (`VmHWM` of
   `/proc/self/status` just before it exits, and `ru_maxrss` of its
   `os.wait4` rusage, which should agree), its high-water mark after loading
   the data and after each solver step, and wall times (process start to
   exit; the fit alone). The bar applies to the streamed configurations: the
   in-memory baseline shows what streaming saves and is reported, not failed.
   An in-memory run whose estimated size exceeds 90% of `MemAvailable` is
   skipped (reported as such) rather than run into the OOM killer.

Prints a Markdown table and writes `fit-memory-YYYYmmdd-HHMMSS.json` and
`.md` to `--out` (default `benchmarks/results/`, git-ignored). The exit status
is 1 when a streamed configuration exceeds the bar or a configuration failed.
Not part of `make bench` (minutes, not seconds).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GiB = 1024**3
MiB = 1024**2

#: The issue's bars: (frames, width, height) -> GiB.
ISSUE_BARS = {(512, 256, 256): 8.0, (1000, 512, 512): 24.0}

#: name -> what the child runs.
_CONFIGS = {
    "import": {"source": None, "solver": None},
    "stream-adam": {"source": "stream", "solver": "adam"},
    "stream-lm": {"source": "stream", "solver": "lm"},
    "memory-adam": {"source": "memory", "solver": "adam"},
    "memory-lm": {"source": "memory", "solver": "lm"},
}
_DEFAULT_CONFIGS = tuple(_CONFIGS)

#: The parameters the synthetic references are rendered with (the fit starts
#: at the task's defaults).
_TRUE = {"ssao": {"radius_multiplier": 1.3, "intensity": 0.8, "bias": 0.02}}


# -- the dataset ---------------------------------------------------------------


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16, got {text!r}")
    return w, h


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def make_dataset(
    root: Path,
    *,
    effect: str,
    frames: int,
    val_frames: int,
    width: int,
    height: int,
    radii: tuple[float, ...],
    base_frames: int,
) -> dict:
    """Write the dataset under `root`; return facts about it."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ssfx.frames import (
        AO_RADII_ATTRIBUTE,
        FORMAT_VERSION,
        MANIFEST,
        ao_layers,
        format_radii,
        frame_dir,
        write_meta,
    )
    from ssfx.io import write_gbuffer, write_image
    from ssfx.tasks import get_task

    from . import _scenes

    task = get_task(effect)
    true = task.params()
    for field, value in _TRUE.get(effect, {}).items():
        true = eqx.tree_at(lambda p, f=field: getattr(p, f), true, jnp.float32(value))
    run = jax.jit(
        lambda g, c, r: task.apply(true, (g, c, r), jax.random.key(0)),
    )
    bases = []
    for k in range(base_frames):
        cam = _scenes.camera(width, height, shift=0.15 * k)
        gb = _scenes.gbuffer(cam)
        folder = root / "_base" / f"base_{k:03d}"
        folder.mkdir(parents=True)
        write_gbuffer(folder / "gbuffer.exr", gb, cam)
        av = np.stack(
            [np.clip(np.asarray(run(gb, cam, jnp.float32(r))), 0, 1) for r in radii]
        )
        layers = {}
        for r, a in zip(radii, av, strict=True):
            name_av, name_se = ao_layers(r)
            layers[name_av], layers[name_se] = a, np.zeros_like(a)
        # The layout of data_gen.ao.write_ao (which this does not import).
        write_image(
            folder / "ref_ao.exr",
            av[0],
            camera=cam,
            layers=layers,
            attributes={
                "data_gen.reference": "ao",
                AO_RADII_ATTRIBUTE: format_radii(radii),
            },
        )
        bases.append(folder)
    rows = []
    for scene, split, n in (("train", "train", frames), ("val", "val", val_frames)):
        for i in range(n):
            folder = frame_dir(root, scene, i)
            folder.mkdir(parents=True)
            base = bases[(i if split == "train" else i + 1) % base_frames]
            for name in ("gbuffer.exr", "ref_ao.exr"):
                _link(base / name, folder / name)
            write_meta(
                folder,
                {
                    "format_version": FORMAT_VERSION,
                    "resolution": [width, height],
                    "refs": ["ao"],
                    "scene": scene,
                    "frame": i,
                    "synthetic": f"benchmarks.fit_memory {base.name}",
                },
            )
            rows.append(
                {
                    "path": str(folder.relative_to(root)),
                    "scene": scene,
                    "split": split,
                    "frame": i,
                    "files": {},
                }
            )
    (root / MANIFEST).write_text("".join(json.dumps(r) + "\n" for r in rows))
    sizes = [(bases[0] / name).stat().st_size for name in ("gbuffer.exr", "ref_ao.exr")]
    return {
        "root": str(root),
        "frames": frames,
        "val_frames": val_frames,
        "width": width,
        "height": height,
        "radii": list(radii),
        "samples": frames * len(radii),
        "val_samples": val_frames * len(radii),
        "base_frames": base_frames,
        "frame_file_bytes": sum(sizes),
        "disk_bytes": base_frames * sum(sizes),
        "true_params": _TRUE.get(effect, {}),
    }


# -- one configuration (the child process) ------------------------------------------


def _status_kib(key: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return -1


def child(spec: dict) -> dict:
    """Run one configuration in this process and return its measurements."""
    t_start = time.perf_counter()
    out: dict = {"config": spec["config"]}
    import jax
    import jax.numpy as jnp

    import ssfx.fit as F
    from ssfx.frames import dataset_frames

    jax.block_until_ready(jnp.ones(4) + 1)
    out["import_s"] = time.perf_counter() - t_start
    out["hwm_import_kib"] = _status_kib("VmHWM")
    cfg = _CONFIGS[spec["config"]]
    if cfg["source"] is None:
        out["hwm_kib"] = _status_kib("VmHWM")
        return out

    root = Path(spec["data"])
    train_dirs = dataset_frames(root, "train")
    val_dirs = dataset_frames(root, "val")
    t0 = time.perf_counter()
    if cfg["source"] == "stream":
        train = F.stream_frames(spec["effect"], train_dirs)
        heldout = F.stream_frames(spec["effect"], val_dirs)
    else:
        train = F.load_frames(spec["effect"], train_dirs)
        heldout = F.load_frames(spec["effect"], val_dirs)
    out["load_s"] = time.perf_counter() - t0
    out["hwm_loaded_kib"] = _status_kib("VmHWM")
    out["rss_loaded_kib"] = _status_kib("VmRSS")
    out["train_samples"], out["val_samples"] = len(train), len(heldout)

    steps_hwm: list[int] = []

    def callback(info):
        steps_hwm.append(_status_kib("VmHWM"))

    options: dict = {}
    if cfg["solver"] == "adam":
        import optax

        solver = optax.adam(0.05)
        options["batch_size"] = min(spec["batch"], len(train))
    else:
        solver = "lm"
        options["subsample"] = min(spec["subsample"], len(train))
    t0 = time.perf_counter()
    result = F.fit(
        spec["effect"],
        None,
        train,
        heldout=heldout,
        solver=solver,
        max_steps=spec["steps"],
        patience=2,
        chunk_size=16,
        callback=callback,
        throw=False,
        **options,
    )
    out["fit_s"] = time.perf_counter() - t0
    out["solve_s"] = result.seconds
    out["steps"] = result.steps
    out["result"] = result.result
    out["options"] = options
    out["loss0"], out["loss"] = result.loss0, result.loss
    out["values0"], out["values"] = result.values0, result.values
    out["fitted_frames"] = result.fitted_frames
    out["steps_hwm_kib"] = steps_hwm
    out["hwm_kib"] = _status_kib("VmHWM")
    return out


def _make_data_main(spec_path: str, result_path: str) -> int:
    from .run import machine_info

    spec = json.loads(Path(spec_path).read_text())
    root = Path(spec.pop("root"))
    spec["radii"] = tuple(spec["radii"])
    facts = make_dataset(root, **spec)
    out = {"facts": facts, "machine": machine_info()}
    Path(result_path).write_text(json.dumps(out))
    return 0


def _make_data_child(workdir: Path, spec: dict) -> dict:
    spec_path, result_path = workdir / "data.spec.json", workdir / "data.json"
    spec_path.write_text(json.dumps(spec))
    cmd = [sys.executable, "-m", "benchmarks.fit_memory", "--make-data"]
    subprocess.run(
        [*cmd, str(spec_path), str(result_path)],
        cwd=Path(__file__).resolve().parent.parent,
        check=True,
    )
    return json.loads(result_path.read_text())


def _child_main(spec_path: str, result_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    t0 = time.perf_counter()
    out = child(spec)
    out["child_s"] = time.perf_counter() - t0
    Path(result_path).write_text(json.dumps(out))
    return 0


# -- the parent ---------------------------------------------------------------


def run_config(spec: dict, workdir: Path) -> dict:
    """Run `spec` in a fresh process; its result, with the OS's peak RSS."""
    spec_path = workdir / f"{spec['config']}.spec.json"
    result_path = workdir / f"{spec['config']}.result.json"
    spec_path.write_text(json.dumps(spec))
    result_path.unlink(missing_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.fit_memory",
        "--child",
        str(spec_path),
        str(result_path),
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parent.parent)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped by wait4
    wall = time.perf_counter() - t0
    row = {"config": spec["config"], "wall_s": wall, "exit": proc.returncode}
    row["maxrss_kib"] = usage.ru_maxrss  # Linux: KiB
    if proc.returncode == 0 and result_path.is_file():
        row.update(json.loads(result_path.read_text()))
        row["status"] = "ok"
    else:
        row["status"] = "error"
        row["error"] = (
            f"killed by signal {-proc.returncode} (out of memory?)"
            if proc.returncode < 0
            else f"exit status {proc.returncode}"
        )
    return row


def _mem_available() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    return 0


def _in_memory_estimate(facts: dict) -> int:
    """Bytes `load_frames` + stacking hold: the frames' G-buffers (16 float32
    planes, shared by a frame's radii), then one stacked copy per sample
    (G-buffer, target, weight)."""
    px = facts["width"] * facts["height"]
    frames = facts["frames"] + facts["val_frames"]
    samples = facts["samples"] + facts["val_samples"]
    return frames * px * 4 * 18 + samples * px * 4 * 18


def _gib(kib) -> float:
    return kib * 1024 / GiB


def _fmt(x, spec: str = ".2f") -> str:
    return "" if x is None else format(x, spec)


def markdown(rows: list[dict], facts: dict, machine: dict, command: str) -> str:
    lines = [
        f"`{command}`",
        "",
        f"{facts['frames']} train + {facts['val_frames']} val frames at "
        f"{facts['width']}x{facts['height']}, radii {facts['radii']} "
        f"({facts['samples']} + {facts['val_samples']} samples), "
        f"effect {machine['effect']}, {machine['steps']} steps; "
        f"bar {_fmt(machine['bar_gib'], '.0f')} GiB (streamed configurations). "
        f"{machine['cpu_count']} CPUs ({machine['cpu_model']}), load average "
        f"{machine['load_start']:.2f} at start, {machine['load_end']:.2f} at end.",
        "",
        "| config | solver options | peak RSS (GiB) | after loading (GiB) | "
        "load (s) | fit (s) | process wall (s) | steps | loss0 -> loss | bar |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        if r["status"] != "ok":
            lines.append(
                f"| `{r['config']}` | | | | | | {_fmt(r.get('wall_s'), '.1f')} | | "
                f"| {r['status'].upper()}: {r.get('error', '')} |"
            )
            continue
        opts = ", ".join(f"{k}={v}" for k, v in r.get("options", {}).items())
        loss = f"{r['loss0']:.4g} -> {r['loss']:.4g}" if "loss" in r else ""
        lines.append(
            f"| `{r['config']}` | {opts} | {_gib(r['peak_kib']):.2f} | "
            f"{_fmt(_gib(r['hwm_loaded_kib']) if 'hwm_loaded_kib' in r else None)} | "
            f"{_fmt(r.get('load_s'), '.1f')} | {_fmt(r.get('fit_s'), '.1f')} | "
            f"{r['wall_s']:.1f} | {r.get('steps', '')} | {loss} | {r['verdict']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child_main(argv[1], argv[2])
    if argv[:1] == ["--make-data"]:
        return _make_data_main(argv[1], argv[2])
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.fit_memory", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--frames", type=int, default=512, help="train frames (512)")
    parser.add_argument(
        "--size", type=_parse_size, default=(256, 256), help="WxH (256x256)"
    )
    parser.add_argument(
        "--val-frames", type=int, default=16, help="held-out frames (16)"
    )
    parser.add_argument(
        "--radii",
        default="0.5",
        help="AO reference radii, one sample each per frame (default 0.5: a "
        "sample per frame; `ssfx render --refs ao` renders 0.25,0.5,1.0, "
        "three samples per frame)",
    )
    parser.add_argument("--effect", default="ssao", help="AO task (ssao)")
    parser.add_argument("--steps", type=int, default=3, help="solver steps (3)")
    parser.add_argument("--batch", type=int, default=8, help="Adam minibatch (8)")
    parser.add_argument("--subsample", type=int, default=32, help="LM subsample (32)")
    parser.add_argument(
        "--base-frames", type=int, default=8, help="distinct frames on disk (8)"
    )
    parser.add_argument(
        "--configs",
        default=",".join(_DEFAULT_CONFIGS),
        help=f"comma-separated, of {', '.join(_CONFIGS)} (all)",
    )
    parser.add_argument(
        "--bar-gib",
        type=float,
        help="peak-memory bar of the streamed configurations (default: the "
        "issue's bar of the smallest issue size covering this run: 8 GiB up to "
        "512 frames of 256x256, else 24 GiB)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="48 frames at 128x128, 2 steps: a smoke run (minutes)",
    )
    parser.add_argument(
        "--data-dir", type=Path, help="where the temporary dataset goes"
    )
    parser.add_argument(
        "--keep", action="store_true", help="keep the dataset (its path is printed)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results"),
        help="directory for the JSON and Markdown report (benchmarks/results/)",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.frames, args.size, args.steps = 48, (128, 128), 2
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in _CONFIGS]
    if unknown:
        parser.error(f"unknown configs {unknown}; known: {', '.join(_CONFIGS)}")
    width, height = args.size
    radii = tuple(sorted(float(r) for r in args.radii.split(",")))
    bar = args.bar_gib
    if bar is None:
        bar = ISSUE_BARS.get((args.frames, width, height))
        if bar is None:
            bar = 8.0 if args.frames * width * height <= 512 * 256 * 256 else 24.0

    command = "python -m benchmarks.fit_memory " + " ".join(argv)
    data_parent = args.data_dir
    if data_parent is not None:
        data_parent.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="ssfx-fit-memory-", dir=data_parent))
    rows: list[dict] = []
    load_start = os.getloadavg()[0]
    try:
        # The dataset is made in a child too: this process stays small (a
        # fork copies its memory, which would count in a child's ru_maxrss
        # until the child execs) and imports no jax.
        t0 = time.perf_counter()
        made = _make_data_child(
            root,
            {
                "root": str(root / "data"),
                "effect": args.effect,
                "frames": args.frames,
                "val_frames": args.val_frames,
                "width": width,
                "height": height,
                "radii": radii,
                "base_frames": args.base_frames,
            },
        )
        facts, machine = made["facts"], made["machine"]
        facts["make_s"] = time.perf_counter() - t0
        machine.update(
            {
                "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                "load_start": load_start,
                "mem_total_bytes": _mem_total(),
                "effect": args.effect,
                "steps": args.steps,
                "bar_gib": bar,
            }
        )
        print(
            f"dataset: {facts['frames']} + {facts['val_frames']} frames at "
            f"{width}x{height} in {root} ({facts['disk_bytes'] / MiB:.1f} MiB on "
            f"disk, {facts['make_s']:.1f} s)",
            flush=True,
        )
        for name in configs:
            spec = {
                "config": name,
                "data": str(root / "data"),
                "effect": args.effect,
                "steps": args.steps,
                "batch": args.batch,
                "subsample": args.subsample,
            }
            source = _CONFIGS[name]["source"]
            if source == "memory":
                need, have = _in_memory_estimate(facts), _mem_available()
                if need > 0.9 * have:
                    rows.append(
                        {
                            "config": name,
                            "status": "skipped",
                            "error": f"needs about {need / GiB:.1f} GiB, "
                            f"{have / GiB:.1f} GiB available",
                        }
                    )
                    print(f"{name}: skipped ({rows[-1]['error']})", flush=True)
                    continue
            print(f"{name}: running", flush=True)
            row = run_config(spec, root)
            if row["status"] == "ok":
                row["peak_kib"] = max(row["maxrss_kib"], row.get("hwm_kib", 0))
                over = _gib(row["peak_kib"]) > bar
                if source is None:
                    row["verdict"] = "floor"
                elif source == "stream":
                    row["verdict"] = "FAIL" if over else "ok"
                else:
                    row["verdict"] = "over (baseline)" if over else "under (baseline)"
                print(
                    f"{name}: peak {_gib(row['peak_kib']):.2f} GiB, "
                    f"{row['wall_s']:.1f} s, {row['verdict']}",
                    flush=True,
                )
            else:
                print(f"{name}: {row['status']} ({row.get('error')})", flush=True)
            rows.append(row)
    finally:
        if args.keep:
            print(f"kept the dataset in {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    machine["load_end"] = os.getloadavg()[0]

    md = markdown(rows, facts, machine, command.strip())
    print()
    print(md)
    report = {
        "command": command.strip(),
        "machine": machine,
        "dataset": facts,
        "bar_gib": bar,
        "results": rows,
    }
    from .run import write_results

    json_path, md_path = write_results(args.out, "fit-memory", report, md)
    print(f"Wrote {json_path} and {md_path}")
    failed = [r for r in rows if r["status"] == "error" or r.get("verdict") == "FAIL"]
    if failed:
        print("FAIL: " + ", ".join(r["config"] for r in failed))
    return 1 if failed else 0


def _mem_total() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) * 1024
    return 0


if __name__ == "__main__":
    sys.exit(main())
