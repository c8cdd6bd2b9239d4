"""G-buffer bit budget: which channel's bits matter for which effect.

    .venv/bin/python -m experiments.gbuffer_budget --out experiments/out/gbuffer_budget
    .venv/bin/python -m experiments.gbuffer_budget --measure-octahedral

Each effect of the task table (SSAO, HBAO, GTAO, SAO at AO radius 0.5; SSR;
DoF; MLAA; deferred shading; the composed frame) runs at its default
parameters and its task's Config on committed frames
(`tests/references/...`), once on the float32 G-buffer and once per
*variant*: the same G-buffer with one channel passed through an
`ssfx.encoding` round trip (encode, decode; jitted), or the whole G-buffer
through `pack_gbuffer`/`unpack_gbuffer`. The error of a variant is the RMSE of
the effect's output against the float32 output, over every pixel and channel
(and, to compare effects, divided by the RMS of the float32 output). Every
effect is deterministic (key 0), so a difference is the quantisation's.

Variants:

- `normal` at 8/10/12/16 octahedral bits per component (shading and
  geometric normal both); `geo_normal` replaced by the shading normal (what a
  layout that stores one normal decodes);
- `depth`: linear fixed point in the camera's `[near, far]`, reversed-Z fixed
  point and reversed-Z float, at 16/24/32 bits, positions rebuilt from the
  decoded depth (`Camera.position_from_view_z`); `position` rebuilt from the
  float32 depth alone;
- `albedo` 8-bit sRGB, `roughness` 8-bit linear;
- `layout`: the `"full"` (16 bytes) and `"compact"` (12 bytes) packings;

and, to compare with, the effect's own sampling noise: its float32 output with
key 1 instead of key 0 (zero for DoF and MLAA, which draw no samples).

Writes `gbuffer_budget.json` (errors per case and variant, the octahedral
error table, the angle between shading and geometric normals of every
committed frame, byte sizes) and `gbuffer_budget.png` to `--out`;
`--figure PATH` copies the figure there too (docs/figures/gbuffer_budget.png).

`--measure-octahedral` prints `ssfx.encoding.OCTAHEDRAL_MAX_ERROR_DEG` as
measured here: the largest round-trip angle over 2**20 points of a Fibonacci
sphere, the 6 axes and 4096 points just either side of the fold.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REFS = ROOT / "tests" / "references"

#: (task name, frame folder under tests/references): the committed frames each
#: effect's reference tests use.
CASES = (
    ("ssao", "crease"),
    ("ssao", "mirror"),
    ("hbao", "crease"),
    ("hbao", "mirror"),
    ("gtao", "crease"),
    ("gtao", "mirror"),
    ("sao", "crease"),
    ("sao", "mirror"),
    ("ssr", "ssr_mirror"),
    ("ssr", "ssr_wall"),
    ("dof", "dof_depth_range"),
    ("mlaa", "aa_thin"),
    ("shade", "lights"),
    ("composite", "lit/clutter-00001-lit"),
    # smooth shading normals up to 17 degrees off the geometric ones: what
    # reusing the shading normal as the geometric normal costs
    ("ssao", "families/terrain"),
    ("hbao", "families/terrain"),
    ("gtao", "families/terrain"),
    ("sao", "families/terrain"),
)
AO_RADIUS = 0.5
NORMAL_BITS = (8, 10, 12, 16)
DEPTH_BITS = (16, 24, 32)
DEPTH_MODES = ("linear", "reversed_fixed", "reversed_float")


def variants() -> list[tuple[str, str]]:
    """`(channel, setting)` of every variant, in the figure's row order."""
    out = [("normal", f"oct{b}") for b in NORMAL_BITS]
    out.append(("geo_normal", "shading normal"))
    out += [("depth", f"{m}{b}") for m in DEPTH_MODES for b in DEPTH_BITS]
    out.append(("position", "from depth"))
    out += [("albedo", "srgb8"), ("roughness", "unorm8")]
    out += [("layout", "full"), ("layout", "compact")]
    return out


def _quantize(gbuffer, camera, channel: str, setting: str):
    """The G-buffer with one channel through its encoding's round trip."""
    import jax.numpy as jnp

    from ssfx import encoding as enc

    cov = ~gbuffer.sky_for(camera)
    cov3 = cov[..., None]

    def rebuilt(view_z):
        covered = jnp.isfinite(view_z) & cov
        p = camera.position_from_view_z(jnp.where(covered, view_z, 1.0))
        return jnp.where(covered[..., None], p, 0.0)

    g = gbuffer
    if channel == "normal":
        bits = int(setting[3:])

        def rt(n):
            code = enc.encode_octahedral(n, bits=bits)
            return jnp.where(cov3, enc.decode_octahedral(code, bits=bits), 0.0)

        return type(g)(
            **{**vars(g), "normal": rt(g.normal), "geo_normal": rt(g.geo_normal)}
        )
    if channel == "geo_normal":
        return type(g)(**{**vars(g), "geo_normal": g.normal})
    if channel == "depth":
        mode, bits = setting.rstrip("0123456789"), int(setting[-2:])
        code = enc.encode_depth(g.view_z, camera, mode=mode, bits=bits)
        z = enc.decode_depth(code, camera, mode=mode, bits=bits)
        return type(g)(**{**vars(g), "view_z": z, "position": rebuilt(z)})
    if channel == "position":
        return type(g)(**{**vars(g), "position": rebuilt(g.view_z)})
    if channel == "albedo":
        return type(g)(
            **{**vars(g), "albedo": enc.decode_srgb(enc.encode_srgb(g.albedo))}
        )
    if channel == "roughness":
        r = enc.decode_unorm(enc.encode_unorm(g.roughness))
        return type(g)(**{**vars(g), "roughness": r})
    if channel == "layout":
        words = enc.pack_gbuffer(g, camera, layout=setting)
        return enc.unpack_gbuffer(words, camera, layout=setting)
    raise ValueError(f"unknown channel {channel!r}")


@functools.cache
def _quantize_jit():
    """`_quantize`, jitted once for every case (frames of one size share its
    compiles; optimisation level 0: the round trips are integer arithmetic
    and a few float operations, compiled 18 times)."""
    import jax

    return jax.jit(
        _quantize,
        static_argnums=(2, 3),
        compiler_options={"xla_backend_optimization_level": 0},
    )


def _with_gbuffer(inputs, gbuffer):
    if isinstance(inputs, dict):
        return {**inputs, "gbuffer": gbuffer}
    if hasattr(inputs, "gbuffer"):  # the shade and composite inputs (modules)
        import equinox as eqx

        return eqx.tree_at(lambda x: x.gbuffer, inputs, gbuffer)
    return (gbuffer, *inputs[1:])  # AO: (gbuffer, camera, radius)


def run_case(task_name: str, folder: str, rows) -> dict:
    """Errors of every variant for one effect on one frame."""
    import equinox as eqx
    import jax

    from ssfx import tasks
    from ssfx.frames import read_frame

    task = tasks.get_task(task_name)
    frame = read_frame(REFS / folder / "frame_0000")
    options = {"radius": AO_RADIUS} if "radius" in task.options else {}
    inputs = task.inputs(frame, **options)
    if isinstance(inputs, dict):
        gbuffer = inputs["gbuffer"]
    else:  # the shade and composite inputs are modules, AO's a tuple
        gbuffer = getattr(inputs, "gbuffer", None) or inputs[0]
    camera = frame.camera
    params = task.params()
    key = jax.random.key(0)
    effect = eqx.filter_jit(lambda x, k: task.run(params, x, task.config, k)[0])
    t0 = time.perf_counter()
    base = np.asarray(effect(inputs, key), np.float64)
    compile_s = time.perf_counter() - t0
    rms = float(np.sqrt(np.mean(base**2)))
    # the effect's own sampling noise: the float32 G-buffer with another key
    # (0 for the deterministic DoF and MLAA)
    other = np.asarray(effect(inputs, jax.random.key(1)), np.float64)
    noise = float(np.sqrt(np.mean((other - base) ** 2)))
    out = {
        "task": task_name,
        "frame": folder,
        "shape": list(gbuffer.shape),
        "output_rms": rms,
        "compile_and_first_run_s": compile_s,
        "noise_key1": {"rmse": noise, "relative_rmse": noise / rms if rms else None},
        "variants": {},
    }
    for channel, setting in rows:
        q = _quantize_jit()(gbuffer, camera, channel, setting)
        img = np.asarray(effect(_with_gbuffer(inputs, q), key), np.float64)
        rmse = float(np.sqrt(np.mean((img - base) ** 2)))
        out["variants"][f"{channel}:{setting}"] = {
            "rmse": rmse,
            "relative_rmse": rmse / rms if rms > 0 else None,
            "max_abs": float(np.max(np.abs(img - base))),
        }
    return out


# -- the octahedral table and the normals' angle ---------------------------------------


def fibonacci_sphere(n: int) -> np.ndarray:
    """`n` nearly uniform unit vectors (float32): the Fibonacci lattice."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1).astype(np.float32)


def measure_octahedral(n: int = 2**20) -> dict[tuple[int, bool], tuple[float, float]]:
    """`{(bits, precise): (max, mean)}` round-trip angle in degrees."""
    import jax

    from ssfx import encoding as enc

    phi = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    fold = [
        np.stack([np.cos(phi), np.sin(phi), np.full_like(phi, s)], -1)
        for s in (1e-4, -1e-4)
    ]
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    v = np.concatenate([fibonacci_sphere(n), *fold, axes]).astype(np.float32)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)

    @jax.jit
    def errors(v):
        out = {}
        for bits in NORMAL_BITS:
            for precise in (False, True):
                code = enc.encode_octahedral(v, bits=bits, precise=precise)
                out[(bits, precise)] = enc.angle_deg(
                    v, enc.decode_octahedral(code, bits=bits)
                )
        return out

    return {k: (float(np.max(a)), float(np.mean(a))) for k, a in errors(v).items()}


#: Depths at which `--measure-encodings` reports the depth error.
DEPTH_SAMPLES = (0.1, 1.0, 10.0, 100.0, 1000.0)


def depth_errors(camera) -> dict[str, dict[str, float]]:
    """Largest measured relative depth error of each mode and bit depth near
    each depth of `DEPTH_SAMPLES` (2001 depths in `[z, 1.05 z]`)."""
    import jax

    from ssfx import encoding as enc

    zs = np.concatenate([np.linspace(z, 1.05 * z, 2001) for z in DEPTH_SAMPLES])
    zs = zs.astype(np.float32)

    @jax.jit
    def run(z, camera):
        out = {}
        for mode in DEPTH_MODES:
            for bits in DEPTH_BITS:
                code = enc.encode_depth(z, camera, mode=mode, bits=bits)
                out[f"{mode}{bits}"] = enc.decode_depth(
                    code, camera, mode=mode, bits=bits
                )
        return out

    out = {}
    for key, decoded in run(zs, camera).items():
        rel = np.abs(np.asarray(decoded, np.float64) - zs) / zs
        out[key] = {
            f"{z:g}": float(rel[i * 2001 : (i + 1) * 2001].max())
            for i, z in enumerate(DEPTH_SAMPLES)
        }
    return out


def layout_errors(folders=("mirror", "crease", "families/terrain")) -> dict:
    """Per-field error of `pack_gbuffer` -> `unpack_gbuffer` on committed frames."""
    from ssfx import encoding as enc
    from ssfx.frames import read_frame

    out = {}
    for folder in folders:
        frame = read_frame(REFS / folder / "frame_0000")
        g, cam = frame.gbuffer, frame.camera
        cov = ~np.asarray(g.sky_for(cam))
        for name in enc.LAYOUTS:
            u = enc.unpack_gbuffer(
                enc.pack_gbuffer(g, cam, layout=name), cam, layout=name
            )
            z = np.asarray(g.view_z)[cov]
            out[f"{folder}:{name}"] = {
                "view_z_max_rel": float(
                    np.max(np.abs(np.asarray(u.view_z)[cov] - z) / z)
                ),
                "position_max": float(
                    np.max(
                        np.linalg.norm(
                            np.asarray(u.position) - np.asarray(g.position), axis=-1
                        )[cov]
                    )
                ),
                "normal_max_deg": float(
                    np.max(np.asarray(enc.angle_deg(u.normal, g.normal))[cov])
                ),
                "geo_normal_max_deg": float(
                    np.max(np.asarray(enc.angle_deg(u.geo_normal, g.geo_normal))[cov])
                ),
                "albedo_max_abs": float(
                    np.max(np.abs(np.asarray(u.albedo) - np.asarray(g.albedo)))
                ),
                "roughness_max_abs": float(
                    np.max(np.abs(np.asarray(u.roughness) - np.asarray(g.roughness)))
                ),
                "material_id_equal": bool(
                    np.array_equal(np.asarray(u.material_id), np.asarray(g.material_id))
                ),
                "coverage_equal": bool(
                    np.array_equal(np.asarray(u.coverage), cov.astype(np.float32))
                ),
            }
    return out


def normal_angles() -> dict[str, dict]:
    """Angle between shading and geometric normal (degrees) of every committed
    frame: what a layout that stores one normal loses."""
    from ssfx import encoding as enc
    from ssfx.frames import read_frame

    out = {}
    for meta in sorted(REFS.rglob("meta.json")):
        frame = read_frame(meta.parent)
        g = frame.gbuffer
        cov = ~np.asarray(g.sky_for(frame.camera))
        a = np.asarray(enc.angle_deg(g.normal, g.geo_normal))[cov]
        out[str(meta.parent.relative_to(REFS))] = {
            "max_deg": float(a.max()) if a.size else 0.0,
            "mean_deg": float(a.mean()) if a.size else 0.0,
            "pixels_over_1deg": int((a > 1.0).sum()),
            "pixels": int(a.size),
        }
    return out


def sizes() -> dict:
    from ssfx import encoding as enc

    px = 1920 * 1080
    out = {"float32": {"bytes_per_pixel": 64, "mb_1080p": 64 * px / 1e6}}
    for name, layout in enc.LAYOUTS.items():
        out[name] = {
            "bytes_per_pixel": layout.bytes_per_pixel,
            "mb_1080p": layout.bytes_per_pixel * px / 1e6,
        }
    return out


# -- figure ----------------------------------------------------------------------------


def figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    cases = results["cases"]
    rows = ["noise: key 1"] + [f"{c}:{s}" for c, s in variants()]
    data = np.array(
        [[c["noise_key1"]["relative_rmse"] or 0.0 for c in cases]]
        + [[c["variants"][r]["relative_rmse"] or 0.0 for c in cases] for r in rows[1:]]
    )
    floor = 1e-6
    shown = np.maximum(data, floor)
    fig, ax = plt.subplots(figsize=(0.62 * len(cases) + 4.5, 0.36 * len(rows) + 2.2))
    im = ax.imshow(
        shown, norm=LogNorm(vmin=floor, vmax=1.0), cmap="magma_r", aspect="auto"
    )
    ax.axhline(0.5, color="white", lw=3)  # the noise row is no quantisation
    ax.set_xticks(range(len(cases)))
    ax.set_xticklabels(
        [f"{c['task']}\n{c['frame']}" for c in cases], rotation=45, ha="right"
    )
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r.replace(":", ": ") for r in rows])
    for i in range(len(rows)):
        for j in range(len(cases)):
            v = data[i, j]
            text = "0" if v == 0 else f"{v:.0e}".replace("e-0", "e-")
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                fontsize=6.5,
                color="white" if shown[i, j] > 3e-3 else "black",
            )
    fig.colorbar(im, ax=ax, label="RMSE / RMS of the float32 output", shrink=0.8)
    ax.set_title(
        "Effect-output error with one G-buffer channel quantised (rows), per "
        "effect and frame\n(top row: the effect's own noise, another random key)",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- main ------------------------------------------------------------------------------


def _machine() -> dict:
    cpu = ""
    try:
        for line in subprocess.run(
            ["lscpu"], capture_output=True, text=True, check=False
        ).stdout.splitlines():
            if line.startswith("Model name:"):
                cpu = line.split(":", 1)[1].strip()
    except OSError:
        pass
    load = (
        Path("/proc/loadavg").read_text().split()[:3]
        if Path("/proc/loadavg").exists()
        else []
    )
    return {"cpu": cpu, "machine": platform.machine(), "loadavg_at_start": load}


def main(argv=None) -> dict | None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "experiments/out/gbuffer_budget"
    )
    parser.add_argument("--figure", type=Path, default=None)
    parser.add_argument("--measure-octahedral", action="store_true")
    parser.add_argument(
        "--measure-encodings",
        action="store_true",
        help="depth errors per mode and bit depth, and per-field errors of the "
        "layouts on committed frames; writes encodings.json to --out",
    )
    parser.add_argument(
        "--only", default=None, help="comma-separated task names (default: all)"
    )
    args = parser.parse_args(argv)
    if args.measure_octahedral:
        table = measure_octahedral()
        print("OCTAHEDRAL_MAX_ERROR_DEG = {")
        for (bits, precise), (mx, _) in sorted(
            table.items(), key=lambda kv: (kv[0][1], kv[0][0])
        ):
            print(f"    ({bits}, {precise}): {mx:.4g},")
        print("}")
        for k, (mx, mean) in sorted(table.items()):
            print(
                f"bits={k[0]:2d} precise={k[1]!s:5}: "
                f"max {mx:.4g} deg, mean {mean:.4g} deg"
            )
        return None
    if args.measure_encodings:
        from ssfx.frames import read_frame

        camera = read_frame(REFS / "mirror" / "frame_0000").camera
        tables = {
            "machine": _machine(),
            "camera": {"near": float(camera.near), "far": float(camera.far)},
            "depth_max_relative_error": depth_errors(camera),
            "layouts": layout_errors(),
        }
        print(json.dumps(tables, indent=1))
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "encodings.json").write_text(json.dumps(tables, indent=1) + "\n")
        return tables
    t0 = time.perf_counter()
    machine = _machine()
    only = set(args.only.split(",")) if args.only else None
    rows = variants()
    cases = []
    for task_name, folder in CASES:
        if only and task_name not in only:
            continue
        t = time.perf_counter()
        case = run_case(task_name, folder, rows)
        case["wall_s"] = time.perf_counter() - t
        cases.append(case)
        worst = max(case["variants"].items(), key=lambda kv: kv[1]["rmse"])
        print(
            f"{task_name:5s} {folder:16s} rms {case['output_rms']:.4g}  worst "
            f"{worst[0]} rmse {worst[1]['rmse']:.3g}  ({case['wall_s']:.1f} s)",
            flush=True,
        )
    octa = measure_octahedral()
    results = {
        "command": "python -m experiments.gbuffer_budget "
        + " ".join(argv if argv is not None else __import__("sys").argv[1:]),
        "machine": machine,
        "ao_radius": AO_RADIUS,
        "variants": [f"{c}:{s}" for c, s in rows],
        "cases": cases,
        "octahedral_deg": {
            f"{b}{'p' if p else ''}": {"max": mx, "mean": mean}
            for (b, p), (mx, mean) in sorted(octa.items())
        },
        "normal_vs_geo_normal_deg": normal_angles(),
        "sizes": sizes(),
    }
    results["wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gbuffer_budget.json").write_text(
        json.dumps(results, indent=1, allow_nan=False) + "\n"
    )
    figure(results, args.out / "gbuffer_budget.png")
    if args.figure:
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "gbuffer_budget.png", args.figure)
    print(f"wrote {args.out} in {results['wall_s']:.0f} s")
    return results


if __name__ == "__main__":
    main()
