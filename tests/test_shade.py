"""ssfx.shade: closed forms, culling against brute force, gradients, hostile inputs."""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx
from ssfx import shade as S

from ._ao_scenes import crease_materials as _crease, facing_plane, to_float64
from .helpers import check_directional_derivative, raises_named

#: Compiled once per configuration: the tests' many calls would otherwise
#: dispatch op by op.
shade = eqx.filter_jit(S.shade)

DIFFUSE = [{"model": "none"}, {"model": "diffuse"}]
CU = {"model": "roughconductor", "eta": [0.27, 0.68, 1.32], "k": [3.61, 2.62, 2.29]}
PLASTIC = {"model": "roughplastic", "alpha": 0.2, "eta": 1.49}


@functools.cache
def _materials(dtype=jnp.float32):
    return S.Materials.create(
        [{"model": "none"}, {"model": "diffuse"}, CU, PLASTIC], dtype=dtype
    )


def _lights(n=24, threshold=None, seed=0, dtype=jnp.float32):
    rng = np.random.default_rng(seed)
    em = [
        {
            "type": "point",
            "position": rng.uniform([-0.5, 0.1, -2.0], [2.0, 2.0, 0.5]).tolist(),
            "intensity": rng.uniform(0.05, 0.5, 3).tolist(),
        }
        for _ in range(n)
    ]
    em.append(
        {
            "type": "spot",
            "position": [1.0, 1.6, -1.2],
            "direction": [-0.4, -1.0, 0.5],
            "intensity": [3.0, 2.5, 2.0],
            "cutoff_angle": 0.5,
            "beam_width": 0.3,
        }
    )
    em.append(
        {
            "type": "directional",
            "direction": [0.3, -1.0, 0.4],
            "irradiance": [0.5, 0.5, 0.4],
        }
    )
    return S.Lights.from_emitters(em, threshold=threshold, dtype=dtype)


# -- closed forms -------------------------------------------------------------------


def test_point_light_on_a_lambertian_plane_is_the_closed_form():
    cam, gb = facing_plane(17, 13, depth=4.0)
    lp = np.array([0.7, -0.4, -1.5])
    lights = S.Lights.create(points=[{"position": lp, "intensity": [2.0, 1.0, 0.5]}])
    out = np.asarray(shade(gb, cam, lights, S.Materials.create(DIFFUSE)))
    x = np.asarray(gb.position, np.float64)
    d = lp - x
    d2 = np.sum(d * d, -1)
    cos = d[..., 2] * -1.0 / np.sqrt(d2)  # normal (0, 0, -1)
    want = 0.8 / np.pi * np.array([2.0, 1.0, 0.5]) * (cos / d2)[..., None]
    np.testing.assert_allclose(out, want, rtol=2e-5)


def test_spot_falloff_and_directional_light():
    cam, gb = facing_plane(33, 25, depth=4.0)
    spot = {
        "position": [0.0, 0.0, -1.0],
        "direction": [0.0, 0.0, 1.0],
        "intensity": [1.0, 1.0, 1.0],
        "cutoff_angle": 0.4,
        "beam_width": 0.2,
    }
    out = np.asarray(
        shade(gb, cam, S.Lights.create(spots=[spot]), S.Materials.create(DIFFUSE))
    )
    x = np.asarray(gb.position, np.float64)
    d = np.array(spot["position"]) - x
    dist = np.linalg.norm(d, axis=-1)
    theta = np.arccos(np.clip(-d[..., 2] / dist, -1, 1))
    falloff = np.where(theta <= 0.2, 1.0, np.clip((0.4 - theta) / 0.2, 0, 1))
    want = 0.8 / np.pi * falloff * (d[..., 2] * -1 / dist) / dist**2
    np.testing.assert_allclose(out[..., 0], want, rtol=1e-4, atol=1e-7)
    assert (
        (falloff == 0).any()
        and (falloff == 1).any()
        and ((falloff > 0) & (falloff < 1)).any()
    )
    sun = S.Lights.create(
        suns=[{"direction": [0.0, -0.6, 0.8], "irradiance": [2.0, 2.0, 2.0]}]
    )
    out = np.asarray(shade(gb, cam, sun, S.Materials.create(DIFFUSE)))
    np.testing.assert_allclose(out, 0.8 / np.pi * 2.0 * 0.8, rtol=1e-5)


def test_constant_environment_term_is_albedo_times_radiance_times_ambient_visibility():
    cam, gb = facing_plane(9, 7)
    lights = S.Lights.create(environment=[0.5, 1.0, 2.0])
    av = jnp.linspace(0, 1, 63).reshape(7, 9)
    out = np.asarray(
        shade(gb, cam, lights, S.Materials.create(DIFFUSE), ambient_visibility=av)
    )
    np.testing.assert_allclose(
        out, 0.8 * np.array([0.5, 1.0, 2.0]) * np.asarray(av)[..., None], rtol=1e-6
    )


def test_conductor_fresnel_is_one_at_grazing_and_the_normal_incidence_formula():
    eta, k = 0.27, 3.61
    f0 = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)
    c = jnp.array([1.0, 1e-8])
    f = np.asarray(S.fresnel_conductor(c, eta, k))
    np.testing.assert_allclose(f, [f0, 1.0], rtol=1e-5)


def test_dielectric_fresnel_and_the_smooth_limit_of_the_plastic_interface():
    eta = 1.5
    f = np.asarray(S.fresnel_dielectric(jnp.array([1.0, -1.0, -0.2]), eta))
    np.testing.assert_allclose(f[:2], ((eta - 1) / (eta + 1)) ** 2, rtol=1e-6)
    assert f[2] == 1.0  # total internal reflection from inside
    # A nearly smooth interface transmits 1 - F(mu) (away from grazing).
    with jax.enable_x64(True):
        table, fdr = S.rough_transmittance(jnp.float64(1e-3), jnp.float64(eta))
        mu = np.linspace(0, 1, S.TRANSMITTANCE_RES)
        want = 1 - np.asarray(S.fresnel_dielectric(jnp.asarray(mu), eta))
        sel = mu > 0.3
        np.testing.assert_allclose(np.asarray(table)[sel], want[sel], atol=2e-3)
        # Smooth internal diffuse reflectance of eta = 1.5:
        # 1 - (1 - 0.0920) / eta^2 ~ 0.596
        # (the hemispherical average of the external reflectance is 0.0920).
        assert 0.58 < float(fdr) < 0.61


# -- culling --------------------------------------------------------------------------


@pytest.mark.parametrize("culling", ["tiled", "clustered"])
def test_culling_equals_the_brute_force_sum(culling):
    cam, gb = _crease()
    lights = _lights(40, threshold=0.5)
    mats = _materials()
    assert 0.3 < float(np.mean(np.asarray(lights.radius))) < 1.5
    brute = shade(gb, cam, lights, mats)
    cfg = S.ShadeConfig(culling=culling, tile_px=8, depth_slices=4, max_lights=48)
    culled = shade(gb, cam, lights, mats, config=cfg)
    np.testing.assert_allclose(
        np.asarray(culled), np.asarray(brute), rtol=1e-5, atol=1e-6
    )
    lists = S.light_lists(gb, cam, lights, cfg)
    # Culling culls: fewer lights per tile (cluster) than there are.
    assert float(np.mean(np.asarray(lists.count))) < 0.6 * lights.count


def test_light_volume_error_is_within_its_stated_bound():
    cam, gb = facing_plane(17, 13, depth=2.0)
    gb = eqx.tree_at(lambda g: g.albedo, gb, jnp.ones_like(gb.albedo))
    rng = np.random.default_rng(1)
    recs = [
        {
            "type": "point",
            "position": [*rng.uniform(-3, 3, 2), -rng.uniform(0.2, 6)],
            "intensity": [1.0, 1.0, 1.0],
        }
        for _ in range(30)
    ]
    threshold = 0.05
    mats = S.Materials.create(DIFFUSE)
    exact = shade(gb, cam, S.Lights.from_emitters(recs), mats)
    bounded = shade(gb, cam, S.Lights.from_emitters(recs, threshold=threshold), mats)
    err = np.max(np.abs(np.asarray(bounded) - np.asarray(exact)))
    bound = len(recs) * S.WINDOW_ERROR * threshold / np.pi  # albedo 1, cos <= 1
    assert 0 < err <= bound


def test_an_overfull_tile_is_an_error_not_a_lost_light():
    cam, gb = _crease(24, 18)
    lights = _lights(20, threshold=0.01)  # every light reaches every tile
    cfg = S.ShadeConfig(culling="tiled", tile_px=8, max_lights=4)
    with pytest.raises(Exception, match="max_lights"):
        jax.block_until_ready(shade(gb, cam, lights, _materials(), config=cfg))


def test_culling_needs_bounded_lights_and_visibility_keys_are_checked():
    cam, gb = _crease(16, 12)
    with raises_named("culling"):
        S.shade(
            gb, cam, _lights(3), _materials(), config=S.ShadeConfig(culling="tiled")
        )
    with raises_named("visibility"):
        S.shade(gb, cam, _lights(3), _materials(), visibility={99: jnp.ones((12, 16))})
    with raises_named("visibility"):
        S.shade(gb, cam, _lights(3), _materials(), visibility={0: jnp.ones((3, 3))})
    with raises_named("beam_width"):
        S.Lights.create(
            spots=[
                {
                    "position": [0, 0, 0],
                    "intensity": 1.0,
                    "cutoff_angle": 0.2,
                    "beam_width": 0.5,
                }
            ]
        )
    with pytest.raises(ValueError, match="area"):
        S.Lights.from_emitters([{"type": "area", "supported": False}])
    assert S.Lights.from_emitters([{"type": "area"}], unsupported="skip").count == 0
    with pytest.raises(ValueError, match="beckmann"):
        S.Materials.create(
            [{"model": "roughconductor", "distribution": "beckmann", "eta": 1, "k": 1}]
        )


def test_visibility_multiplies_its_light_only():
    cam, gb = _crease(16, 12)
    lights, mats = _lights(3), _materials()
    lights = eqx.tree_at(lambda q: q.sun_irradiance, lights, 0 * lights.sun_irradiance)
    half = jnp.full((12, 16), 0.5)
    base = shade(gb, cam, lights, mats)
    only = [
        shade(
            gb,
            cam,
            eqx.tree_at(
                lambda q: q.intensity,
                lights,
                lights.intensity * (jnp.arange(lights.count) == i)[:, None],
            ),
            mats,
        )
        for i in range(lights.count)
    ]
    shaded = shade(gb, cam, lights, mats, visibility={1: half})
    np.testing.assert_allclose(
        np.asarray(shaded), np.asarray(base - 0.5 * only[1]), rtol=1e-5, atol=1e-6
    )


# -- gradients (float64 central differences) ------------------------------------------


def _line_check(fn, tree, direction, what):
    """The derivative of `fn` along `direction` at `tree` against central
    differences (float64), and a finite gradient everywhere."""

    @jax.jit
    def value(t):
        return fn(jax.tree_util.tree_map(lambda a, d: a + t * d, tree, direction))

    grad = jax.jit(jax.grad(fn))(tree)
    leaves = jax.tree_util.tree_leaves(grad)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves), what
    check_directional_derivative(value, jax.jit(jax.grad(value)), what=what)


def _directions(tree, fields, seed):
    rng = np.random.default_rng(seed)

    def pick(path, a):
        name = jax.tree_util.keystr(path)
        if any(f in name for f in fields) and jnp.issubdtype(a.dtype, jnp.floating):
            return jnp.asarray(rng.standard_normal(a.shape) * 0.01, a.dtype)
        return jnp.zeros_like(a) if jnp.issubdtype(a.dtype, jnp.floating) else a

    return jax.tree_util.tree_map_with_path(pick, tree)


@pytest.mark.parametrize(
    "culling, fields",
    [
        (
            "none",
            ("position", "intensity", "direction", "cutoff_angle", "sun_irradiance"),
        ),
        pytest.param("tiled", ("position", "intensity"), marks=pytest.mark.slow),
    ],
)
def test_gradients_wrt_lights_match_central_differences(culling, fields):
    with jax.enable_x64(True):
        cam, gb = _crease(24, 18, dtype=jnp.float64)
        lights = _lights(
            6, threshold=None if culling == "none" else 0.3, dtype=jnp.float64
        )
        mats = _materials(jnp.float64)
        cfg = S.ShadeConfig(culling=culling, tile_px=8, max_lights=8)
        u = jnp.asarray(np.random.default_rng(3).standard_normal((18, 24, 3)))

        def loss(lt):
            return jnp.sum(u * shade(gb, cam, lt, mats, config=cfg))

        params, static = eqx.partition(lights, eqx.is_inexact_array)
        dirs = _directions(params, fields, 4)
        _line_check(
            lambda p: loss(eqx.combine(p, static)), params, dirs, f"lights ({culling})"
        )


def test_gradients_wrt_materials_and_gbuffer_match_central_differences():
    with jax.enable_x64(True):
        cam, gb = _crease(24, 18, dtype=jnp.float64)
        lights = _lights(4, dtype=jnp.float64)
        u = jnp.asarray(np.random.default_rng(5).standard_normal((18, 24, 3)))

        def loss(tree):
            mats, g = tree
            return jnp.sum(u * shade(g, cam, lights, mats))

        tree = (_materials(jnp.float64), gb)
        params, static = eqx.partition(tree, eqx.is_inexact_array)
        fields = ("eta", "k", "specular", "ior", "transmittance", "internal")
        fields += ("position", "normal", "albedo", "roughness")
        dirs = _directions(params, fields, 6)
        _line_check(
            lambda p: loss(eqx.combine(p, static)), params, dirs, "tables, G-buffer"
        )

        # The plastic interface's transmittance table is differentiable in
        # alpha and eta. (Its internal reflectance is too, but a quadrature
        # over the total-internal-reflection edge, whose square-root kinks
        # cross the nodes, has no central difference to compare with.)
        def table_sum(a):
            return jnp.sum(S.rough_transmittance(a[0], a[1])[0])

        a0 = jnp.array([0.2, 1.49])
        g = jax.grad(table_sum)(a0)
        eps = 1e-6
        fd = [
            (table_sum(a0 + eps * e) - table_sum(a0 - eps * e)) / (2 * eps)
            for e in jnp.eye(2)
        ]
        np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-5)


# -- hostile inputs -------------------------------------------------------------------


def test_hostile_gbuffer_gives_finite_outputs_and_gradients():
    cam, gb = _crease(24, 18)
    vz = np.asarray(gb.view_z).copy()
    vz[0, :4] = [np.nan, -1.0, 0.0, 1e30]
    pos = np.asarray(gb.position).copy()
    pos[1, :3] = [np.nan, np.inf, 1e30]
    nrm = np.asarray(gb.normal).copy()
    nrm[2, :3] = 0.0
    rough = np.asarray(gb.roughness).copy()
    rough[3, :3] = [0.0, 1e-12, 5.0]
    gb = eqx.tree_at(
        lambda g: (g.view_z, g.position, g.normal, g.roughness),
        gb,
        tuple(jnp.asarray(a) for a in (vz, pos, nrm, rough)),
    )
    lights = _lights(5, threshold=0.3)
    # A light sitting on a surface point.
    lights = eqx.tree_at(
        lambda q: q.position, lights, lights.position.at[0].set(gb.position[10, 10])
    )
    mats = _materials()
    # Clustered culling runs the tiled path's code too (tiles, lists).
    for culling in ("clustered",):
        cfg = S.ShadeConfig(culling=culling, tile_px=8, max_lights=8)
        out = shade(gb, cam, lights, mats, config=cfg)
        assert bool(jnp.all(jnp.isfinite(out)))
        g = eqx.filter_grad(
            lambda tree, cfg=cfg: jnp.sum(
                shade(tree[1], cam, tree[0], mats, config=cfg)
            )
        )
        params = eqx.filter(g((lights, gb)), eqx.is_inexact_array)
        assert all(
            bool(jnp.all(jnp.isfinite(a))) for a in jax.tree_util.tree_leaves(params)
        )


# -- shadow maps ----------------------------------------------------------------------


def _floor_and_blocker():
    """A floor y = 0 seen from above, a spot light above, the shadow map
    of the floor with a square blocker at y = 1 (depths analytic)."""
    cam = ssfx.Camera.look_at(
        [0.0, 4.0, -0.01],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        fov_x_deg=60.0,
        width=32,
        height=32,
    )
    from .helpers import plane_gbuffer

    gb = plane_gbuffer(cam)
    light = ssfx.Camera.look_at(
        [0.0, 3.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        fov_x_deg=90.0,
        width=64,
        height=64,
    )
    rays = np.asarray(light.view_rays(), np.float64)  # world directions
    o = np.asarray(light.origin, np.float64)
    t_floor = -o[1] / rays[..., 1]
    p = o + t_floor[..., None] * rays
    t_block = (1.0 - o[1]) / rays[..., 1]
    pb = o + t_block[..., None] * rays
    blocked = (np.abs(pb[..., 0]) < 0.5) & (np.abs(pb[..., 2]) < 0.5)
    depth_floor = np.asarray(light.view_z_from_position(jnp.asarray(p)))
    depth_block = np.asarray(light.view_z_from_position(jnp.asarray(pb)))
    depth = np.where(blocked, depth_block, depth_floor)
    sm = S.ShadowMap(
        depth=depth,
        world_to_light=light.world_to_camera,
        projection="perspective",
        fov_x=np.pi / 2,
    )
    return cam, gb, sm


def test_shadow_map_pcf_finds_the_blockers_shadow():
    cam, gb, sm = _floor_and_blocker()
    vis = np.asarray(S.shadow_visibility(gb, sm))
    x = np.asarray(gb.position)
    # The exact shadow of the square |x|, |z| < 0.5 at y = 1 cast from
    # (0, 3, 0) on y = 0 is |x|, |z| < 0.75.
    inside = (np.abs(x[..., 0]) < 0.55) & (np.abs(x[..., 2]) < 0.55)
    outside = (np.abs(x[..., 0]) > 0.85) | (np.abs(x[..., 2]) > 0.85)
    assert vis[inside].max() < 0.05 and vis[outside].min() > 0.95
    # Without bias, the floor shadows itself (acne): the bias is what lets it be lit.
    acne = np.asarray(S.shadow_visibility(gb, sm, S.ShadowParams(bias=0.0)))
    assert acne[outside].mean() < 0.9


@pytest.mark.slow
def test_shadow_gradients_wrt_params_match_central_differences():
    with jax.enable_x64(True):
        cam, gb, sm = _floor_and_blocker()
        gb, sm = to_float64((gb, sm))
        u = jnp.asarray(np.random.default_rng(2).standard_normal(gb.shape))
        p0 = S.ShadowParams(bias=1.0, softness=0.3, pcf_radius=1.3)

        def loss(p):
            return jnp.sum(u * S.shadow_visibility(gb, sm, p))

        dirs = S.ShadowParams(bias=0.2, softness=0.05, pcf_radius=0.2)
        _line_check(loss, p0, dirs, "ShadowParams")
