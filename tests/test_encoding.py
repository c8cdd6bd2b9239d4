"""ssfx.encoding: each encoding within its stated error, exact where it says so,
bad input named; a committed frame packed and unpacked with both layouts."""

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ssfx import encoding as enc
from ssfx.frames import read_frame

from .helpers import raises_named

#: Compiles dominate this file's run time; level 0 halves them (values, not
#: speed, are tested here; nothing is differentiated).
FAST_COMPILE = {"xla_backend_optimization_level": 0}
FRAME = Path(__file__).parent / "references" / "mirror" / "frame_0000"
NORMAL_BITS = (8, 10, 12, 16)
#: The default run checks a few encodings (compiles dominate: a few seconds);
#: `make test-slow` checks every bit depth, mode and layout.
TIERS = ["quick", pytest.param("full", marks=pytest.mark.slow)]
QUICK_NORMALS = ((2, False), (8, False), (16, False), (8, True))
QUICK_DEPTHS = (("linear", 16), ("reversed_fixed", 24), ("reversed_float", 16))
AXES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
    np.float32,
)


@pytest.fixture(scope="module")
def frame():
    f = read_frame(FRAME)
    return f.gbuffer, f.camera


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


def _angle(a, b):
    """Angle between vectors in degrees (numpy, float64: no compile)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def _normal_sample():
    """Named blocks of one `(n, 3)` array: every normal test reads one jitted
    call (one compile for every bit depth)."""
    eps = 1e-4
    phi = np.linspace(0.0, 2 * np.pi, 73, endpoint=False)
    z = -np.linspace(0.1, 0.9, 9)
    r = np.sqrt(1 - z * z)
    e = eps * np.ones_like(z)
    blocks = {
        "axes": AXES,
        # the fold (the equator z = 0) from both hemispheres, and the square's
        # edge (lower hemisphere) across x = 0 and y = 0 from both sides
        "above": np.concatenate(
            [
                np.stack([np.cos(phi), np.sin(phi), eps + 0 * phi], -1),
                np.stack([e, r, z], -1),
                np.stack([r, e, z], -1),
            ]
        ),
        "below": np.concatenate(
            [
                np.stack([np.cos(phi), np.sin(phi), -eps + 0 * phi], -1),
                np.stack([-e, r, z], -1),
                np.stack([r, -e, z], -1),
            ]
        ),
        "bad": np.array([[0, 0, 0], [np.nan, 0, 1], [np.inf, 0, 0]]),
        # a sample other than the dense one the table was measured on
        "random": _unit(np.random.default_rng(1), 20000),
    }
    slices, start = {}, 0
    for name, block in blocks.items():
        slices[name] = slice(start, start + len(block))
        start += len(block)
    return np.concatenate(list(blocks.values())).astype(np.float32), slices


def _depth_sample(camera):
    """Depths from `near` to `far` (then 1 and 1000), and sky values last."""
    near, far = float(camera.near), float(camera.far)
    z = np.concatenate([np.geomspace(near, far, 4001), [near, far, 1.0, 1000.0]])
    sky = np.array([np.inf, np.nan, 0.0, -1.0, 1e-30, 1e30])
    return np.concatenate([z, sky]).astype(np.float32), len(z)


def _hostile(gb):
    """The frame with a zero normal and a NaN roughness at its first covered
    pixel (numpy only: no compile)."""
    cov = np.asarray(gb.coverage) > 0
    row, col = np.argwhere(cov)[0]
    normal = np.asarray(gb.normal).copy()
    normal[row, col] = 0.0
    rough = np.asarray(gb.roughness).copy()
    rough[row, col] = np.nan
    hostile = type(gb)(**{**vars(gb), "normal": normal, "roughness": rough})
    return hostile, (row, col)


def _colour_sample():
    x = np.linspace(0, 1, 5001, dtype=np.float32)
    return {
        "points": np.float32([0.0, 0.0031308, 0.5, 1.0]),
        "c": np.linspace(0, 1, 101, dtype=np.float32),
        "x": x,
        "codes": np.arange(256, dtype=np.uint32),
        "r": np.concatenate([x, [np.nan, -0.5, 2.0]]).astype(np.float32),
    }


@pytest.fixture(scope="module", params=TIERS)
def computed(frame, request):
    """Every round trip the tests check, in one jitted call (one compile: the
    file's run time is its compiles). The frame is packed with a zero normal
    and a NaN roughness at one pixel (`_hostile`)."""
    gb, camera = frame
    if request.param == "quick":
        normal_keys, depth_keys, names = QUICK_NORMALS, QUICK_DEPTHS, ("compact",)
    else:
        normal_keys = tuple((b, p) for b in (2, *NORMAL_BITS) for p in (False, True))
        depth_keys = tuple((m, b) for m in enc.DEPTH_MODES for b in (16, 24, 32))
        names = tuple(enc.LAYOUTS)
    v, slices = _normal_sample()
    z, n_finite = _depth_sample(camera)
    hostile, pixel = _hostile(gb)
    colour = _colour_sample()

    @functools.partial(jax.jit, compiler_options=FAST_COMPILE)
    def run(v, z, hostile, camera, colour):
        out = {"normals": {}, "depths": {}, "packed": {}}
        for b, p in normal_keys:
            code = enc.encode_octahedral(v, bits=b, precise=p)
            out["normals"][(b, p)] = enc.decode_octahedral(code, bits=b)
        for mode, bits in depth_keys:
            code = enc.encode_depth(z, camera, mode=mode, bits=bits)
            out["depths"][(mode, bits)] = (
                enc.decode_depth(code, camera, mode=mode, bits=bits),
                enc.depth_error_bound(z, camera, mode=mode, bits=bits),
            )
        for name in names:
            layout = enc.LAYOUTS[name]
            words = enc.pack_gbuffer(hostile, camera, layout=name)
            bound = enc.depth_error_bound(
                hostile.view_z, camera, mode=layout.depth_mode, bits=layout.depth_bits
            )
            unpacked = enc.unpack_gbuffer(words, camera, layout=name)
            out["packed"][name] = (words, unpacked, bound)
        sky = hostile.sky_for(camera)
        out["packed"]["rebuilt"] = camera.position_from_view_z(
            jnp.where(sky, 1.0, hostile.view_z)
        )
        out["packed"]["at_1"] = camera.position_from_view_z(jnp.ones(camera.shape))
        out["packed"]["origin"] = camera.origin
        out["packed"]["srgb_bound"] = enc.srgb_error_bound(hostile.albedo)
        out["packed"]["sky"] = sky
        out["forward"] = camera.forward
        out["colour"] = {
            "curve": enc.srgb_from_linear(colour["points"]),
            "curve_rt": enc.srgb_from_linear(enc.linear_from_srgb(colour["c"])),
            "srgb": enc.decode_srgb(enc.encode_srgb(colour["x"])),
            "bound": enc.srgb_error_bound(colour["x"]),
            "codes": enc.encode_srgb(enc.decode_srgb(colour["codes"])),
            "unorm": enc.decode_unorm(enc.encode_unorm(colour["r"])),
        }
        return out

    out = jax.tree.map(np.asarray, run(v, z, hostile, camera, colour))
    out["normal_sample"] = (v, slices)
    out["depth_sample"] = (z, n_finite)
    out["colour_sample"] = colour
    out["names"] = names
    out["packed"]["pixel"] = pixel
    return out


@pytest.fixture(scope="module")
def normals(computed):
    """`(sample, slices, {(bits, precise): decoded})`."""
    v, slices = computed["normal_sample"]
    return v, slices, computed["normals"]


@pytest.fixture(scope="module")
def depths(computed):
    """`(z, n_finite, {(mode, bits): (decoded, bound)})` on the mirror
    frame's camera (near 0.01, far 10000); `z[n_finite:]` is sky."""
    z, n = computed["depth_sample"]
    return z, n, computed["depths"]


@pytest.fixture(scope="module")
def packed(computed):
    return computed["names"], computed["packed"]


# -- normals -------------------------------------------------------------------------


def test_octahedral_is_exact_on_the_axes(normals):
    _, s, out = normals
    for key, decoded in out.items():
        np.testing.assert_array_equal(decoded[s["axes"]], AXES, err_msg=str(key))


def test_octahedral_error_is_within_the_stated_maximum(normals):
    v, s, out = normals
    # the table's values are a dense sample's maximum, a lower estimate of the
    # supremum: 1% is allowed
    stated = enc.OCTAHEDRAL_MAX_ERROR_DEG
    for key, decoded in out.items():
        if key in stated:
            err = _angle(v[s["random"]], decoded[s["random"]])
            assert err.max() <= 1.01 * stated[key], key
            assert err.max() > 0.5 * stated[key], key
    for precise in (False, True):
        errors = [stated[(b, precise)] for b in NORMAL_BITS]
        # each extra 2 bits shrink the error about 4x
        assert all(1.5 < a / b for a, b in zip(errors, errors[1:], strict=False))
    for bits in NORMAL_BITS:  # the precise encoder is never worse
        assert stated[(bits, True)] <= stated[(bits, False)]


def test_octahedral_is_continuous_across_the_fold_and_the_square_edge(normals):
    _, s, out = normals
    for key, decoded in out.items():
        if key in enc.OCTAHEDRAL_MAX_ERROR_DEG:
            gap = _angle(decoded[s["above"]], decoded[s["below"]])
            limit = 2 * enc.OCTAHEDRAL_MAX_ERROR_DEG[key] + np.degrees(2e-4)
            assert gap.max() <= limit, key


def test_zero_and_nonfinite_vectors_encode_as_plus_z(normals):
    _, s, out = normals
    plus_z = np.tile([0.0, 0.0, 1.0], (3, 1))
    for key, decoded in out.items():
        np.testing.assert_array_equal(decoded[s["bad"]], plus_z, err_msg=str(key))


# -- depth ---------------------------------------------------------------------------


def test_depth_round_trips_within_the_stated_bound_and_sky_stays_sky(depths):
    z, n, out = depths
    for key, (decoded, bound) in out.items():
        assert np.all(np.abs(decoded[:n] - z[:n]) <= bound[:n]), key
        assert np.all(np.isfinite(decoded[:n])), key
        assert np.all(decoded[n:] == np.inf), key
        np.testing.assert_array_equal(bound[n:], 0.0)


def test_depth_error_shapes_linear_absolute_reversed_float_relative(depths, frame):
    _, camera = frame
    z, n, out = depths
    at = [n - 2, n - 1]  # z = 1 and z = 1000
    z2 = z[at].astype(np.float64)
    f32 = 2.0**-21 * z2  # the float32 term of every bound
    lin = out[("linear", 16)][1][at] - f32
    step = (float(camera.far) - float(camera.near)) / (2**16 - 2)
    np.testing.assert_allclose(lin, step / 2, rtol=1e-4)
    rf = out[("reversed_float", 16)][1][at] - f32
    np.testing.assert_allclose(rf / z2, 2.0**-10, rtol=2e-3)
    rel = (out[("reversed_fixed", 24)][1][at] - f32) / z2
    assert rel[1] / rel[0] == pytest.approx(1000.0, rel=0.01)  # grows with z


# -- colour, roughness, ids ------------------------------------------------------------


def test_srgb_albedo_and_unorm_roughness_within_their_stated_errors(computed):
    out, x = computed["colour"], computed["colour_sample"]["x"]
    c, codes = computed["colour_sample"]["c"], computed["colour_sample"]["codes"]
    # IEC 61966-2-1: the segments meet at 0.0031308 -> 0.04045; 0.5 -> 0.735357
    np.testing.assert_allclose(out["curve"], [0.0, 0.04045, 0.735357, 1.0], atol=2e-5)
    np.testing.assert_allclose(out["curve_rt"], c, atol=2e-6)
    assert np.all(np.abs(out["srgb"] - x) <= out["bound"])
    np.testing.assert_array_equal(out["codes"], codes)  # every code a fixed point
    assert out["bound"][-1] == pytest.approx(0.5 / 255 * 2.4 / 1.055, rel=1e-3)
    assert out["bound"][0] == pytest.approx(0.5 / 255 / 12.92, rel=1e-2)
    # roughness: half a step; NaN is fully rough, out of range clipped
    assert np.abs(out["unorm"][: len(x)] - x).max() <= 0.5 / 255 + 1e-7
    np.testing.assert_array_equal(out["unorm"][len(x) :], [1, 0, 1])


def test_material_ids_round_trip_exactly_and_overflow_is_named():
    ids = np.arange(256, dtype=np.int32)
    code = enc.encode_material_id(ids, id_bits=8)
    np.testing.assert_array_equal(enc.decode_material_id(code, id_bits=8), ids)
    with pytest.raises(ValueError, match=r"material_id.*\[0, 127\].*id_bits"):
        enc.encode_material_id(ids, id_bits=7)
    with pytest.raises(ValueError, match="material_id"):
        enc.encode_material_id(np.int32([-1]), id_bits=8)
    with raises_named("material_id"):
        enc.encode_material_id(np.float32([1.0]), id_bits=8)
    traced = jax.jit(lambda i: enc.encode_material_id(i, id_bits=4))
    np.testing.assert_array_equal(traced(np.int32([3, 15])), [3, 15])
    with pytest.raises(RuntimeError, match="material_id"):
        jax.block_until_ready(traced(np.int32([16])))


def test_bad_arguments_name_the_argument(frame):
    gbuffer, camera = frame
    n = np.float32([[0, 0, 1]])
    with raises_named("bits"):
        enc.encode_octahedral(n, bits=17)
    with raises_named("bits"):
        enc.encode_octahedral(n, bits=True)
    with raises_named("normal"):
        enc.encode_octahedral(np.float32([[0, 1]]))
    with raises_named("code"):
        enc.decode_octahedral(np.float32([[0, 1]]))
    with raises_named("code"):
        enc.decode_octahedral(np.uint32([[0, 256]]), bits=8)
    with raises_named("bits"):
        enc.encode_depth(np.float32([1]), camera, bits=7)
    with raises_named("mode"):
        enc.encode_depth(np.float32([1]), camera, mode="log")
    with raises_named("camera"):
        enc.encode_depth(np.float32([1]), None)
    with raises_named("view_z"):
        enc.encode_depth(np.int32([1]), camera)
    with raises_named("id_bits"):
        enc.encode_material_id(np.int32([1]), id_bits=0)
    with raises_named("normal_bits"):
        enc.GBufferLayout("x", normal_bits=17)
    with raises_named("layout"):
        enc.pack_gbuffer(gbuffer, camera, layout="tiny")
    with raises_named("gbuffer"):
        enc.pack_gbuffer(gbuffer, dataclasses.replace(camera, width=5))
    with raises_named("words"):
        enc.unpack_gbuffer(np.zeros((*camera.shape, 3), np.uint32), camera)
    with raises_named("words"):
        enc.unpack_gbuffer(np.zeros((*camera.shape, 4), np.float32), camera)


# -- whole G-buffers -------------------------------------------------------------------


def test_layouts_place_fields_without_overlap():
    assert enc.LAYOUTS["full"].words == 4 and enc.LAYOUTS["full"].bytes_per_pixel == 16
    assert enc.LAYOUTS["compact"].words == 3
    others = [enc.GBufferLayout("a", depth_bits=16, normal_bits=10, id_bits=3)]
    for layout in (*enc.LAYOUTS.values(), *others):
        taken = {}
        for s in layout.slots:
            assert 0 <= s.offset and s.offset + s.bits <= 32, s
            for bit in range(s.offset, s.offset + s.bits):
                assert (s.word, bit) not in taken, (s, taken[(s.word, bit)])
                taken[(s.word, bit)] = s.field
        assert f"`{layout.slots[0].field}`" in layout.table()


def test_pack_unpack_of_a_committed_frame_within_each_fields_error(frame, packed):
    names, packed = packed
    for name in names:
        _check_unpacked(frame, packed, name)


def _check_unpacked(frame, packed, name):
    gb, camera = frame
    g = jax.tree.map(np.asarray, gb)
    layout = enc.LAYOUTS[name]
    words, out, bound = packed[name]
    assert words.shape == (*camera.shape, layout.words) and words.dtype == np.uint32
    sky = packed["sky"]
    cov = ~sky
    assert sky.any() and cov.any()  # the mirror frame has both
    ok = cov.copy()  # the one pixel made hostile: its own test below
    ok[packed["pixel"]] = False
    np.testing.assert_array_equal(out.coverage, cov.astype(np.float32))
    assert np.all(out.view_z[sky] == np.inf)
    assert np.all(np.abs(out.view_z[cov] - g.view_z[cov]) <= bound[cov])
    oct_max = enc.OCTAHEDRAL_MAX_ERROR_DEG
    err_n = _angle(g.normal, out.normal)[ok]
    assert err_n.max() <= 1.01 * oct_max[(layout.normal_bits, False)]
    err_g = _angle(g.geo_normal, out.geo_normal)[ok]
    if layout.geo_normal_bits:
        assert err_g.max() <= 1.01 * oct_max[(layout.geo_normal_bits, False)]
    else:  # reused: the normal's error plus its angle to the geometric normal
        apart = _angle(g.geo_normal, g.normal)[ok]
        assert np.all(err_g <= 1.01 * oct_max[(layout.normal_bits, False)] + apart)
    for field in ("normal", "geo_normal", "position"):
        np.testing.assert_array_equal(getattr(out, field)[sky], 0.0)
    assert np.all(np.abs(out.albedo - g.albedo) <= packed["srgb_bound"])
    assert np.abs(out.roughness - g.roughness)[ok].max() <= 0.5 / 255 + 1e-7
    np.testing.assert_array_equal(out.material_id, g.material_id)
    # positions: the depth error along the pixel ray (|ray| per unit z), plus
    # how far the stored position lies from the pixel-centre ray
    off_ray = np.linalg.norm(packed["rebuilt"] - g.position, axis=-1)[cov]
    per_z = np.linalg.norm(packed["at_1"] - packed["origin"], axis=-1)
    err_p = np.linalg.norm(out.position - g.position, axis=-1)[cov]
    assert np.all(err_p <= off_ray + per_z[cov] * bound[cov] + 1e-6)
    assert off_ray.max() < 1e-5 * g.view_z[cov].max()


def test_missing_normals_are_stored_facing_the_camera_nan_roughness_rough(computed):
    out, (row, col) = computed["packed"]["compact"][1], computed["packed"]["pixel"]
    assert float(out.roughness[row, col]) == 1.0
    facing = _angle(out.normal[row, col], -computed["forward"])
    assert float(facing) <= enc.OCTAHEDRAL_MAX_ERROR_DEG[(16, False)]


@pytest.mark.slow  # eager packing compiles every operation on its own: ~10 s
def test_pack_unpack_jit_equals_eager(frame):
    gb, camera = frame
    hostile, _ = _hostile(gb)

    @functools.partial(jax.jit, static_argnums=2)
    def jitted(g, c, name):
        words = enc.pack_gbuffer(g, c, layout=name)
        return words, enc.unpack_gbuffer(words, c, layout=name)

    for name in enc.LAYOUTS:
        words = enc.pack_gbuffer(hostile, camera, layout=name)
        jit_words, jit_out = jitted(hostile, camera, name)
        np.testing.assert_array_equal(words, jit_words)
        eager = enc.unpack_gbuffer(words, camera, layout=name)
        assert enc.angle_deg(eager.normal, hostile.normal).shape == camera.shape
        for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jit_out), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


@pytest.mark.slow  # compiles MLAA and three round trips: ~20 s
def test_budget_study_case_measures_what_each_channel_costs():
    from experiments import gbuffer_budget as study

    rows = [("depth", "linear16"), ("position", "from depth"), ("layout", "compact")]
    case = study.run_case("mlaa", "aa_thin", rows)
    errors = {k: v["rmse"] for k, v in case["variants"].items()}
    assert errors["depth:linear16"] > 0  # a 0.15-unit depth step moves edges
    assert errors["position:from depth"] == 0  # no effect reads the positions
    assert case["noise_key1"]["rmse"] == 0  # MLAA draws no samples
    assert 0 <= errors["layout:compact"] < errors["depth:linear16"]
