"""The direct-light reference and shadow maps (`data_gen.direct`), the `lights`
scene, and the emitter and material tables of `meta.json`.

The committed frame `tests/references/lights/frame_0000/` (96x72, shadow maps
of 128 texels; `gbuffer.exr`, `ref_beauty.exr` at 32 spp in one pass,
`ref_direct.exr`, `shadow_maps.exr`, `meta.json`) is the input of the lighting
pass's tests; it is regenerated with

    .venv/bin/python -m pytest tests/test_data_gen_direct.py --ssfx-regenerate

which renders it as
`ssfx render lights --res 96x72 --spp 32 --passes 1 --refs beauty,direct
--shadow-size 128 --no-previews` does.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import data_gen
import ssfx.io
import ssfx.testing
from data_gen import direct
from data_gen.description import Transform as T
from data_gen.scenes import CameraSpec
from ssfx import frames

pytestmark = pytest.mark.mitsuba

ROOT = os.path.dirname(os.path.dirname(__file__))
REFERENCE = Path(__file__).parent / "references" / "lights" / "frame_0000"
REFERENCE_RESOLUTION = (96, 72)
REFERENCE_SPP = 32
REFERENCE_SHADOW_SIZE = 128


@ssfx.testing.reference(REFERENCE)
def render_lights_reference(target: Path) -> None:
    """The `lights` frame the lighting pass's tests read (~10 s)."""
    with tempfile.TemporaryDirectory() as tmp:
        (frame,) = data_gen.render_scene(
            "lights",
            Path(tmp),
            resolution=REFERENCE_RESOLUTION,
            spp=REFERENCE_SPP,
            passes=1,
            frames=1,
            seed=0,
            progress=False,
            previews=False,
            refs=("beauty", "direct"),
            shadow_size=REFERENCE_SHADOW_SIZE,
        )
        shutil.copytree(frame, target)


# -- helpers ----------------------------------------------------------------


def _light_space(m: dict, p: np.ndarray):
    """`(x, y, z, inside)`: normalised map coordinates of world points `p`."""
    w2l = m["world_to_light"]
    q = p @ w2l[:3, :3].T + w2l[:3, 3]
    z = q[:, 2]
    if m["projection"] == "perspective":
        t = math.tan(m["fov_x"] / 2)
        safe = np.where(z > 1e-9, z, 1.0)
        x, y = q[:, 0] / (safe * t), q[:, 1] / (safe * t)
        inside = (z > 1e-9) & (np.abs(x) < 1) & (np.abs(y) < 1)
    else:
        x, y = q[:, 0] / m["half_width"], q[:, 1] / m["half_height"]
        inside = (z >= 0) & (np.abs(x) < 1) & (np.abs(y) < 1)
    return x, y, z, inside


def _lookup(m: dict, x, y) -> np.ndarray:
    s = m["size"]
    j = np.clip(np.floor((x + 1) / 2 * s).astype(int), 0, s - 1)
    i = np.clip(np.floor((1 - y) / 2 * s).astype(int), 0, s - 1)
    return m["depth"][i, j]


def shadow_test(maps: list[dict], emitter: dict, p: np.ndarray):
    """`(lit, covered)` of world points `p` by one light's shadow maps: a
    nearest-texel depth test with a bias of 5% of the depth plus 2 cm."""
    lit = np.zeros(len(p), bool)
    covered = np.zeros(len(p), bool)
    if emitter["type"] == "point":
        rel = p - np.asarray(emitter["position"])
        axis = np.abs(rel).argmax(-1)
        face = 2 * axis + (np.take_along_axis(rel, axis[:, None], 1)[:, 0] < 0)
    else:
        face = np.zeros(len(p), int)
    for m in maps:
        sel = face == m["face"]
        x, y, z, inside = _light_space(m, p[sel])
        depth = _lookup(m, x, y)
        ok = inside & (z <= depth * 1.05 + 0.02)
        lit[sel] = ok
        covered[sel] = inside
    return lit, covered


def _reconstruct(m: dict) -> tuple[np.ndarray, np.ndarray]:
    """World points of a map's finite texels (and the mask of those texels)."""
    s = m["size"]
    c = (np.arange(s) + 0.5) / s * 2 - 1
    x, y = np.meshgrid(c, -c)
    depth = m["depth"].astype(np.float64)
    hit = np.isfinite(depth)
    if m["projection"] == "perspective":
        t = math.tan(m["fov_x"] / 2)
        local = np.stack([x * t * depth, y * t * depth, depth], -1)
    else:
        local = np.stack([x * m["half_width"], y * m["half_height"], depth], -1)
    w2l = m["world_to_light"]
    rot = w2l[:3, :3]
    origin = -rot.T @ w2l[:3, 3]
    return local[hit] @ rot + origin, hit


# -- the lights scene, rendered once ----------------------------------------


@pytest.fixture(scope="module")
def lights_frame(tmp_path_factory):
    out = tmp_path_factory.mktemp("lights")
    (folder,) = data_gen.render_scene(
        "lights",
        out,
        resolution=(64, 48),
        spp=2,
        passes=1,
        frames=1,
        progress=False,
        previews=False,
        refs=("beauty", "direct"),
        shadow_size=128,
    )
    return frames.read_frame(folder)


def test_lights_frame_has_the_direct_files(lights_frame):
    meta = lights_frame.meta
    assert meta["refs"] == ["beauty", "direct"]
    assert meta["direct"] == {"shadow_size": 128, "version": direct.DIRECT_VERSION}
    for name in ("gbuffer.exr", "ref_direct.exr", "shadow_maps.exr", "meta.json"):
        assert (lights_frame.path / name).is_file(), name
    assert {"ref_direct.exr", "shadow_maps.exr"} <= set(meta["files"])
    assert "direct" in lights_frame.references
    ref = meta["references"]["direct"]
    assert ref["lights"] == [0, 1, 2, 3] and ref["shadow_size"] == 128
    assert len(ref["shadow_layers"]) == 6 + 6 + 1 + 1
    info = ssfx.io.exr_info(lights_frame.path / "ref_direct.exr")
    assert info["camera"] is not None and info["checksum"] == "ok"
    assert info["attributes"]["data_gen.reference"] == "direct"


def test_emitter_table_has_the_documented_fields(lights_frame):
    emitters = lights_frame.emitters()
    assert [e["type"] for e in emitters] == ["point", "point", "spot", "directional"]
    for e in emitters:
        assert e["shadow"] is True
    p0, p1, spot, sun = emitters
    np.testing.assert_allclose(p0["position"], [-1.1, 1.9, 0.9], rtol=1e-6)
    np.testing.assert_allclose(p0["intensity"], [4.0, 3.6, 3.0], rtol=1e-6)
    np.testing.assert_allclose(p1["intensity"], [1.2, 1.6, 2.4], rtol=1e-6)
    np.testing.assert_allclose(spot["position"], [0.9, 2.6, 1.6], rtol=1e-6)
    axis = np.subtract([-0.2, 0.0, -0.5], [0.9, 2.6, 1.6])
    np.testing.assert_allclose(
        spot["direction"], axis / np.linalg.norm(axis), atol=1e-6
    )
    np.testing.assert_allclose(spot["intensity"], [14.0, 12.0, 9.0], rtol=1e-6)
    assert spot["cutoff_angle"] == pytest.approx(math.radians(24.0), rel=1e-6)
    assert spot["beam_width"] == pytest.approx(math.radians(16.0), rel=1e-6)
    d = np.array([0.45, -0.8, -0.4])
    np.testing.assert_allclose(sun["direction"], d / np.linalg.norm(d), atol=1e-6)
    np.testing.assert_allclose(sun["irradiance"], [0.9, 0.95, 1.0], rtol=1e-6)
    # The same list, in the same order, from the loaded scene (what ssfx reads).
    scene, _, _ = data_gen.load_frame("lights", 0, (8, 6))
    assert direct.emitter_table(scene) == emitters


def test_material_shading_table_matches_the_gbuffer(lights_frame):
    materials = {m["shapes"][0]: m for m in lights_frame.materials()}
    assert set(materials) >= {"ball_copper", "box_plastic", "floor", "wall"}
    cu = materials["ball_copper"]["shading"]
    assert cu["model"] == "roughconductor" and cu["distribution"] == "ggx"
    assert cu["alpha"] == pytest.approx(0.3, rel=1e-6)
    assert cu["specular_reflectance"] == [1.0, 1.0, 1.0]
    # Mitsuba's Cu, as the RGB variant evaluates it.
    np.testing.assert_allclose(cu["eta"], [0.2010, 0.9237, 1.1022], atol=1e-3)
    np.testing.assert_allclose(cu["k"], [3.9133, 2.4530, 2.1421], atol=1e-3)
    pl = materials["box_plastic"]["shading"]
    assert pl["model"] == "roughplastic" and pl["distribution"] == "ggx"
    assert pl["alpha"] == pytest.approx(0.2, rel=1e-6)
    assert pl["eta"] == pytest.approx(1.49 / 1.000277, rel=1e-5)
    assert pl["nonlinear"] is False and pl["specular_reflectance"] == [1.0] * 3
    assert materials["floor"]["shading"] == {"model": "diffuse"}
    assert materials["wall"]["shading"] == {"model": "diffuse"}
    # The G-buffer's per-pixel alpha and albedo agree with the table.
    g = lights_frame.gbuffer
    ids = np.asarray(g.material_id)
    rough, albedo = np.asarray(g.roughness), np.asarray(g.albedo)
    cu_id = materials["ball_copper"]["id"]
    pl_id = materials["box_plastic"]["id"]
    assert (ids == cu_id).any() and (ids == pl_id).any()
    np.testing.assert_allclose(rough[ids == cu_id], 0.3, rtol=1e-6)
    assert np.all(albedo[ids == cu_id] == 0)
    np.testing.assert_allclose(rough[ids == pl_id], 0.2, rtol=1e-6)
    np.testing.assert_allclose(
        albedo[ids == pl_id],
        np.broadcast_to([0.15, 0.35, 0.7], albedo[ids == pl_id].shape),
        rtol=1e-5,
    )


def test_direct_layers_add_up(lights_frame):
    layers = lights_frame.direct()
    keys = [0, 1, 2, 3]
    assert set(layers) == {"", "unshadowed"} | {
        n for k in keys for n in frames.direct_layers(k)
    }
    total = np.zeros_like(layers[""])
    unshadowed = np.zeros_like(layers[""])
    for k in keys:
        light, visible = (layers[n] for n in frames.direct_layers(k))
        assert light.shape == (48, 64, 3) and visible.shape == (48, 64)
        assert set(np.unique(visible)) <= {0.0, 1.0}
        assert 0.05 < visible.mean() < 1.0, k  # every light casts a shadow
        total += light * visible[..., None]
        unshadowed += light
    np.testing.assert_array_equal(layers[""], total)
    np.testing.assert_array_equal(layers["unshadowed"], unshadowed)
    sky = np.asarray(lights_frame.gbuffer.coverage) == 0
    assert sky.any()
    for name, value in layers.items():
        assert np.all(value[sky] == 0), name
        assert np.all(np.isfinite(value)) and np.all(value >= 0), name
    assert (layers["unshadowed"] >= layers[""]).all()
    assert layers[""].mean() > 0.05


def test_visibility_agrees_with_the_shadow_maps(lights_frame):
    maps = lights_frame.shadow_maps()
    emitters = lights_frame.emitters()
    layers = lights_frame.direct()
    g = lights_frame.gbuffer
    covered = np.asarray(g.coverage).reshape(-1) > 0
    p = np.asarray(g.position, np.float64).reshape(-1, 3)[covered]
    for k, e in enumerate(emitters):
        own = [m for m in maps if m["light"] == k]
        assert len(own) == (6 if e["type"] == "point" else 1)
        assert [m["face"] for m in own] == list(range(len(own)))
        lit, inside = shadow_test(own, e, p)
        visible = layers[f"visible_{k}"].reshape(-1)[covered] > 0
        assert inside.mean() > 0.5, k
        agree = (lit == visible)[inside].mean()
        assert agree > 0.95, (k, agree)


def test_frame_accessors_explain_what_is_missing(lights_frame, tmp_path):
    folder = tmp_path / "lights" / "frame_0000"
    shutil.copytree(lights_frame.path, folder)
    meta = json.loads((folder / "meta.json").read_text())
    del meta["emitters"]
    (folder / "meta.json").write_text(json.dumps(meta))
    (folder / "shadow_maps.exr").unlink()
    (folder / "ref_direct.exr").unlink()
    frame = frames.read_frame(folder)
    with pytest.raises(frames.FrameError, match="--refs beauty,direct"):
        frame.emitters()
    with pytest.raises(frames.FrameError, match="--refs beauty,direct"):
        frame.shadow_maps()
    with pytest.raises(frames.FrameError, match="--refs beauty,direct"):
        frame.direct()
    assert frame.materials() == lights_frame.materials()


def test_frames_resume_conflict_and_gain_the_direct_reference(lights_frame, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(lights_frame.path.parent, out / "lights")
    opts = dict(resolution=(64, 48), spp=2, passes=1, frames=1, progress=False,
                previews=False)  # fmt: skip
    meta = lights_frame.meta
    # The same request is skipped; another shadow-map size is a conflict.
    data_gen.render_scene("lights", out, refs=("beauty", "direct"), shadow_size=128,
                          **opts)  # fmt: skip
    assert frames.read_meta(out / "lights" / "frame_0000") == meta
    with pytest.raises(data_gen.FrameConflictError, match="direct"):
        data_gen.render_scene("lights", out, refs=("beauty", "direct"),
                              shadow_size=64, **opts)  # fmt: skip
    # A beauty-only frame gets the direct reference added, the rest kept.
    small = dict(opts, resolution=(16, 12))
    (folder,) = data_gen.render_scene("lights", tmp_path / "small", **small)
    before = (folder / "gbuffer.exr").read_bytes()
    assert "emitters" in frames.read_meta(folder)
    data_gen.render_scene("lights", tmp_path / "small", refs=("beauty", "direct"),
                          shadow_size=16, **small)  # fmt: skip
    meta = frames.read_meta(folder)
    assert meta["refs"] == ["beauty", "direct"] and meta["refs_rendered"] == ["direct"]
    assert (folder / "gbuffer.exr").read_bytes() == before
    assert {"ref_direct.exr", "shadow_maps.exr"} <= set(meta["files"])
    assert frames.read_frame(folder).shadow_maps()[0]["size"] == 16


def test_reading_needs_no_mitsuba(lights_frame):
    path = lights_frame.path
    code = (
        "import sys, data_gen.direct as d, ssfx.frames as f;"
        f"a = d.read_direct({str(path / 'ref_direct.exr')!r});"
        f"m = d.read_shadow_maps({str(path / 'shadow_maps.exr')!r});"
        f"fr = f.read_frame({str(path)!r}); fr.direct(); fr.shadow_maps();"
        "assert len(m) == 14 and 'visible_3' in a;"
        "bad = [x for x in ('mitsuba', 'drjit') if x in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stdout + result.stderr


# -- closed forms: one diffuse plane ----------------------------------------

ALBEDO = np.array([0.6, 0.5, 0.4])
POINT = np.array([0.3, 1.2, -0.2])
POINT_I = np.array([2.0, 3.0, 4.0])
SPOT = np.array([-0.4, 2.0, 0.3])
SPOT_I = np.array([5.0, 5.0, 5.0])
CUTOFF, BEAM = 30.0, 20.0
SUN = np.array([0.3, -1.0, 0.2])
SUN_E = np.array([1.5, 1.2, 1.0])


def _plane_scene():
    import mitsuba as mi

    return mi.load_dict(
        {
            "type": "scene",
            "point": {"type": "point", "position": POINT.tolist(),
                      "intensity": {"type": "rgb", "value": POINT_I.tolist()}},
            "spot": {"type": "spot",
                     "to_world": mi.ScalarTransform4f().look_at(
                         origin=SPOT.tolist(), target=(SPOT - [0, 1, 0]).tolist(),
                         up=[0, 0, 1]),
                     "intensity": {"type": "rgb", "value": SPOT_I.tolist()},
                     "cutoff_angle": CUTOFF, "beam_width": BEAM},
            "sun": {"type": "directional", "direction": SUN.tolist(),
                    "irradiance": {"type": "rgb", "value": SUN_E.tolist()}},
            "plane": {"type": "disk",
                      "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90)
                      @ mi.ScalarTransform4f().scale(20.0),
                      "bsdf": {"type": "diffuse",
                               "reflectance": {"type": "rgb",
                                               "value": ALBEDO.tolist()}}},
        }
    )  # fmt: skip


@pytest.fixture(scope="module")
def plane():
    data_gen.set_variant()
    scene = _plane_scene()
    camera = CameraSpec(T.look_at([0.0, 2.5, 2.5], [0.0, 0.0, -0.3], [0, 1, 0]), 70.0)
    sensor = data_gen.make_sensor(camera, (40, 30))
    gbuffer, _, _ = data_gen.render_gbuffer(scene, sensor)
    return scene, sensor, gbuffer


def test_plane_lights_match_their_closed_forms(plane):
    scene, sensor, gbuffer = plane
    layers = direct.render_direct(scene, sensor)
    assert [e["type"] for e in direct.emitter_table(scene)] == [
        "point", "spot", "directional"
    ]  # fmt: skip
    covered = np.asarray(gbuffer.coverage) > 0
    assert covered.all()
    p = np.asarray(gbuffer.position, np.float64)
    n = np.array([0.0, 1.0, 0.0])
    # Point: L = albedo / pi * I cos / d^2.
    to = POINT - p
    d = np.linalg.norm(to, axis=-1)
    cos = (to @ n) / d
    expect = ALBEDO / np.pi * POINT_I * (cos / d**2)[..., None]
    np.testing.assert_allclose(layers["light_0"], expect, rtol=2e-5)
    # Spot: the same with Mitsuba's linear falloff in angle.
    to = SPOT - p
    d = np.linalg.norm(to, axis=-1)
    theta = np.arccos(np.clip((-to / d[..., None]) @ [0.0, -1.0, 0.0], -1, 1))
    cut, beam = math.radians(CUTOFF), math.radians(BEAM)
    falloff = np.where(theta <= beam, 1.0, np.clip((cut - theta) / (cut - beam), 0, 1))
    expect = ALBEDO / np.pi * SPOT_I * (falloff * (to @ n) / d**3)[..., None]
    assert (falloff == 1).any() and ((falloff > 0) & (falloff < 1)).any()
    assert (falloff == 0).any()
    np.testing.assert_allclose(layers["light_1"], expect, rtol=1e-4, atol=2e-6)
    # Directional: L = albedo / pi * E cos.
    cos = -(SUN / np.linalg.norm(SUN)) @ n
    np.testing.assert_allclose(
        layers["light_2"], np.broadcast_to(ALBEDO / np.pi * SUN_E * cos, p.shape),
        rtol=2e-5,
    )  # fmt: skip
    for k in range(3):  # nothing occludes a lone plane
        assert np.all(layers[f"visible_{k}"] == 1), k
    np.testing.assert_allclose(
        layers[""], layers["light_0"] + layers["light_1"] + layers["light_2"],
        rtol=1e-6,
    )  # fmt: skip


def test_plane_shadow_maps_match_their_closed_forms(plane, tmp_path):
    scene, _, _ = plane
    size = 32
    maps = direct.render_shadow_maps(scene, size)
    assert [m["layer"] for m in maps] == [
        *(f"light0_face{f}" for f in range(6)), "light1_face0", "light2_face0"
    ]  # fmt: skip
    # Written and read back exactly (without Mitsuba: ssfx.frames).
    path = direct.write_shadow_maps(tmp_path / "shadow_maps.exr", maps)
    back = direct.read_shadow_maps(path)
    for a, b in zip(maps, back, strict=True):
        np.testing.assert_array_equal(a["depth"], b["depth"])
        np.testing.assert_allclose(b["world_to_light"], a["world_to_light"], rtol=0)
        for key in ("layer", "light", "face", "projection", "light_type", "size"):
            assert a[key] == b[key], key
        for key in ("fov_x", "half_width", "half_height", "near", "far"):
            if key in a:
                assert b[key] == pytest.approx(a[key], rel=1e-6), key
    by = {m["layer"]: m for m in back}
    h = POINT[1]
    # Face 3 (world -y) looks straight down at the plane: depth = h everywhere.
    np.testing.assert_allclose(by["light0_face3"]["depth"], h, rtol=2e-6)
    # Face 2 (+y) sees nothing; faces +-x, +-z see the plane below the horizon
    # at depth h / -y (y the texel's height at unit depth, tan 45 = 1).
    assert np.isinf(by["light0_face2"]["depth"]).all()
    # (rows close to the horizon reach past the 20 m disk and miss it).
    y = 1 - 2 * (np.arange(size) + 0.5) / size
    for f in (0, 1, 4, 5):
        depth = by[f"light0_face{f}"]["depth"]
        assert np.isinf(depth[y > 0]).all(), f
        below = y < -0.2
        expect = np.broadcast_to((h / -y[below])[:, None], depth[below].shape)
        np.testing.assert_allclose(depth[below], expect, rtol=1e-5)
    # The spot looks straight down: depth = its height; its fov is 2 cutoff + 5%.
    spot = by["light1_face0"]
    np.testing.assert_allclose(spot["depth"], SPOT[1], rtol=2e-6)
    assert spot["fov_x"] == pytest.approx(2 * math.radians(CUTOFF) * 1.05, rel=1e-6)
    # Every finite texel of every map lies on the plane y = 0.
    for m in back:
        points, hit = _reconstruct(m)
        if hit.any():
            np.testing.assert_allclose(points[:, 1], 0.0, atol=2e-5, err_msg=m["layer"])
    sun = by["light2_face0"]
    assert (
        sun["projection"] == "orthographic" and np.isfinite(sun["depth"]).mean() > 0.3
    )
    assert (
        sun["near"] == 0.0
        and np.nanmax(sun["depth"][np.isfinite(sun["depth"])]) <= sun["far"]
    )


# -- variants, errors, the CLI ----------------------------------------------


def test_scalar_and_llvm_agree():
    variant = data_gen.choose_variant()
    if variant != "llvm_ad_rgb":
        pytest.skip("llvm_ad_rgb is not usable here")
    results = {}
    try:
        for v in ("scalar_rgb", "llvm_ad_rgb"):
            scene, sensor, _ = data_gen.load_frame("lights", 0, (16, 12), variant=v)
            results[v] = (
                direct.render_direct(scene, sensor),
                direct.render_shadow_maps(scene, 12),
                direct.emitter_table(scene),
            )
    finally:
        data_gen.set_variant(variant)
    (ls, ms, es), (ll, ml, el) = results["scalar_rgb"], results["llvm_ad_rgb"]
    assert es == el
    for key in ls:
        np.testing.assert_allclose(ls[key], ll[key], rtol=1e-4, atol=1e-5)
    for a, b in zip(ms, ml, strict=True):
        np.testing.assert_array_equal(np.isfinite(a["depth"]), np.isfinite(b["depth"]))
        hit = np.isfinite(a["depth"])
        np.testing.assert_allclose(a["depth"][hit], b["depth"][hit], rtol=1e-5)


def test_direct_needs_a_delta_light(tmp_path):
    with pytest.raises(ValueError, match="no point, spot or directional light"):
        data_gen.render_scene(
            "crease", tmp_path, resolution=(8, 6), spp=1, progress=False,
            previews=False, refs=("beauty", "direct"),
        )  # fmt: skip
    assert not (tmp_path / "crease" / "frame_0000" / "meta.json").exists()
    with pytest.raises(ValueError, match="shadow map size"):
        data_gen.render_scene(
            "lights", tmp_path, refs=("beauty", "direct"), shadow_size=0,
            progress=False,
        )  # fmt: skip


def test_cli_shadow_size_needs_direct(capsys, tmp_path):
    from ssfx import _cli

    base = ["render", "lights", "--out", str(tmp_path)]
    for extra, fragment in (
        (["--shadow-size", "64"], "--refs has no direct"),
        (["--refs", "beauty,direct", "--shadow-size", "0"], ">= 1"),
    ):
        code = _cli.main(base + extra)
        err = capsys.readouterr().err
        assert code == 2, (extra, err)
        assert fragment in err and len(err.strip().splitlines()) == 1, (extra, err)
    assert not list(tmp_path.iterdir())


# -- the committed reference ------------------------------------------------


def test_committed_lights_reference(ssfx_reference):
    frame = ssfx_reference.frame(REFERENCE)  # regenerates under --ssfx-regenerate
    meta = frame.meta
    assert meta["resolution"] == list(REFERENCE_RESOLUTION)
    assert meta["direct"]["shadow_size"] == REFERENCE_SHADOW_SIZE
    assert [e["type"] for e in frame.emitters()] == [
        "point", "point", "spot", "directional"
    ]  # fmt: skip
    layers = frame.direct()
    total = np.zeros_like(layers[""])
    for k in range(4):
        total += layers[f"light_{k}"] * layers[f"visible_{k}"][..., None]
    np.testing.assert_array_equal(layers[""], total)
    maps = frame.shadow_maps()
    assert len(maps) == 14 and all(m["depth"].shape == (128, 128) for m in maps)
    for name in meta["files"]:
        info = ssfx.io.exr_info(REFERENCE / name)
        assert info["checksum"] == "ok", name
        assert {c["type"] for c in info["channels"].values()} <= {"FLOAT", "UINT"}
    size = sum(p.stat().st_size for p in REFERENCE.iterdir())
    assert size < 800_000, size
