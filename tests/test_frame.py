"""ssfx.frame: the specular albedo, the composition formula, gradients, and
the composed frame against the path tracer on a committed lit frame."""

from __future__ import annotations

import functools
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ssfx import frame as F, frames, shade as S

from ._ao_scenes import crease_materials
from .helpers import check_directional_derivative

REFERENCES = Path(__file__).parent / "references"
LIT = REFERENCES / "lit" / "clutter-00001-lit" / "frame_0000"
LIGHTS = REFERENCES / "lights" / "frame_0000"

compose = eqx.filter_jit(F.compose)


def _one(cos):
    return jnp.ones_like(cos)


# -- the specular albedo ----------------------------------------------------------


def test_specular_albedo_limits_and_channels():
    mu = jnp.array([1.0, 0.7, 0.3, 0.05, 0.0, -0.4])
    eta, k = jnp.array([0.2, 0.9, 1.1]), jnp.array([3.9, 2.5, 2.1])

    @jax.jit  # one program: op by op the 576-node rule dispatches slowly
    def values():
        mirror = S.specular_albedo(mu, 0.0, _one)
        at_normal = S.specular_albedo(1.0, jnp.array([0.1, 0.3, 0.6, 1.0]), _one)
        both = S.specular_albedo(
            mu, 0.3, lambda c: S.fresnel_conductor(c[..., None], eta, k)
        )
        each = jnp.stack(
            [S.specular_albedo(mu, 0.3, lambda c, i=i: S.fresnel_conductor(
                c, eta[i], k[i])) for i in range(3)], -1
        )  # fmt: skip
        g = jax.vmap(jax.grad(lambda a: jnp.sum(S.specular_albedo(mu, a, _one))))
        return mirror, at_normal, both, each, g(jnp.array([0.0, 0.4]))

    mirror, at_normal, both, each, grads = (np.asarray(v) for v in values())
    # A mirror reflects everything of a unit Fresnel, a rougher lobe less
    # (masking), and nothing comes from below the surface.
    np.testing.assert_allclose(mirror[:4], 1.0, atol=1e-5)
    assert mirror[4] == 0 and mirror[5] == 0
    assert np.all(np.diff(at_normal) < 0) and 0.25 < at_normal[-1] < 0.35
    # A channel axis is the per-channel results stacked.
    np.testing.assert_allclose(both, each, rtol=1e-5)  # float32, fused
    # Finite gradients, also at the mirror and at grazing views.
    assert np.all(np.isfinite(grads))


@pytest.mark.mitsuba
def test_specular_albedo_is_mitsubas_rough_conductor():
    """The mean of Mitsuba's sampling weights (`F G1` with visible-normal
    sampling) is the lobe's directional albedo: within 5 standard errors
    plus the rule's stated 0.15%."""
    pytest.importorskip("mitsuba")
    import data_gen

    data_gen.set_variant(data_gen.choose_variant())
    import drjit as dr
    import mitsuba as mi

    from data_gen.gbuffer import bsdf_shading

    n = 1 << 16
    rng = np.random.default_rng(0)
    for mu, alpha in ((0.9, 0.1), (0.5, 0.3), (0.2, 0.6)):
        bsdf = mi.load_dict({"type": "roughconductor", "material": "Cu",
                             "distribution": "ggx", "alpha": alpha})  # fmt: skip
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.wi = mi.Vector3f(float(np.sqrt(1 - mu * mu)), 0.0, float(mu))
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        u = rng.random((3, n)).astype(np.float32)
        _, w = bsdf.sample(mi.BSDFContext(), si, mi.Float(u[0]), mi.Point2f(u[1], u[2]))
        w = np.asarray(w).reshape(3, -1) if np.shape(w)[0] == 3 else np.asarray(w).T
        mean, se = w.mean(1), w.std(1) / np.sqrt(n)
        sh = bsdf_shading(bsdf)
        ours = S.specular_albedo(
            mu, alpha, lambda c, s=sh: S.fresnel_conductor(
                c[..., None], jnp.asarray(s["eta"]), jnp.asarray(s["k"]))
        )  # fmt: skip
        assert np.all(np.abs(np.asarray(ours) - mean) < 5 * se + 1.5e-3 * mean), (
            mu, alpha, np.asarray(ours), mean)  # fmt: skip


# -- the reflectance table and the composition --------------------------------------


def test_reflectance_from_records():
    table = F.Reflectance.from_records(frames.read_frame(LIGHTS).materials())
    assert table.kind == ("none", "conductor", "none", "dielectric", "none", "none")
    np.testing.assert_allclose(table.eta[1], [0.2010, 0.9237, 1.1022], rtol=1e-4)
    np.testing.assert_allclose(table.ior[3], 1.4896, rtol=1e-4)
    # A smooth conductor recorded without its index is a perfect mirror.
    mirror = F.Reflectance.from_records([{"id": 1, "shading": {"model": "conductor"}}])
    assert mirror.kind == ("none", "conductor")
    assert float(S.fresnel_conductor(0.4, mirror.eta[1, 0], mirror.k[1, 0])) == (
        pytest.approx(1.0, abs=1e-6)
    )
    with pytest.raises(ValueError, match="kind"):
        F.Reflectance(kind=("metal",), eta=np.zeros((1, 3)), k=np.ones((1, 3)),
                      ior=np.ones(1), specular_reflectance=np.ones((1, 3)))  # fmt: skip


@functools.cache
def _crease_inputs(dtype=jnp.float32, width=24, height=18):
    """The crease: floor diffuse (id 1), wall rough copper (id 2), left third
    rough plastic (id 3); a point light, a sun and a constant environment."""
    cam, gb = crease_materials(width, height, dtype)
    cu = {"eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14],
          "specular_reflectance": [1.0, 1.0, 1.0]}  # fmt: skip
    records = [
        {"id": 1, "shading": {"model": "diffuse"}},
        {"id": 2, "shading": {"model": "roughconductor", "alpha": 0.3, **cu}},
        {"id": 3, "shading": {"model": "roughplastic", "alpha": 0.2, "eta": 1.49}},
    ]
    lights = S.Lights.from_emitters(
        [
            {"type": "point", "position": [1.2, 1.4, -1.0], "intensity": [2, 2, 2]},
            {"type": "directional", "direction": [-0.3, -1, 0.4], "irradiance": 0.8},
            {"type": "constant", "radiance": [0.3, 0.35, 0.4]},
        ],
        dtype=dtype,
    )
    materials = S.Materials.from_records(records, dtype=dtype)
    table = F.Reflectance.from_records(records)
    inputs = F.FrameInputs(
        gbuffer=gb,
        camera=cam,
        lights=lights,
        materials=materials,
        shadow_maps=(None, None),
        reflection_weight=F.reflection_weight(gb, cam, table),
    )
    return inputs


def test_composition_with_every_stage_given_is_the_formula():
    inputs = _crease_inputs()
    gb = inputs.gbuffer
    rng = np.random.default_rng(1)
    h, w = gb.shape
    truth = F.StageTruth(
        direct=jnp.asarray(rng.uniform(0, 1, (h, w, 3)), jnp.float32),
        ambient_visibility=jnp.asarray(rng.uniform(0, 1, (h, w)), jnp.float32),
        reflected=jnp.asarray(rng.uniform(0, 2, (h, w, 3)), jnp.float32),
    )
    params = F.FrameParams(environment_scale=1.5)
    r = compose(inputs, params, truth=truth)
    env = 1.5 * np.array([0.3, 0.35, 0.4])
    sky = np.asarray(gb.sky)[..., None]
    rho = np.asarray(gb.albedo)
    av = np.asarray(truth.ambient_visibility)[..., None]
    weight = np.asarray(inputs.reflection_weight)
    expected = np.where(
        sky,
        env,
        np.asarray(truth.direct)
        + np.where(sky, 0, env * rho * av)
        + weight * np.asarray(truth.reflected),
    )
    np.testing.assert_allclose(np.asarray(r.image), expected, rtol=1e-5, atol=1e-6)
    # The weight: 0 on the diffuse floor and the sky, a conductor's and a
    # plastic's coating albedo elsewhere.
    mid = np.asarray(gb.material_id)
    assert np.all(weight[(mid == 1) | (mid == 0)] == 0)
    assert 0.4 < weight[mid == 2].min() and weight[mid == 2].max() < 1.0
    assert 0.02 < weight[mid == 3].min() and weight[mid == 3].max() < 0.3


def test_reflection_weight_is_the_albedo_quadrature_at_every_pixel():
    """The table lookup against `specular_albedo` at each pixel's own
    `(mu, alpha)`: within the table's stated 0.4%."""
    inputs = _crease_inputs()
    gb, cam = inputs.gbuffer, inputs.camera
    w = np.asarray(inputs.reflection_weight)
    mid = np.asarray(gb.material_id)
    v = np.asarray(cam.origin) - np.asarray(gb.position)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    mu = np.sum(np.asarray(gb.normal) * v, -1)
    alpha = np.asarray(gb.roughness)
    eta, k = jnp.array([0.2, 0.92, 1.1]), jnp.array([3.9, 2.45, 2.14])
    for model, fresnel in (
        (2, lambda c: S.fresnel_conductor(c[..., None], eta, k)),
        (3, lambda c: S.fresnel_dielectric(c[..., None], 1.49)),
    ):
        sel = (mid == model) & (mu > 0)
        ref = np.asarray(S.specular_albedo(mu[sel], alpha[sel], fresnel))
        np.testing.assert_allclose(w[sel], np.broadcast_to(ref, w[sel].shape),
                                   rtol=4e-3)  # fmt: skip


def test_stages_run_and_respond_to_their_params():
    inputs = _crease_inputs()
    base = compose(inputs, F.FrameParams())
    for leaf in base:
        assert np.all(np.isfinite(np.asarray(leaf)))
    av = np.asarray(base.ambient_visibility)
    covered = ~np.asarray(inputs.gbuffer.sky)
    assert av[covered].min() < 0.8 and av.max() <= 1.0  # the crease occludes
    assert np.asarray(base.confidence).max() > 0.3  # the copper wall sees the floor
    darker = compose(inputs, F.FrameParams(ao_final_power=4.0))
    assert (
        np.asarray(darker.image)[covered].mean()
        < np.asarray(base.image)[covered].mean()
    )
    config = F.FrameConfig(ao="none", reflections="none")
    off = compose(inputs, F.FrameParams(), config=config)
    np.testing.assert_allclose(np.asarray(off.ambient_visibility), 1.0)
    assert np.all(np.asarray(off.confidence) == 0)


@pytest.mark.slow  # two more compilations of the frame (20 s)
def test_post_passes_depth_of_field_and_mlaa():
    inputs = _crease_inputs()
    base = np.asarray(compose(inputs, F.FrameParams()).image)
    pinhole = F.FrameParams(dof_aperture_radius=0.0)
    lens = compose(inputs, pinhole, config=F.FrameConfig(dof=True)).image
    np.testing.assert_allclose(np.asarray(lens), base, rtol=1e-5, atol=1e-6)
    wide = F.FrameParams(dof_aperture_radius=0.05, dof_focus_distance=1.0)
    post = F.FrameConfig(dof=True, aa="mlaa")
    blurred = np.asarray(compose(inputs, wide, config=post).image)
    assert np.all(np.isfinite(blurred)) and np.abs(blurred - base).max() > 1e-2


def test_bad_arguments_are_named():
    inputs = _crease_inputs()
    with pytest.raises(TypeError, match="params"):
        F.compose(inputs, S.ShadowParams())
    with pytest.raises(ValueError, match="ao"):
        F.FrameConfig(ao="hbao")
    with pytest.raises(ValueError, match="environment_scale"):
        F.FrameParams(environment_scale=0.0)


#: Fields checked together along one random direction (one compilation):
#: the lights' by default (the direct and ambient terms alone); GTAO's and
#: SSR's through every stage in the slow suite (their float64 gradients
#: compile for a minute; each effect's own are checked by default).
_FIELDS = {
    "lights": ("light_scale", "environment_scale"),
    "stages": ("ao_final_power", "ao_radius", "ssr_thickness", "ssr_max_distance"),
}


@pytest.mark.parametrize(
    "group", ["lights", pytest.param("stages", marks=pytest.mark.slow)]
)
def test_gradients_wrt_params_match_central_differences(group):
    with jax.enable_x64(True):
        inputs = _crease_inputs(jnp.float64, 16, 12)
        stages = "gtao" if group == "stages" else "none"
        config = F.FrameConfig(
            gtao_slices=2,
            gtao_steps=2,
            ssr_steps=12,
            ao=stages,
            reflections="ssr" if group == "stages" else "none",
        )
        u = jnp.asarray(np.random.default_rng(2).standard_normal((12, 16, 3)))
        base = F.FrameParams().to_dict()
        rng = np.random.default_rng(5)
        step = {f: base[f] * rng.uniform(0.5, 1.0) for f in _FIELDS[group]}

        def value(t):
            p = F.FrameParams(
                **{**base, **{f: base[f] + t * d for f, d in step.items()}}
            )
            return jnp.sum(u * F.compose(inputs, p, config=config).image)

        check_directional_derivative(
            jax.jit(value), jax.jit(jax.grad(value)), what=group
        )


# -- the committed lit frame against the path tracer ----------------------------------


@pytest.fixture(scope="module")
def lit():
    frame = frames.read_frame(LIT)
    return frame, F.frame_inputs(frame)


def test_composed_frame_is_closer_to_the_path_tracer_than_its_direct_light(lit):
    """The reference test: on a committed lit family frame, the composed
    frame at its defaults (direct + ambient + reflections) is closer to the
    path-traced beauty than Mitsuba's own direct light alone, and its error
    is above the beauty's noise floor (the frame leaves light out)."""
    frame, inputs = lit
    r = compose(inputs, F.FrameParams())
    beauty = frame.image("beauty")[..., :3]
    floor = np.mean(frame.image("beauty", layer=frames.STDERR_LAYER) ** 2)
    mse = np.mean((np.asarray(r.image) - beauty) ** 2)
    direct = frame.direct()[""][..., :3]
    assert np.isfinite(mse) and floor < mse < 0.6 * np.mean((direct - beauty) ** 2)


@pytest.mark.slow  # 30-40 s (five compilations of the budget)
def test_composed_frame_against_the_path_tracer_and_its_stages(lit):
    """On a committed lit family frame: the composed frame is closer to the
    path-traced beauty than direct light alone, and with every stage
    replaced by its ground truth closer still; what is left is light no
    stage models (interreflections), above the reference's noise floor."""
    from experiments import frame_budget

    frame, inputs = lit
    r = frame_budget.budget(LIT)
    mse = list(r["mse"].values())
    assert all(np.isfinite(mse)) and r["noise floor"] > 0
    beauty = frame.image("beauty")[..., :3]
    direct = frame.direct()[""][..., :3]
    assert mse[0] < np.mean((direct - beauty) ** 2)
    # Every stage replaced, the frame is recomposed exactly from its parts.
    assert r["recomposed max abs difference"] < 1e-5
    # The ray-traced reflections remove error; so does scoring against the
    # point sample (aliasing). Other stages may not: with the true ambient
    # visibility the frame loses the too-bright ambient term that stood in
    # for the interreflected light (docs/frame.md).
    assert r["share"]["reflections"] > 0 and r["share"]["aliasing"] > 0
    assert r["mse"]["+ aliasing (vs the point sample)"] > r["noise floor"]
    np.testing.assert_allclose(sum(r["share"].values()), 1.0, rtol=1e-9)
