"""GBuffer: construction checks, sky handling, view-space access."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ssfx

from .helpers import plane_gbuffer, raises_named, tilted_camera


def test_plane_gbuffer_sky_is_explicit_never_depth_zero():
    cam = tilted_camera(16, 12)
    gb = plane_gbuffer(cam, sky_rows=3)
    assert gb.shape == (12, 16)
    assert bool(jnp.all(gb.sky[:3]))
    assert bool(jnp.all(jnp.isinf(gb.view_z[gb.sky])))
    assert bool(jnp.all(gb.view_z[~gb.sky] > 0))
    np.testing.assert_array_equal(gb.material_id[gb.sky], 0)
    np.testing.assert_array_equal(gb.normal[gb.sky], 0.0)
    # Positions of covered pixels lie on the plane y = 0.
    np.testing.assert_allclose(gb.position[~gb.sky][:, 1], 0.0, atol=1e-4)


def test_view_normal_faces_the_camera():
    cam = tilted_camera(8, 6)
    gb = plane_gbuffer(cam)
    n_view = gb.view_normal(cam)
    covered = ~gb.sky
    assert bool(jnp.all(n_view[covered][:, 2] < 0))
    np.testing.assert_allclose(
        jnp.linalg.norm(n_view[covered], axis=-1), 1.0, rtol=1e-5
    )
    p_view = gb.view_position(cam)
    np.testing.assert_allclose(p_view[..., 2][covered], gb.view_z[covered], rtol=1e-5)


def test_finite_view_z_replaces_sky_and_has_finite_gradient():
    cam = tilted_camera(8, 6)
    gb = plane_gbuffer(cam, sky_rows=2)
    z = gb.finite_view_z()
    assert bool(jnp.all(jnp.isfinite(z)))
    assert float(z[0, 0]) == pytest.approx(float(jnp.max(gb.view_z[~gb.sky])))
    g = jax.grad(
        lambda v: jnp.sum(ssfx.GBuffer.from_view_z(cam, v, gb.normal).finite_view_z())
    )(gb.view_z)
    assert bool(jnp.all(jnp.isfinite(g)))


def test_shape_mismatch_and_dtype_errors_name_the_field():
    cam = tilted_camera(4, 3)
    gb = plane_gbuffer(cam)
    fields = {
        k: getattr(gb, k)
        for k in (
            "view_z",
            "position",
            "normal",
            "geo_normal",
            "albedo",
            "roughness",
            "material_id",
            "coverage",
        )
    }
    bad = dict(fields, albedo=jnp.zeros((3, 5, 3)))
    with raises_named("albedo"):
        ssfx.GBuffer(**bad)
    bad = dict(fields, roughness=jnp.zeros((3, 4, 1)))
    with raises_named("roughness"):
        ssfx.GBuffer(**bad)
    bad = dict(fields, material_id=jnp.zeros((3, 4)))
    with raises_named("material_id"):
        ssfx.GBuffer(**bad)
    bad = dict(fields, position=jnp.zeros((3, 4, 3), jnp.int32))
    with raises_named("position"):
        ssfx.GBuffer(**bad)
    with raises_named("view_z"):
        ssfx.GBuffer.from_view_z(cam, jnp.ones((4, 4)), jnp.ones((4, 4, 3)))


def test_gbuffer_vmaps_over_frames():
    cam = tilted_camera(8, 6)
    frames = jax.tree.map(
        lambda *a: jnp.stack(a), plane_gbuffer(cam), plane_gbuffer(cam, sky_rows=2)
    )
    counts = jax.vmap(lambda g: jnp.sum(g.sky))(frames)
    assert counts.tolist()[1] >= 16 and counts.tolist()[0] < counts.tolist()[1]


def test_material_ids_beyond_int32_are_an_error_not_a_wrap():
    cam = tilted_camera(4, 3)
    gb = plane_gbuffer(cam)
    ids = np.full((3, 4), 2**31 + 5, np.int64)
    with raises_named("material_id"):
        ssfx.GBuffer.from_view_z(cam, gb.view_z, gb.normal, material_id=ids)
    ok = ssfx.GBuffer.from_view_z(
        cam, gb.view_z, gb.normal, material_id=np.full((3, 4), 7, np.int64)
    )
    assert ok.material_id.dtype == jnp.int32 and int(ok.material_id[0, 0]) == 7
