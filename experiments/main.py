"""The main job: render the built-in scenes and run ssfx on every frame.

    python -m experiments.main --out out/demo      (what `make demo` runs)

1. Renders every built-in scene, and `--family-count` scenes of each procedural
   scene family, with Mitsuba (`data_gen`) as datasets on Ray
   (`data_gen.dataset`, an embedded local cluster): G-buffer, path-traced
   beauty, ray-traced AO and the references the fits need, per frame. Finished
   frames are skipped, so an interrupted run resumes.
2. Loads each frame back through `ssfx.io` and checks the camera model on real
   data: the position AOV reprojected through `Camera` must land on the pixel
   centres, and positions rebuilt from `view_z` alone must match the AOV.
3. For multi-frame scenes, warps the previous frame's beauty into the current
   one with motion vectors derived from depth and the two cameras (the
   reprojection TAA is built on) and measures how much closer it gets than
   taking the previous frame as it is.
4. Runs the screen-space AO effects (SSAO, HBAO, GTAO, SAO) at their default
   parameters on every scene's first frame and scores them against the
   ray-traced ambient visibility rendered with the same definition (MSE beside
   the reference's noise floor, bias and SSIM over surface pixels, per reference
   radius); writes an image per built-in scene and a table per family.
5. Fits every effect that has a fitting task and a plan (`experiments/fitting.py`)
   on a train split of the scenes, by a gradient solver and by the XeGTAO-style
   grid search, and evaluates both against the defaults on held-out scenes;
   one report per effect under `fit/<effect>/`.
6. Writes `report.md`, `summary.json` and `contact_sheet.png` under `--out` and
   prints where they are.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import ssfx
import ssfx.frames
import ssfx.io
from ssfx import tasks

from . import fitting

DEFAULT_RESOLUTION = (128, 96)
DEFAULT_SPP = 64
AO_RADII = (0.25, 0.5, 1.0)
AO_SPP = 256
#: The AO effects of the task table (the tasks with a `radius` input).
AO_METHODS = tuple(n for n, t in tasks.TASKS.items() if "radius" in t.options)


def _parse_args(argv):
    parser = argparse.ArgumentParser(
        prog="python -m experiments.main", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--out", type=Path, default=Path("out/demo"), help="output folder"
    )
    parser.add_argument(
        "--res", default="x".join(map(str, DEFAULT_RESOLUTION)), help="WxH"
    )
    parser.add_argument(
        "--spp", type=int, default=DEFAULT_SPP, help="beauty samples per pixel"
    )
    parser.add_argument(
        "--scenes", default="all", help="comma-separated built-ins, or all"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--family-count",
        type=int,
        default=3,
        help="scenes per scene family in the family dataset (0: none)",
    )
    parser.add_argument(
        "--force", action="store_true", help="re-render frames made with other settings"
    )
    parser.add_argument(
        "--fit",
        default="all",
        help="effects to fit (comma-separated tasks, 'all' or 'none')",
    )
    return parser.parse_args(argv)


@jax.jit
def _camera_check(gbuffer: ssfx.GBuffer, camera: ssfx.Camera):
    """Max reprojection error (px) and max relative position error (covered pixels)."""
    covered = ~gbuffer.sky
    xy, _ = camera.project(gbuffer.position)
    reproj = jnp.max(
        jnp.where(covered[..., None], jnp.abs(xy - camera.pixel_centers()), 0.0)
    )
    rebuilt = camera.position_from_view_z(gbuffer.finite_view_z())
    scale = jnp.maximum(
        jnp.linalg.norm(gbuffer.position - camera.origin, axis=-1), 1e-6
    )
    rel = jnp.linalg.norm(rebuilt - gbuffer.position, axis=-1) / scale
    return reproj, jnp.max(jnp.where(covered, rel, 0.0))


@jax.jit
def _warp_error(beauty, prev_beauty, gbuffer, camera, prev_camera):
    """Mean |current - warped previous| vs |current - previous| on valid pixels."""
    motion = camera.motion_vectors(gbuffer.finite_view_z(), prev_camera)
    warped, valid = ssfx.fetch_bilinear(
        prev_beauty, camera.pixel_centers() + motion, border="zero"
    )
    keep = (valid > 0.999) & ~gbuffer.sky
    n = jnp.maximum(jnp.sum(keep), 1)
    warp = jnp.sum(jnp.where(keep[..., None], jnp.abs(warped - beauty), 0.0)) / (3 * n)
    still = jnp.sum(jnp.where(keep[..., None], jnp.abs(prev_beauty - beauty), 0.0)) / (
        3 * n
    )
    return warp, still, jnp.mean(keep)


def _contact_sheet(frame_dirs: list[Path], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage.io import imread

    kinds = ("beauty", "normal", "depth")
    fig, axes = plt.subplots(
        len(frame_dirs), 3, figsize=(7.5, 2.1 * len(frame_dirs)), squeeze=False
    )
    for row, frame in zip(axes, frame_dirs, strict=True):
        for ax, kind in zip(row, kinds, strict=True):
            preview = frame / f"preview_{kind}.png"
            if preview.exists():
                ax.imshow(imread(preview))
            ax.set_xticks([])
            ax.set_yticks([])
        row[0].set_ylabel(frame.parent.name, fontsize=8)
    for ax, kind in zip(axes[0], kinds, strict=True):
        ax.set_title(kind, fontsize=9)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def _evaluate_ao(frames: list[Path], out: Path | None) -> list[dict]:
    """Each AO method at default parameters vs the ray-traced AV, per radius.

    Rows hold the MSE over surface pixels, its noise floor (the mean squared
    standard error of the reference: what a perfect effect would score), the
    mean bias and SSIM. With `out`, one figure per frame goes there.
    """
    from skimage.metrics import structural_similarity

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    rows = []
    for folder in frames:
        frame = ssfx.frames.read_frame(folder)
        covered = np.asarray(~frame.gbuffer.sky)
        references = {r: frame.ao(r) for r in frame.ao_radii()}
        maps = {}
        meta = frame.meta
        for radius, (reference, stderr) in references.items():
            floor = float(np.mean(np.asarray(stderr)[covered] ** 2))
            for method in AO_METHODS:
                task = tasks.get_task(method)
                started = time.perf_counter()
                inputs = task.inputs(frame, radius=radius)
                av = np.asarray(task.outputs(task.params(), inputs)[0])
                seconds = time.perf_counter() - started
                err = (av - reference)[covered]
                ssim = structural_similarity(
                    np.where(covered, av, 1.0),
                    np.where(covered, reference, 1.0),
                    data_range=1.0,
                )
                rows.append(
                    {
                        "scene": folder.parent.name,
                        "family": meta.get("family"),
                        "radius": radius,
                        "method": method,
                        "mse": float(np.mean(err**2)) if err.size else 0.0,
                        "noise_floor": floor,
                        "bias": float(np.mean(err)) if err.size else 0.0,
                        "ssim": float(ssim),
                        "seconds": seconds,
                    }
                )
                maps[(radius, method)] = av
        if out is not None:
            name = folder.parent.name
            _ao_figure(name, references, maps, out / f"{name}.png")
    return rows


def _by_family(rows: list[dict]) -> list[dict]:
    """Mean MSE, noise floor and bias per (family, radius, method)."""
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        family = r["family"] or r["scene"].rsplit("-", 1)[0]
        cells.setdefault((family, r["radius"], r["method"]), []).append(r)
    return [
        {
            "family": family,
            "radius": radius,
            "method": method,
            "scenes": len(group),
            **{
                key: float(np.mean([g[key] for g in group]))
                for key in ("mse", "noise_floor", "bias", "ssim")
            },
        }
        for (family, radius, method), group in sorted(cells.items())
    ]


def _ao_figure(scene: str, references: dict, maps: dict, path: Path) -> None:
    """Rows: radii. Columns: reference, each method, each method's signed error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    radii = list(references)
    cols = 1 + 2 * len(AO_METHODS)
    fig, axes = plt.subplots(
        len(radii),
        cols,
        figsize=(1.7 * cols + 0.8, 1.45 * len(radii) + 0.4),
        squeeze=False,
        layout="constrained",
    )
    for row, radius in zip(axes, radii, strict=True):
        reference = references[radius][0]
        row[0].imshow(reference, cmap="gray", vmin=0, vmax=1)
        row[0].set_ylabel(f"R = {radius:g}", fontsize=8)
        for k, method in enumerate(AO_METHODS):
            av = maps[(radius, method)]
            row[1 + k].imshow(av, cmap="gray", vmin=0, vmax=1)
            err = row[1 + len(AO_METHODS) + k].imshow(
                av - reference, cmap="coolwarm", vmin=-0.5, vmax=0.5
            )
    titles = ("ray traced", *AO_METHODS, *(f"{m} - ref" for m in AO_METHODS))
    for ax, title in zip(axes[0], titles, strict=True):
        ax.set_title(title, fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(err, ax=axes, shrink=0.7, label="effect - reference")
    fig.suptitle(f"{scene}: ambient visibility at default parameters", fontsize=9)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _render(
    names, out: Path, resolution, args, extra_refs, frame_counts
) -> tuple[dict[str, list[Path]], list[Path]]:
    """Render the built-in scenes and the family scenes as datasets on Ray.

    One pool of workers (an embedded local Ray cluster) serves every dataset.
    A dataset has one set of references, so the built-ins go into two:
    `scenes/` with every reference their fits need, and `scenes_dof/` for the
    scenes whose fits need the thin-lens reference (only scenes with
    thin-lens settings have one). Scenes whose fits need a sequence get that
    many frames, the others their own count. `families/` holds
    `--family-count` scenes of each family, one frame, beauty + AO.

    **Returns:** the built-ins' frame folders by scene, and the family frames.
    """
    import data_gen
    from data_gen import _ray, dataset

    datasets: dict[str, list[str]] = {}
    for name in names:
        folder = "scenes_dof" if "dof" in extra_refs.get(name, set()) else "scenes"
        datasets.setdefault(folder, []).append(name)
    common = {
        "resolution": resolution,
        "spp": args.spp,
        "seed": args.seed,
        "ao": {"radii": AO_RADII, "spp": AO_SPP},
        "force": args.force,
    }
    family_frames: list[Path] = []
    frames_by_scene: dict[str, list[Path]] = {}
    with _ray.FramePool() as pool:
        for folder, group in datasets.items():
            wanted = {"beauty", "ao"}.union(*(extra_refs.get(n, set()) for n in group))
            refs = tuple(r for r in data_gen.REFS if r in wanted)
            print(
                f"[ssfx demo] rendering {', '.join(group)} at {resolution[0]}x"
                f"{resolution[1]}, {args.spp} spp, refs {','.join(refs)}, AO radii "
                f"{AO_RADII} at {AO_SPP} spp -> {out / folder} ({pool.describe()})"
            )
            by_count: dict[int | None, list[str]] = {}
            for name in group:
                by_count.setdefault(frame_counts.get(name), []).append(name)
            for frames, scenes in by_count.items():
                _made(
                    dataset.make_dataset(
                        out / folder,
                        scenes=scenes,
                        frames=frames,
                        refs=refs,
                        pool=pool,
                        **common,
                    )
                )
            for path in ssfx.frames.dataset_frames(out / folder):
                if path.parent.name in group:
                    frames_by_scene.setdefault(path.parent.name, []).append(path)
        if args.family_count:
            scenes = dataset.family_scene_names(
                "all", count=args.family_count, seed=args.seed
            )
            family_dir = out / "families"
            print(
                f"[ssfx demo] rendering {len(scenes)} family scenes "
                f"({args.family_count} per family, beauty and AO) -> {family_dir}"
            )
            _made(
                dataset.make_dataset(
                    family_dir,
                    scenes=scenes,
                    frames=1,
                    refs=("beauty", "ao"),
                    pool=pool,
                    **common,
                )
            )
            family_frames = [
                p
                for p in ssfx.frames.dataset_frames(family_dir)
                if p.parent.name in scenes
            ]
    return {n: frames_by_scene[n] for n in names}, family_frames


def _evaluate_presets(dataset_dir: Path) -> list[dict]:
    """The shipped presets (`ssfx.presets`) against the defaults on the family
    dataset's test split: MSE over surface pixels, every sample (frame x
    radius), beside the test MSE each preset recorded when it was fitted (the
    same scenes when this run made the dataset the preset was fitted on)."""
    import ssfx.fit as F
    import ssfx.presets

    try:
        folders = ssfx.frames.dataset_frames(dataset_dir, "test")
    except ssfx.frames.FrameError:
        return []
    rows = []
    for name in ssfx.presets.available():
        task = tasks.get_task(name)
        samples = F.load_frames(task, folders)
        params, _ = ssfx.presets.load(name)
        mse = {}
        for which, p in (("defaults", task.params()), ("preset", params)):
            got = F.evaluate(task, p, samples, metrics=("mse",))
            mse[which] = float(np.mean([r["mse"] for r in got.values()]))
        info = ssfx.presets.info(name)
        rows.append({
            "task": name,
            "samples": len(samples),
            **mse,
            "recorded": info["scores"]["test"],
            "recorded_dataset": info["dataset"]["path"],
        })  # fmt: skip
    return rows


def _made(result) -> None:
    if not result.ok:
        raise RuntimeError(result.error_summary())


def main(argv=None) -> int:
    args = _parse_args(argv)
    import data_gen  # the only Mitsuba client; imported here, not by ssfx

    try:
        width, height = (int(v) for v in args.res.lower().split("x"))
    except ValueError:
        print(f"error: --res must look like 128x96, got {args.res!r}", file=sys.stderr)
        return 2
    names = (
        list(data_gen.list_scenes()) if args.scenes == "all" else args.scenes.split(",")
    )
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    planned = fitting.planned_tasks()
    fit_tasks = (
        planned
        if args.fit == "all"
        else []
        if args.fit == "none"
        else [t.strip() for t in args.fit.split(",") if t.strip()]
    )
    unknown = [t for t in fit_tasks if t not in planned]
    if unknown:
        print(
            f"error: --fit: no plan for {', '.join(unknown)} (planned: "
            f"{', '.join(planned)})",
            file=sys.stderr,
        )
        return 2
    if args.scenes != "all":
        fit_tasks = [
            t
            for t in fit_tasks
            if set(fitting.PLAN[t].train + fitting.PLAN[t].heldout) <= set(names)
        ]
    started = time.perf_counter()
    try:
        frames_by_scene, family_frames = _render(
            names,
            out,
            (width, height),
            args,
            fitting.scene_refs(fit_tasks),
            fitting.scene_frames(fit_tasks),
        )
    except data_gen.FrameConflictError as e:
        print(f"error: {e}", file=sys.stderr)
        print(f"error: rerun with --force or another --out than {out}", file=sys.stderr)
        return 2
    render_s = time.perf_counter() - started

    rows = []
    for name, frames in frames_by_scene.items():
        previous = None
        for folder in frames:
            frame = ssfx.frames.read_frame(folder)
            gbuffer, camera = frame.gbuffer, frame.camera
            beauty = jnp.asarray(frame.color("beauty"))
            reproj_px, pos_rel = (float(v) for v in _camera_check(gbuffer, camera))
            meta = frame.meta
            row = {
                "scene": name,
                "frame": folder.name,
                "variant": meta.get("variant"),
                "coverage": float(jnp.mean(gbuffer.coverage)),
                "view_z_range": [
                    float(jnp.min(gbuffer.finite_view_z())),
                    float(jnp.max(gbuffer.finite_view_z())),
                ],
                "reprojection_max_px": reproj_px,
                "position_from_view_z_max_rel": pos_rel,
            }
            if previous is not None:
                prev_beauty, prev_camera = previous
                warp, still, frac = _warp_error(
                    beauty, prev_beauty, gbuffer, camera, prev_camera
                )
                row["warp_mae"] = float(warp)
                row["no_warp_mae"] = float(still)
                row["warp_valid_fraction"] = float(frac)
            rows.append(row)
            previous = (beauty, camera)
    ao_rows = _evaluate_ao(
        [frames[0] for frames in frames_by_scene.values()], out / "ao"
    )
    family_ao = _evaluate_ao(family_frames, None)
    presets = _evaluate_presets(out / "families") if family_frames else []
    all_frames = [f for frames in frames_by_scene.values() for f in frames]
    _contact_sheet(
        [frames[0] for frames in frames_by_scene.values()], out / "contact_sheet.png"
    )
    fit_rows = []
    for task in fit_tasks:
        print(f"[ssfx demo] fitting {task}")
        row = fitting.fit_task(task, frames_by_scene, out / "fit")
        g = row["fitted"]
        print(
            f"[ssfx demo]   {task}: held-out loss {row['defaults']['heldout']:.4g} "
            f"(defaults) -> {g['heldout']:.4g} ({g['solver']}, "
            f"{g['effect_evaluations']} effect evaluations, {g['seconds']:.0f} s)"
            + (
                f"; grid {row['grid']['heldout']:.4g} "
                f"({row['grid']['effect_evaluations']} evaluations, "
                f"{row['grid']['seconds']:.0f} s)"
                if "grid" in row
                else ""
            )
        )
        fit_rows.append(row)
    total_s = time.perf_counter() - started

    summary = {
        "resolution": [width, height],
        "spp": args.spp,
        "seed": args.seed,
        "frames": len(all_frames),
        "render_seconds": render_s,
        "total_seconds": total_s,
        "jax_backend": jax.default_backend(),
        "rows": rows,
        "ao": ao_rows,
        "families": {
            "count": args.family_count,
            "frames": [str(p.relative_to(out)) for p in family_frames],
            "ao": family_ao,
            "ao_by_family": _by_family(family_ao),
            "presets": presets,
        },
        "fit": fit_rows,
    }
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2))
    _write_atomic(out / "report.md", _report(summary, out))
    print(
        f"[ssfx demo] {len(all_frames)} frames of the built-ins and "
        f"{len(family_frames)} of the families in {total_s:.1f} s "
        f"(rendering {render_s:.1f} s)"
    )
    print(f"[ssfx demo] report: {(out / 'report.md').resolve()}")
    return 0


def _report(summary: dict, out: Path) -> str:
    w, h = summary["resolution"]
    lines = [
        "# ssfx demo report",
        "",
        f"{summary['frames']} frames of the built-in scenes and "
        f"{len(summary['families']['frames'])} of the scene families at {w}x{h}, "
        f"{summary['spp']} spp, seed {summary['seed']}; rendering "
        f"{summary['render_seconds']:.1f} s, total {summary['total_seconds']:.1f} s "
        f"(JAX on {summary['jax_backend']}).",
        "",
        "![previews](contact_sheet.png)",
        "",
        "## Camera model on rendered data",
        "",
        "Max distance between Mitsuba's position AOV projected through `ssfx.Camera`",
        "and the pixel centres, and max relative error of positions rebuilt from",
        "`view_z` alone.",
        "",
        "| scene | frame | variant | coverage | view_z range | reprojection max (px) "
        "| position from view_z (rel) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary["rows"]:
        lo, hi = r["view_z_range"]
        lines.append(
            f"| {r['scene']} | {r['frame']} | {r['variant']} | {r['coverage']:.2f} | "
            f"{lo:.2f} - {hi:.2f} | {r['reprojection_max_px']:.2e} | "
            f"{r['position_from_view_z_max_rel']:.2e} |"
        )
    warped = [r for r in summary["rows"] if "warp_mae" in r]
    if warped:
        lines += [
            "",
            "## Reprojection of the previous frame",
            "",
            "Mean absolute error against the current beauty of the previous beauty",
            "warped with motion vectors from depth and the two cameras, and of the",
            "previous beauty as it is (valid, on-screen pixels; moving objects and",
            "disocclusions are included and keep the warped error above zero).",
            "",
            "| scene | frame | warped MAE | unwarped MAE | valid fraction |",
            "|---|---|---|---|---|",
        ]
        for r in warped:
            lines.append(
                f"| {r['scene']} | {r['frame']} | {r['warp_mae']:.4f} | "
                f"{r['no_warp_mae']:.4f} | {r['warp_valid_fraction']:.2f} |"
            )
    if summary.get("ao"):
        lines += [
            "",
            "## Screen-space AO vs ray-traced ambient visibility",
            "",
            "Default parameters of each method with its radius set to the",
            "reference radius; MSE and mean bias (effect - reference) over surface",
            "pixels, SSIM over the image (sky = 1). References: "
            f"{AO_SPP} spp, constant falloff. Images: `ao/<scene>.png`.",
            "",
            "| scene | radius | method | MSE | bias | SSIM | time (s, incl. compile) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in summary["ao"]:
            lines.append(
                f"| {r['scene']} | {r['radius']:g} | {r['method']} | {r['mse']:.4f} | "
                f"{r['bias']:+.3f} | {r['ssim']:.3f} | {r['seconds']:.2f} |"
            )
    by_family = (summary.get("families") or {}).get("ao_by_family")
    if by_family:
        lines += _family_lines(summary["families"])
    presets = (summary.get("families") or {}).get("presets")
    if presets:
        lines += _preset_lines(presets)
    if summary.get("fit"):
        lines += ["", *fitting.report_lines(summary["fit"], out)]
    return "\n".join(lines) + "\n"


def _family_lines(families: dict) -> list[str]:
    rows = families["ao_by_family"]
    methods = [m for m in AO_METHODS if any(r["method"] == m for r in rows)]
    cells = {(r["family"], r["radius"], r["method"]): r for r in rows}
    keys = list(dict.fromkeys((r["family"], r["radius"]) for r in rows))
    lines = [
        "",
        "## Screen-space AO on the scene families",
        "",
        f"Scenes per family: {families['count']} (`families/`, one frame each); "
        "default parameters, the radius set to the reference radius. MSE over "
        "surface pixels, averaged over the family's scenes; the noise floor is "
        "the mean squared standard error of the reference (what an exact effect "
        "would score), so MSE minus floor is the effect's own error.",
        "",
        "| family | R | noise floor | " + " | ".join(methods) + " |",
        "|---|---|---|" + "---|" * len(methods),
    ]
    for family, radius in keys:
        floor = cells[(family, radius, methods[0])]["noise_floor"]
        lines.append(
            f"| {family} | {radius:g} | {floor:.5f} | "
            + " | ".join(f"{cells[(family, radius, m)]['mse']:.4f}" for m in methods)
            + " |"
        )
    return lines


def _preset_lines(rows: list[dict]) -> list[str]:
    lines = [
        "",
        "## Shipped presets on the families' test split",
        "",
        "`ssfx.presets` (`Params.fitted()`): fitted on the train split of a "
        "family dataset made as this one is (`python -m experiments.presets`). "
        "MSE over surface pixels, mean over the test split's samples (frame x "
        "radius); *recorded* is the test MSE the preset's file holds.",
        "",
        "| effect | samples | defaults MSE | preset MSE | cut "
        "| recorded defaults / preset |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        cut = 1 - r["preset"] / r["defaults"] if r["defaults"] > 0 else float("nan")
        rec = r["recorded"]
        lines.append(
            f"| {r['task']} | {r['samples']} | {r['defaults']:.5f} | "
            f"{r['preset']:.5f} | {cut:+.1%} | {rec['defaults']['mse']:.5f} / "
            f"{rec['fitted']['mse']:.5f} |"
        )
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
