"""data_gen.ao_causes: the reference AO rays sorted by what screen space sees.

Known answers on tiny analytic scenes (48x36): an open crease seen from its
open side holds every occluder in the depth buffer; a wall outside the frame
makes all occlusion off-screen, with the crease's closed form as its amount;
a pole in front of a wall hides its back (hidden occluders) and leaves empty
space behind it (thin-geometry false occlusion). And the rays are the
reference's: the AV equals `data_gen.ao.render_ao`'s bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

import data_gen
from data_gen import ao, ao_causes
from data_gen.description import Transform
from data_gen.scenes import CameraSpec

from .test_data_gen_ao import crease_occlusion

RES = (48, 36)
VISIBLE, OFF_SCREEN, HIDDEN, THIN = range(4)

pytestmark = pytest.mark.mitsuba


@pytest.fixture(scope="module")
def variant():
    pytest.importorskip("mitsuba")
    name = data_gen.set_variant()
    if name.startswith("scalar"):
        pytest.skip("ao_causes needs a vectorised Mitsuba variant")
    return name


def _frame(scene_dict, camera: CameraSpec, res=RES):
    import mitsuba as mi

    mi_scene = mi.load_dict(scene_dict)
    sensor = data_gen.make_sensor(camera, res)
    gbuffer, cam, _ = data_gen.render_gbuffer(mi_scene, sensor)
    return mi_scene, gbuffer, cam


def _disk(*transforms):
    import mitsuba as mi

    t = mi.ScalarTransform4f()
    for name, args in transforms:
        t = getattr(t, name)(*args)
    return {"type": "disk", "to_world": t.scale(1000)}


def _crease_dict():
    """Floor y = 0 (normal +y) and wall x = 0 (normal +x), 1 km disks."""
    return {
        "type": "scene",
        "floor": _disk(("rotate", ([1, 0, 0], -90))),
        "wall": _disk(("rotate", ([0, 1, 0], 90))),
    }


@pytest.fixture(scope="module")
def crease(variant):
    camera = CameraSpec(
        Transform.look_at([1.6, 1.0, 2.2], [0.25, 0.25, 0.0], [0, 1, 0]), 60.0
    )
    return _frame(_crease_dict(), camera)


def _looking_down(camera_x: float) -> CameraSpec:
    """2 m above the floor, looking straight down; image right is world +x."""
    return CameraSpec(
        Transform.look_at([camera_x, 2.0, 0.0], [camera_x, 0.0, 0.0], [0, 0, -1]),
        60.0,
    )


def _ball_on_screen(gbuffer, camera, radius):
    """Pixels whose whole ball of `radius` projects inside the image: the
    8 corners of its bounding cube do (a convex set in front of the camera
    projects to the convex hull of its corners' projections)."""
    import jax.numpy as jnp

    p = np.asarray(gbuffer.position, np.float64)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    ok = np.asarray(gbuffer.coverage) > 0
    for c in corners:
        xy, z = camera.project(jnp.asarray(p + radius * c, jnp.float32))
        xy, z = np.asarray(xy), np.asarray(z)
        ok &= (z > 0) & (xy[..., 0] >= 0) & (xy[..., 0] < camera.width)
        ok &= (xy[..., 1] >= 0) & (xy[..., 1] < camera.height)
    return ok


def test_rays_are_the_references(crease):
    """Same seed, radii and spp: the AV is render_ao's to the bit, and the
    three occluded classes add up to its occlusion."""
    mi_scene, gbuffer, camera = crease
    for falloff in ("constant", "smooth"):
        kw = dict(radii=(0.25, 1.0), falloff=falloff, spp=32, seed=7)
        causes = ao_causes.render_causes(mi_scene, gbuffer, camera, **kw)
        av, _ = ao.render_ao(mi_scene, gbuffer, camera, **kw)
        assert causes.av.shape == av.shape and causes.av.dtype == np.float32
        np.testing.assert_array_equal(causes.av, av)
        f = causes.fractions
        assert f.shape == (2, RES[1], RES[0], 4) and f.dtype == np.float32
        assert f.min() >= 0 and f.sum(-1).max() <= 1 + 1e-6
        np.testing.assert_allclose(1 - f[..., :3].sum(-1), av, atol=2e-6)
        assert (1 - av).mean() > 0.02  # the crease occludes something
    again = ao_causes.render_causes(mi_scene, gbuffer, camera, **kw)
    np.testing.assert_array_equal(again.fractions, causes.fractions)
    other = ao_causes.render_causes(mi_scene, gbuffer, camera, **{**kw, "seed": 8})
    assert not np.array_equal(other.fractions, causes.fractions)


def test_open_crease_is_all_visible(crease):
    """Seen from the open quadrant every point of it is visible: no hidden
    occluder, no empty space behind the depth buffer, and no off-screen
    occluder where a pixel's whole ball lies on screen."""
    mi_scene, gbuffer, camera = crease
    radii = (0.25, 1.0)
    causes = ao_causes.render_causes(mi_scene, gbuffer, camera, radii=radii, spp=64)
    assert np.all(causes.cause("hidden") == 0)
    assert np.all(causes.cause("thin") == 0)
    for k, r in enumerate(radii):
        on_screen = _ball_on_screen(gbuffer, camera, r)
        assert on_screen.sum() > 50
        assert np.all(causes.cause("off_screen")[k][on_screen] == 0)
        visible = causes.cause("visible")[k][on_screen]
        np.testing.assert_allclose(visible, 1 - causes.av[k][on_screen], atol=2e-6)
        assert visible.mean() > 0.02
    # Near the image border large radii do reach off-screen occluders.
    assert causes.cause("off_screen")[1].max() > 0.1


def test_jittered_camera_projects_like_ssfx_camera(variant):
    """With a principal-point offset of several pixels, the open crease is
    still all visible: hit points are projected with the jitter, as
    `ssfx.Camera` does (a sign error would shift them by twice the jitter,
    far beyond the one-pixel tolerance)."""
    import mitsuba as mi

    camera = CameraSpec(
        Transform.look_at([1.6, 1.0, 2.2], [0.25, 0.25, 0.0], [0, 1, 0]), 60.0
    )
    mi_scene = mi.load_dict(_crease_dict())
    sensor = data_gen.make_sensor(camera, RES, jitter_px=(3.0, -2.0))
    gbuffer, cam, _ = data_gen.render_gbuffer(mi_scene, sensor)
    np.testing.assert_allclose(np.asarray(cam.jitter_px), [3.0, -2.0], atol=1e-5)
    causes = ao_causes.render_causes(mi_scene, gbuffer, cam, radii=(0.5,), spp=32)
    assert np.all(causes.cause("hidden") == 0)
    assert np.all(causes.cause("thin") == 0)
    assert causes.cause("visible").mean() > 0.02


def test_wall_outside_the_frame_is_all_off_screen(variant):
    """Looking down at the floor with the wall just left of the frame: every
    occluded ray is off-screen, by the crease's closed form F(d / R)."""
    mi_scene, gbuffer, camera = _frame(_crease_dict(), _looking_down(1.5))
    radius, spp = 1.0, 256
    causes = ao_causes.render_causes(
        mi_scene, gbuffer, camera, radii=(radius,), spp=spp, seed=1
    )
    off = causes.cause("off_screen")[0].astype(np.float64)
    for name in ("visible", "hidden", "thin"):
        assert np.all(causes.cause(name) == 0), name
    d = np.asarray(gbuffer.position, np.float64)[..., 0]  # distance to the wall
    assert d.min() > 0.3 and d.min() < 0.5  # the wall is just off-screen
    exact = np.vectorize(lambda a: crease_occlusion(a))(d / radius)
    sigma = np.sqrt(exact * (1 - exact) / spp) + 1.0 / spp
    assert np.abs(off - exact).max() < 5 * sigma.max()
    assert abs((off - exact).mean()) < 0.005
    assert off[d >= radius].max() == 0 and off.max() > 0.1


def test_off_screen_share_grows_as_the_camera_leaves_the_wall(variant):
    shares, visible = [], []
    for x in (0.3, 0.8, 1.5):
        mi_scene, gbuffer, camera = _frame(_crease_dict(), _looking_down(x))
        causes = ao_causes.render_causes(
            mi_scene, gbuffer, camera, radii=(1.0,), spp=64
        )
        f = causes.fractions[0].reshape(-1, 4).sum(0)
        shares.append(f[OFF_SCREEN] / f[:3].sum())
        visible.append(f[VISIBLE] / f[:3].sum())
    assert shares[0] < shares[1] < shares[2], shares
    assert shares[0] < 0.5 and shares[2] == 1.0, shares
    assert visible[0] > 0.4 and visible[2] == 0.0, visible


@pytest.fixture(scope="module")
def pole(variant):
    """A wall z = 0 facing the camera, a 10 cm pole 0.3 m in front of it."""
    import mitsuba as mi

    t = mi.ScalarTransform4f()
    wall = {"type": "rectangle", "to_world": t.scale([4.0, 4.0, 1.0])}
    pole = {
        "type": "cylinder",
        "p0": [0.0, -3.0, 0.3],
        "p1": [0.0, 3.0, 0.3],
        "radius": 0.05,
    }
    camera = CameraSpec(Transform.look_at([0, 0, 2], [0, 0, 0], [0, 1, 0]), 60.0)
    with_pole = _frame({"type": "scene", "wall": wall, "pole": pole}, camera)
    without = _frame({"type": "scene", "wall": wall}, camera)
    return with_pole, without


def test_pole_in_front_of_a_wall_hides_occluders_and_fakes_others(pole):
    (mi_scene, gbuffer, camera), (mi_bare, gb_bare, cam_bare) = pole
    radius = 0.5
    bare = ao_causes.render_causes(mi_bare, gb_bare, cam_bare, radii=(radius,))
    assert np.all(bare.fractions == 0) and np.all(bare.av == 1)

    causes = ao_causes.render_causes(
        mi_scene, gbuffer, camera, radii=(radius,), spp=128
    )
    p = np.asarray(gbuffer.position, np.float64)
    on_wall = (np.abs(p[..., 2]) < 1e-4) & (np.asarray(gbuffer.coverage) > 0)
    x = np.abs(p[..., 0])
    near, far = on_wall & (x < 0.3), on_wall & (x > 0.7)
    assert near.sum() > 20 and far.sum() > 20
    thin, hidden = causes.cause("thin")[0], causes.cause("hidden")[0]
    # Rays from the wall toward the camera pass behind the pole's depth-buffer
    # column without hitting the pole: false occlusion, only near the pole.
    assert thin[near].mean() > 0.05, thin[near].mean()
    assert np.all(thin[far] == 0)
    # The pole's back, facing the wall, is what those rays hit: not in the
    # depth buffer.
    assert hidden[near].mean() > 0.01, hidden[near].mean()
    assert np.all(hidden[far] == 0) and np.all(causes.av[0][far] == 1)


def test_frame_causes_uses_the_frames_reference_rays(variant, tmp_path):
    folders = data_gen.render_scene(
        "crease",
        tmp_path,
        resolution=(32, 24),
        spp=1,
        refs=("beauty", "ao"),
        ao_radii=(0.25, 1.0),
        ao_spp=16,
        previews=False,
        progress=False,
    )
    causes = ao_causes.frame_causes(folders[0])
    reference = ao.read_ao(folders[0] / "ref_ao.exr")
    assert causes.radii == (0.25, 1.0) and causes.spp == 16
    for k, r in enumerate(causes.radii):
        np.testing.assert_array_equal(causes.av[k], reference[r][0])
    fewer = ao_causes.frame_causes(folders[0], spp=4)
    assert fewer.spp == 4 and not np.array_equal(fewer.av, causes.av)
    with pytest.raises(ValueError, match="meta.json"):
        ao_causes.frame_causes(tmp_path)


def test_bad_settings_are_refused(crease):
    mi_scene, gbuffer, camera = crease
    cases = [
        (dict(radii=(-1.0,)), "radius"),
        (dict(spp=1), "spp"),
        (dict(steps=0), "steps"),
        (dict(tolerance_px=0.0), "tolerance_px"),
        (dict(falloff="cubic"), "falloff"),
        (dict(seed=-1), "seed"),
    ]
    for kwargs, word in cases:
        with pytest.raises(ValueError, match=word):
            ao_causes.render_causes(mi_scene, gbuffer, camera, **kwargs)
    with pytest.raises(ValueError, match="camera"):
        ao_causes.render_causes(mi_scene, gbuffer, None)
    small = data_gen.make_sensor(_looking_down(1.0), (8, 6))
    _, other_camera, _ = data_gen.render_gbuffer(mi_scene, small)
    with pytest.raises(ValueError, match="camera"):
        ao_causes.render_causes(mi_scene, gbuffer, other_camera)
    causes = ao_causes.render_causes(mi_scene, gbuffer, camera, radii=(0.5,), spp=2)
    with pytest.raises(ValueError, match="cause"):
        causes.cause("shadow")
    with pytest.raises(ValueError, match="radius"):
        causes.index(0.7)
    assert causes.index(0.5) == 0
