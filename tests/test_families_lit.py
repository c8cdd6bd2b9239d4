"""Lit variants of family scenes (`FAMILY-NNNNN-lit`, `data_gen.families._lit`).

The name tests need no Mitsuba; the others build `clutter-00000-lit` and
`reflective-00000-lit` (the placement check and the lights' ray tests) and
render each at 32x24 with the direct reference.
"""

from __future__ import annotations

import numpy as np
import pytest

LIT_SCENES = ("clutter-00000-lit", "reflective-00000-lit")
SHADED = ("diffuse", "roughconductor", "roughplastic")


# -- names (no Mitsuba) ---------------------------------------------------------------


def test_lit_names_parse_and_resolve():
    from data_gen.families import family_scene, parse_scene_name
    from data_gen.scenes import get_scene

    assert parse_scene_name("reflective-00003-lit") == ("reflective", 3, True)
    assert parse_scene_name("reflective-00003") == ("reflective", 3)
    assert parse_scene_name("terrain-123456-lit") == ("terrain", 123456, True)
    assert parse_scene_name("nosuch-00001-lit") is None
    assert parse_scene_name("reflective-00003-v2.xml") is None  # a path
    for scene in (
        family_scene("reflective-00003-lit"),
        family_scene("reflective", 3, lit=True),
        family_scene("reflective-00003", lit=True),
        get_scene("reflective-00003-lit"),
    ):
        assert scene.name == "reflective-00003-lit"
        assert scene.lit is True and scene.seed == 3 and scene.family == "reflective"
        assert scene.default_frames == family_scene("reflective-00003").default_frames
    assert family_scene("motion-00002-lit").default_frames == 8
    base = family_scene("reflective", 3)
    assert base.name == "reflective-00003" and base.lit is False


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("reflective-00003-lot", r"unknown suffix '-lot'.*FAMILY-NNNNN-lit"),
        ("reflective-00003-", r"unknown suffix '-'.*reflective-00003-lit"),
        ("reflective-00003-LIT", r"unknown suffix '-LIT'"),
        ("reflective-3-lit", r"five digits, reflective-00003-lit"),
    ],
)
def test_bad_lit_names_say_what_is_expected(name, message):
    from data_gen.families import family_scene, parse_scene_name
    from data_gen.scenes import SceneError, get_scene

    for resolve in (parse_scene_name, family_scene, get_scene):
        with pytest.raises(SceneError, match=message):
            resolve(name)


def test_lit_flag_is_checked():
    from data_gen.families import FamilyScene, family_scene, get_family
    from data_gen.scenes import SceneError

    with pytest.raises(SceneError, match="`lit` must be True or False"):
        family_scene("clutter", 0, lit="yes")
    with pytest.raises(ValueError, match="`lit` must be True or False"):
        FamilyScene(get_family("clutter"), 0, lit=1)


def test_material_mapping_without_mitsuba():
    from data_gen.families import _lit

    rgb = {"type": "rgb", "value": [0.2, 0.3, 0.4]}
    d = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 6},
        "sky": {"type": "envmap", "filename": "sky.exr"},
        "sun": {"type": "directional", "direction": [0, -1, 0]},
        "panel": {
            "type": "rectangle",
            "emitter": {"type": "area", "radiance": rgb},
            "bsdf": {"type": "diffuse"},
        },
        "bare": {"type": "sphere", "emitter": {"type": "area", "radiance": rgb}},
        "a": {
            "type": "sphere",
            "bsdf": {"type": "plastic", "diffuse_reflectance": rgb},
        },
        "b": {"type": "cube", "bsdf": {"type": "roughconductor", "alpha": 0.2}},
        "c": {
            "type": "cube",
            "bsdf": {"type": "twosided", "bsdf": {"type": "roughplastic"}},
        },
        "g": {"type": "cube", "bsdf": {"type": "dielectric"}},
        "m": {"type": "cube", "bsdf": {"type": "conductor", "material": "Al"}},
    }
    out, facts = _lit.strip_and_map(d)
    assert [k for k in out] == [
        "type", "integrator", "panel", "bare", "a", "b", "c", "g", "m"
    ]  # fmt: skip
    assert {r["key"] for r in facts["removed_emitters"]} == {
        "sky", "sun", "panel", "bare"
    }  # fmt: skip
    assert "emitter" not in out["panel"] and out["panel"]["bsdf"] == {"type": "diffuse"}
    assert out["bare"]["bsdf"]["reflectance"]["value"] == [0.8, 0.8, 0.8]
    assert out["a"]["bsdf"] == {
        "type": "roughplastic",
        "distribution": "ggx",
        "alpha": 0.05,
        "diffuse_reflectance": rgb,
    }
    assert out["b"]["bsdf"]["distribution"] == "ggx"
    assert out["c"]["bsdf"]["bsdf"]["distribution"] == "ggx"
    assert out["m"]["bsdf"] == d["m"]["bsdf"] and out["g"]["bsdf"] == d["g"]["bsdf"]
    m = facts["materials"]
    assert set(m["mapped"]) == {"a", "b", "c"}
    assert m["unsupported"] == {"g": "dielectric"}
    assert m["emitter_shapes_grey"] == ["bare"]
    assert "emitter" in d["panel"]  # the input is not modified


# -- built and rendered (Mitsuba) ---------------------------------------------------


@pytest.fixture(scope="module")
def lit_frames(tmp_path_factory):
    pytest.importorskip("mitsuba")
    import data_gen
    from data_gen.families import family_scene
    from ssfx import frames

    out = tmp_path_factory.mktemp("lit")
    built = {}
    for name in LIT_SCENES:
        scene = family_scene(name)
        base = family_scene(name.removesuffix("-lit"))
        before = base.frame(0)
        (folder,) = data_gen.render_scene(
            scene,
            out,
            resolution=(32, 24),
            spp=2,
            passes=1,
            frames=1,
            progress=False,
            previews=False,
            refs=("beauty", "direct"),
            shadow_size=64,
        )
        built[name] = (scene, base, before, frames.read_frame(folder))
    return built


@pytest.mark.mitsuba
@pytest.mark.parametrize("name", LIT_SCENES)
def test_lit_variant_is_the_base_draw_relit(lit_frames, name):
    from data_gen.families import _lit, family_scene
    from data_gen.families._mesh import canonical_description

    scene, base, before, _ = lit_frames[name]
    frame = scene.frame(0)
    # Deterministic: the same description and hash from a fresh scene too.
    again = family_scene(name).frame(0)
    assert canonical_description(again.description) == canonical_description(
        frame.description
    )
    assert again.source_hash == frame.source_hash
    lights = scene.lit_lights()
    fresh = _lit.draw_lights(
        scene.family,
        scene.seed,
        scene.resolved().attempt,
        scene.resolved().draw.description,
        scene.resolved().draw.camera,
    )
    assert fresh.info == lights.info
    # The base scene is unchanged by building its variant.
    after = base.frame(0)
    assert after.source_hash == before.source_hash
    assert canonical_description(after.description) == canonical_description(
        before.description
    )
    assert frame.source_hash != before.source_hash
    assert frame.camera.canonical() == before.camera.canonical()
    assert frame.info["attempt"] == before.info["attempt"]
    assert frame.info["placement"] == before.info["placement"]
    # Emitters: the added lights first (after the integrator), nothing else.
    d = frame.description
    keys = [k for k, v in d.items() if isinstance(v, dict)]
    emitters = [k for k in keys if d[k].get("type") in _lit.EMITTER_TYPES]
    assert keys[1 : 1 + len(emitters)] == emitters
    kinds = [d[k]["type"] for k in emitters]
    assert kinds.count("constant") == 1 and kinds[-1] == "constant"
    assert set(kinds[:-1]) <= {"point", "spot"} and 3 <= len(kinds) - 1 <= 6
    assert emitters == [f"light_{k}_{t}" for k, t in enumerate(kinds)]
    assert not any("emitter" in d[k] for k in keys)
    for k in keys:
        bsdf = d[k].get("bsdf")
        while isinstance(bsdf, dict) and bsdf.get("type") == "twosided":
            bsdf = bsdf["bsdf"]
        if isinstance(bsdf, dict) and bsdf["type"] in (
            "roughplastic",
            "roughconductor",
        ):
            assert bsdf["distribution"] == "ggx", k
        assert not (isinstance(bsdf, dict) and bsdf["type"] == "plastic"), k
    # Info: the variant, its lights and what changed.
    info = frame.info
    assert info["lighting"] == "lit" and "lighting" not in before.info
    lit = info["lit"]
    assert [f["key"] for f in lit["lights"]] == emitters[:-1]
    assert 0.15 <= lit["environment"]["radiance"] <= 0.5
    aim = np.asarray(lit["aim_point"])
    for f in lit["lights"]:
        dist = np.linalg.norm(np.subtract(f["position"], aim))
        assert 0.3 <= np.mean(f["intensity"]) / dist**2 <= 1.5
        if f["type"] == "spot":
            assert 25 <= f["cutoff_angle_deg"] <= 45
            assert 0.6 <= f["beam_width_deg"] / f["cutoff_angle_deg"] <= 0.8
            assert f["off_axis_deg"] <= f["beam_width_deg"] / 2
    # The base scene's emitters are gone: its sky entries, its lamps' emitters.
    assert lit["removed_emitters"]
    for r in lit["removed_emitters"]:
        if " on " in r["type"]:  # an area emitter on a shape: the shape stays
            assert r["key"] in d and "emitter" in before.description[r["key"]]
        else:
            assert r["key"] not in d and r["key"] in before.description
    assert set(lit["materials"]) == {"mapped", "emitter_shapes_grey", "unsupported"}


@pytest.mark.mitsuba
@pytest.mark.parametrize("name", LIT_SCENES)
def test_lit_frame_shades_with_ssfx(lit_frames, name):
    import ssfx.shade

    scene, _, _, frame = lit_frames[name]
    emitters = frame.emitters()
    kinds = [e["type"] for e in emitters]
    assert kinds.count("constant") == 1
    assert set(kinds) <= {"point", "spot", "constant"}
    assert 3 <= len(kinds) - 1 <= 6
    # meta.json's order is the description's.
    lit = frame.meta["info"]["lit"]
    assert kinds[:-1] == [f["type"] for f in lit["lights"]]
    ssfx.shade.Lights.from_emitters(emitters)
    records = frame.materials()
    ssfx.shade.Materials.from_records(records, unsupported="skip")
    unsupported = set(lit["materials"]["unsupported"])
    for m in records:
        model = m["shading"]["model"]
        if model not in SHADED and model != "conductor":
            # Only what the variant lists as left as it is (a glass slab).
            assert model == "unsupported" and set(m["shapes"]) <= unsupported, m
        if model in ("roughconductor", "roughplastic"):
            assert m["shading"]["distribution"] == "ggx", m
    covered = np.asarray(frame.gbuffer.coverage) > 0
    direct = frame.direct()[""]
    lit_px = (direct.sum(-1) > 0) & covered
    assert lit_px.sum() > 0.3 * covered.sum(), (lit_px.sum(), covered.sum())


@pytest.mark.mitsuba
def test_lit_variant_exports_as_xml(tmp_path):
    pytest.importorskip("mitsuba")
    from data_gen.xml_export import export_xml

    path = export_xml("clutter-00000-lit", tmp_path / "lit.xml")
    text = path.read_text()
    assert '"light_0_point"' in text and "constant" in text
    assert "envmap" not in text and "area" not in text
