"""Draw the figures of docs/conventions.md and docs/ao.md into docs/figures/.

    .venv/bin/python docs/figures/make_figures.py

- `camera_space.png`: ssfx (OpenEXR) camera space next to Mitsuba's, and the
  pixel grid with its centres, NDC corners and a jitter offset (a diagram).
- `projection.png`: computed with ssfx itself: a world-space grid and a cube
  projected by `Camera.project`, and the motion vectors `Camera.motion_vectors`
  gives for a sideways camera move over a ground plane.
- `ao_sao.png` (docs/ao.md): the four AO effects at their defaults on the
  committed 48x36 reference frames (`tests/references/{crease,mirror}`), next
  to the ray-traced ambient visibility, and SAO minus the reference.
- `ao_gtao_denoise.png` (docs/ao.md, "GTAO's denoiser"): crops of GTAO without
  and with its depth-aware denoiser (`GTAOConfig.denoise_passes` 0 and the
  default) on the committed references, each minus the ray-traced AV, with
  the MSE over all surface pixels of the frame in the titles.

- `shade.png` (docs/shading.md): `ssfx.shade` on the committed `lights`
  frame next to Mitsuba's direct light, with ray-traced visibility and with
  shadow maps, the differences, and the light-list lengths of tiled and
  clustered culling for 256 bounded lights scattered over the frame.

`python docs/figures/make_figures.py NAME.png ...` draws only those.

Deterministic; each PNG is well under 200 KB.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import FancyArrowPatch, Rectangle  # noqa: E402

from ssfx import Camera, ao  # noqa: E402
from ssfx.frames import ao_layers, read_frame  # noqa: E402

HERE = Path(__file__).resolve().parent
DPI = 110
# No timestamps in the PNG metadata: rerunning the script gives the same bytes.
PNG_META = {"Software": None}


def _arrow(ax, start, end, color, text, text_offset=(0, 0), **kw):
    ax.add_patch(
        FancyArrowPatch(
            start,
            end,
            arrowstyle="-|>",
            mutation_scale=14,
            lw=2,
            color=color,
            **kw,
        )
    )
    ax.annotate(
        text,
        end,
        xytext=text_offset,
        textcoords="offset points",
        color=color,
        fontsize=11,
        ha="center",
        va="center",
    )


def _camera_panel(ax, title, x_sign):
    """A camera looking into the page: x and y in the image plane, z into it."""
    ax.set_title(title, fontsize=11)
    ax.set_xlim(-1.6, 1.6)
    ax.set_ylim(-1.35, 1.45)
    ax.set_aspect("equal")
    ax.axis("off")
    # The image plane as seen from behind the camera (the viewer's side).
    ax.add_patch(Rectangle((-1.2, -0.8), 2.4, 1.6, fill=False, lw=1, color="0.6"))
    ax.text(-1.15, 0.72, "image (as seen)", fontsize=8, color="0.5", va="top")
    o = (0.0, 0.0)
    _arrow(ax, o, (0.95 * x_sign, 0.0), "tab:red", "+x", (12 * x_sign, 0))
    _arrow(ax, o, (0.0, 0.75), "tab:green", "+y", (0, 9))
    # +z points away from the viewer, into the scene: drawn as a circled cross.
    ax.plot(*o, marker="o", ms=13, mfc="white", mec="tab:blue", mew=2)
    ax.plot(*o, marker="x", ms=8, color="tab:blue", mew=2)
    ax.annotate(
        "+z forward\n(into the page)",
        o,
        xytext=(-22, -24),
        textcoords="offset points",
        color="tab:blue",
        fontsize=9,
        ha="center",
        va="top",
    )


def _pixel_panel(ax):
    w, h = 4, 3
    ax.set_title("pixel coordinates, NDC and jitter", fontsize=11)
    ax.set_xlim(-0.9, w + 0.9)
    ax.set_ylim(h + 0.9, -0.9)  # rows go down
    ax.set_aspect("equal")
    ax.axis("off")
    for i in range(h):
        for j in range(w):
            ax.add_patch(
                Rectangle((j, i), 1, 1, fill=False, lw=1, color="0.55", zorder=1)
            )
            ax.plot(j + 0.5, i + 0.5, "k.", ms=5, zorder=3)
    ax.text(
        1.5,
        1.62,
        "row 1, col 1\ncentre (1.5, 1.5)",
        fontsize=7.5,
        ha="center",
        va="top",
        zorder=4,
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1},
    )
    ax.add_patch(
        Rectangle((1, 1), 1, 1, fill=True, color="tab:orange", alpha=0.25, zorder=0)
    )
    # Axes of pixel_xy from the top-left image corner.
    _arrow(ax, (0, 0), (w + 0.6, 0), "tab:red", "x (col)", (4, -10))
    _arrow(ax, (0, 0), (0, h + 0.6), "tab:green", "y (row)", (-20, 0))
    ax.annotate(
        "(0, 0)\nNDC (0, 0)", (0, 0), xytext=(-10, 14), textcoords="offset points",
        fontsize=8, ha="center", va="bottom",
    )  # fmt: skip
    ax.annotate(
        f"({w}, {h}) = (W, H)\nNDC (1, 1)", (w, h), xytext=(2, -14),
        textcoords="offset points", fontsize=8, ha="left", va="top",
    )  # fmt: skip
    # Jitter: the jittered pixel centre sees the unjittered image at centre + jitter.
    c = np.array([3.5, 2.5])
    jit = np.array([0.3, -0.25])
    ax.plot(*(c + jit), "o", ms=5, color="tab:purple", zorder=4)
    ax.add_patch(
        FancyArrowPatch(
            c, c + jit, arrowstyle="-|>", mutation_scale=9, lw=1.5,
            color="tab:purple", zorder=4,
        )
    )  # fmt: skip
    ax.text(
        w + 0.1,
        1.95,
        "jitter_px: this centre\nsees the unjittered\nimage at centre +\njitter_px",
        fontsize=7.5,
        color="tab:purple",
        ha="left",
        va="bottom",
    )


def camera_space_figure(path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(11.5, 3.6))
    _camera_panel(axes[0], "ssfx / OpenEXR camera space\n(viewer behind camera)", +1)
    _camera_panel(axes[1], "Mitsuba camera space\n(viewer behind camera)", -1)
    _pixel_panel(axes[2])
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=PNG_META)
    plt.close(fig)


# -- a plot computed with ssfx ------------------------------------------------


def _segments(points: np.ndarray, cam: Camera):
    """Project polyline vertices; split where a vertex is behind the camera."""
    xy, z = cam.project(jnp.asarray(points, jnp.float32))
    xy, z = np.asarray(xy), np.asarray(z)
    return np.where((z > cam.near)[..., None], xy, np.nan)


def _ground_and_sphere_view_z(cam: Camera):
    """View depth of the plane y = 0 and a sphere of radius 0.7 at (0, 0.7, 0)."""
    rays = np.asarray(cam.view_rays(), np.float64)
    origin = np.asarray(cam.origin, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays[..., 1] < 0, -origin[1] / rays[..., 1], np.inf)
    oc = origin - np.array([0.0, 0.7, 0.0])
    b = rays @ oc
    disc = b * b - (oc @ oc - 0.7**2)
    t_sphere = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t = np.minimum(t, np.where(t_sphere > 0, t_sphere, np.inf))
    covered = np.isfinite(t)
    position = origin + np.where(covered, t, 0.0)[..., None] * rays
    view_z = np.asarray(cam.view_z_from_position(jnp.asarray(position, jnp.float32)))
    return np.where(covered, view_z, 1.0), covered


def projection_figure(path: Path) -> None:
    w, h = 320, 200
    cam = Camera.look_at(
        (2.5, 2.0, 4.0), (0.0, 0.4, 0.0), (0.0, 1.0, 0.0),
        fov_x_deg=60.0, width=w, height=h,
    )  # fmt: skip
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.0))

    # (a) A ground grid on y = 0 and a unit cube on it, through Camera.project.
    ax = axes[0]
    t = np.linspace(-3, 3, 61)
    for k in np.arange(-3, 3.01, 0.5):
        for line in (
            np.stack([t, 0 * t, np.full_like(t, k)], -1),
            np.stack([np.full_like(t, k), 0 * t, t], -1),
        ):
            xy = _segments(line, cam)
            ax.plot(xy[:, 0], xy[:, 1], color="0.7", lw=0.8)
    corners = np.array(
        [[x, y, z] for x in (-0.5, 0.5) for y in (0.0, 1.0) for z in (-0.5, 0.5)]
    )
    for a in range(8):
        for b in range(a + 1, 8):
            if np.sum(corners[a] != corners[b]) == 1:
                xy = _segments(np.linspace(corners[a], corners[b], 2), cam)
                ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=1.6)
    axes_world = {"+x world": (1, 0, 0), "+y world": (0, 1, 0), "+z world": (0, 0, 1)}
    origin_xy = np.asarray(cam.project(jnp.zeros(3))[0])
    for (name, d), color in zip(
        axes_world.items(), ("tab:red", "tab:green", "tab:purple"), strict=True
    ):
        tip = np.asarray(cam.project(1.3 * jnp.asarray(d, jnp.float32))[0])
        ax.annotate(
            "", tip, origin_xy, arrowprops={"arrowstyle": "-|>", "color": color}
        )
        ax.text(*tip, name, color=color, fontsize=8)
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=1.5, color="k"))
    ax.set_xlim(-10, w + 10)
    ax.set_ylim(h + 10, -10)
    ax.set_aspect("equal")
    ax.set_xlabel("pixel x (columns)")
    ax.set_ylabel("pixel y (rows, downwards)")
    ax.set_title(f"Camera.project: grid on y = 0 and a unit cube ({w}x{h} image)")

    # (b) Motion vectors over a ground plane and a sphere, sideways camera move.
    ax = axes[1]
    cam_b = Camera.look_at(
        (2.5, 1.2, 4.0), (0.0, 0.7, 0.0), (0.0, 1.0, 0.0),
        fov_x_deg=60.0, width=w, height=h,
    )  # fmt: skip
    previous = Camera.look_at(
        (2.5 - 0.3, 1.2, 4.0), (0.0 - 0.3, 0.7, 0.0), (0.0, 1.0, 0.0),
        fov_x_deg=60.0, width=w, height=h,
    )  # fmt: skip
    view_z, covered = _ground_and_sphere_view_z(cam_b)
    motion = np.asarray(
        cam_b.motion_vectors(jnp.asarray(view_z, jnp.float32), previous)
    )
    centres = np.asarray(cam_b.pixel_centers())
    step = 16
    sl = (slice(step // 2, None, step), slice(step // 2, None, step))
    m = covered[sl]
    ax.imshow(
        np.where(covered, 1.0 / view_z, np.nan)[::4, ::4],  # coarse: small PNG
        extent=(0, w, h, 0),
        cmap="Greys",
        vmin=0.0,
        vmax=1.2 / view_z[covered].min(),
        interpolation="nearest",
    )
    speed = np.linalg.norm(motion, axis=-1)
    q = ax.quiver(
        centres[sl][..., 0][m], centres[sl][..., 1][m],
        motion[sl][..., 0][m], motion[sl][..., 1][m], speed[sl][m],
        angles="xy", scale_units="xy", scale=1.0, cmap="plasma", width=0.005,
    )  # fmt: skip
    fig.colorbar(q, ax=ax, label="|motion| (px)", shrink=0.8)
    ax.text(
        w / 2, 12, "sky: coverage 0, no motion vector", ha="center", fontsize=8,
        color="0.3",
    )  # fmt: skip
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_xlabel("pixel x")
    ax.set_title(
        "Camera.motion_vectors = prev_pixel - pixel\n"
        "previous pose = this one - 0.3 in world x\n(arrows to scale)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=PNG_META)
    plt.close(fig)


# -- ambient occlusion (docs/ao.md) ----------------------------------------------

REFERENCES = HERE.parents[1] / "tests" / "references"
AO_EFFECTS = (
    ("SSAO", ao.ssao, ao.SSAOParams),
    ("HBAO", ao.hbao, ao.HBAOParams),
    ("GTAO", ao.gtao, ao.GTAOParams),
    ("SAO", ao.sao, ao.SAOParams),
)


def ao_sao_figure(path: Path, radius: float = 0.5) -> None:
    """Ray-traced AV, the four effects at their defaults and SAO - reference."""
    scenes = ("crease", "mirror")
    cols = 2 + len(AO_EFFECTS)
    fig, axes = plt.subplots(len(scenes), cols, figsize=(1.9 * cols, 3.3))
    for row, scene in zip(axes, scenes, strict=True):
        frame = read_frame(REFERENCES / scene / "frame_0000")
        reference = frame.image("ao", layer=ao_layers(radius)[0])
        sky = np.asarray(frame.gbuffer.sky)
        maps = [("ray traced", reference)]
        for name, effect, params in AO_EFFECTS:
            av = effect(frame.gbuffer, frame.camera, params(), radius=radius)
            maps.append((name, np.asarray(av)))
        for ax, (name, image) in zip(row, maps, strict=False):
            ax.imshow(image, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            ax.set_title(f"{name}" if scene == scenes[0] else "", fontsize=9)
        diff = np.where(sky, np.nan, maps[-1][1] - reference)
        im = row[-1].imshow(
            diff, cmap="RdBu_r", vmin=-0.3, vmax=0.3, interpolation="nearest"
        )
        row[-1].set_title("SAO - ref" if scene == scenes[0] else "", fontsize=9)
        row[0].set_ylabel(scene, fontsize=9)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.subplots_adjust(left=0.03, right=0.92, top=0.86, bottom=0.03, wspace=0.08)
    fig.colorbar(im, cax=fig.add_axes((0.935, 0.12, 0.01, 0.66)), label="AV error")
    fig.suptitle(
        f"defaults at R = {radius:g} on the committed 48x36 references "
        "(red: too bright)",
        fontsize=9,
    )
    fig.savefig(path, dpi=DPI, metadata=PNG_META)
    plt.close(fig)


#: The crop of each reference frame (rows, columns) the denoiser figure shows.
DENOISE_CROPS = {
    "crease": (slice(4, 32), slice(6, 42)),
    "mirror": (slice(4, 32), slice(6, 42)),
}


def ao_gtao_denoise_figure(path: Path, radius: float = 1.0) -> None:
    """GTAO without and with its denoiser, each minus the reference (crops)."""
    scenes = tuple(DENOISE_CROPS)
    configs = (
        ("no denoiser", ao.GTAOConfig(denoise_passes=0)),
        (f"{ao.GTAOConfig().denoise_passes} passes (default)", ao.GTAOConfig()),
    )
    fig, axes = plt.subplots(len(scenes), 5, figsize=(9.5, 3.6))
    for row, scene in zip(axes, scenes, strict=True):
        frame = read_frame(REFERENCES / scene / "frame_0000")
        reference = frame.image("ao", layer=ao_layers(radius)[0])
        sky = np.asarray(frame.gbuffer.sky)
        crop = DENOISE_CROPS[scene]
        panels = [("ray traced", reference, None)]
        errors = []
        for name, config in configs:
            av = np.asarray(
                ao.gtao(
                    frame.gbuffer, frame.camera, ao.GTAOParams(), radius=radius,
                    config=config,
                )
            )  # fmt: skip
            mse = float(np.square(av - reference)[~sky].mean())
            panels.append((f"{name}\nMSE {mse:.4f}", av, None))
            errors.append((f"{name} - ref", np.where(sky, np.nan, av - reference)))
        for ax, (name, image, _) in zip(row[:3], panels, strict=True):
            ax.imshow(image[crop], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            ax.set_title(name, fontsize=8)
        for ax, (name, diff) in zip(row[3:], errors, strict=True):
            im = ax.imshow(
                diff[crop], cmap="RdBu_r", vmin=-0.3, vmax=0.3,
                interpolation="nearest",
            )  # fmt: skip
            ax.set_title(name, fontsize=8)
        row[0].set_ylabel(scene, fontsize=9)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.subplots_adjust(left=0.03, right=0.91, top=0.84, bottom=0.02, wspace=0.08,
                        hspace=0.35)  # fmt: skip
    fig.colorbar(im, cax=fig.add_axes((0.925, 0.12, 0.01, 0.66)), label="AV error")
    fig.suptitle(
        f"GTAO at its defaults, R = {radius:g}, crops of the committed 48x36 "
        "references (MSE: whole frame, surface pixels; red: too bright)",
        fontsize=9,
    )
    fig.savefig(path, dpi=DPI, metadata=PNG_META)
    plt.close(fig)


def _reinhard(x):
    return np.clip(x / (1.0 + x), 0, 1) ** (1 / 2.2)


def shade_figure(path: Path) -> None:
    """ssfx.shade vs Mitsuba on the lights frame; light-list lengths."""
    from ssfx import shade as S

    frame = read_frame(REFERENCES / "lights" / "frame_0000")
    gb, cam = frame.gbuffer, frame.camera
    emitters = frame.emitters()
    lights = S.Lights.from_emitters(emitters)
    mats = S.Materials.from_records(frame.materials())
    index = S.light_index(emitters)
    direct = frame.direct()
    ref = direct[""]
    traced = {i: jnp.asarray(direct[f"visible_{k}"]) for k, i in index.items()}
    exact = np.asarray(S.shade(gb, cam, lights, mats, visibility=traced))
    params = S.ShadowParams(bias=1.5, pcf_radius=0.0)
    maps = S.group_shadow_maps(frame.shadow_maps(), index)
    mapped = {i: S.shadow_visibility(gb, m, params) for i, m in maps.items()}
    shadowed = np.asarray(S.shade(gb, cam, lights, mats, visibility=mapped))

    # 256 bounded lights over the frame's surfaces, for the light lists.
    rng = np.random.default_rng(0)
    pos = np.asarray(gb.position)[~np.asarray(gb.sky)]
    lo, hi = pos.min(0), pos.max(0)
    many = S.Lights.create(
        points=[
            {"position": rng.uniform(lo, hi), "intensity": 1.0, "radius": 0.6}
            for _ in range(256)
        ]
    )
    tiled = S.light_lists(gb, cam, many, S.ShadeConfig(culling="tiled", tile_px=8,
                                                       max_lights=256))  # fmt: skip
    clustered = S.light_lists(
        gb, cam, many,
        S.ShadeConfig(culling="clustered", tile_px=8, depth_slices=8, max_lights=256),
    )  # fmt: skip

    fig, axes = plt.subplots(2, 4, figsize=(10, 4.6))
    mse_exact = float(np.mean((exact - ref) ** 2))
    mse_maps = float(np.mean((shadowed - ref) ** 2))
    panels = [
        ("Mitsuba direct (ref_direct)", _reinhard(ref), None),
        ("ssfx.shade, ray-traced visibility", _reinhard(exact), None),
        (
            f"|difference| x 1e4\nMSE {mse_exact:.1e}",
            np.abs(exact - ref).max(-1) * 1e4,
            (0, 1),
        ),
        ("ssfx.shade, 128^2 shadow maps", _reinhard(shadowed), None),
    ]
    for ax, (title, image, rng_) in zip(axes[0], panels, strict=True):
        if rng_ is None:
            ax.imshow(image, interpolation="nearest")
        else:
            ax.imshow(
                image, cmap="magma", vmin=rng_[0], vmax=rng_[1], interpolation="nearest"
            )
        ax.set_title(title, fontsize=8)
    diff = (shadowed - ref).sum(-1)
    im = axes[1, 0].imshow(
        diff, cmap="RdBu_r", vmin=-0.5, vmax=0.5, interpolation="nearest"
    )
    axes[1, 0].set_title(
        f"shadow maps - ref (sum of RGB)\nMSE {mse_maps:.1e}", fontsize=8
    )
    fig.colorbar(im, ax=axes[1, 0], fraction=0.046)
    counts_t = np.asarray(tiled.count)
    counts_c = np.asarray(clustered.count).max(-1)
    sl = np.asarray(clustered.count)
    for ax, (title, c) in zip(
        axes[1, 1:3],
        (
            (
                f"tiled: lights per 8x8 tile\n(mean {counts_t.mean():.0f} of 256)",
                counts_t,
            ),
            (
                f"clustered: longest slice list\n(mean list {sl[sl > 0].mean():.0f})",
                counts_c,
            ),
        ),
        strict=True,
    ):
        im = ax.imshow(
            c,
            cmap="viridis",
            vmin=0,
            vmax=max(1, counts_t.max()),
            interpolation="nearest",
        )
        ax.set_title(title, fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.046)
    axes[1, 3].hist(sl[sl > 0].ravel(), bins=30, color="C1", alpha=0.8, label="cluster")
    axes[1, 3].hist(counts_t.ravel(), bins=30, color="C0", alpha=0.6, label="tile")
    axes[1, 3].set_title("list lengths", fontsize=8)
    axes[1, 3].legend(fontsize=7)
    axes[1, 3].tick_params(labelsize=7)
    for ax in list(axes[0]) + list(axes[1, :3]):
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "Deferred shading of the committed 96x72 lights frame (two point lights, a "
        "spot, a sun; diffuse, Cu, plastic)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=PNG_META)
    plt.close(fig)


FIGURES = {
    "camera_space.png": camera_space_figure,
    "projection.png": projection_figure,
    "ao_sao.png": ao_sao_figure,
    "ao_gtao_denoise.png": ao_gtao_denoise_figure,
    "shade.png": shade_figure,
}


def main(names: list[str] | None = None) -> None:
    for name in names or FIGURES:
        draw = FIGURES[name]
        path = HERE / name
        draw(path)
        size_kb = path.stat().st_size / 1024
        assert size_kb < 200, f"{path} is {size_kb:.0f} KB, keep figures < 200 KB"
        print(f"wrote {path} ({size_kb:.0f} KB)")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
