"""Direct illumination from delta lights, and shadow maps: deferred shading's truth.

**Emitters.** `emitter_table(scene)` lists every Mitsuba emitter of a loaded
scene in `scene.emitters()` order (for `mi.load_dict` that is the order of the
scene description; index `k` is light `k` everywhere below), as `meta.json`'s
`emitters` holds them. Values are read back from Mitsuba itself:
`emitter.sample_direction` at a probe point one metre along the light's axis
gives the intensity (W/sr; `weight = I falloff / d^2`) or the irradiance
(W/m^2), and the emitter's `to_world` gives the position and the axis
(Mitsuba's spot and point lights look along their local `+z`):

- `{"type": "point", "position", "intensity": [r, g, b], "shadow": true}`
- `{"type": "spot", "position", "direction" (unit, the cone axis, the way the
  light travels), "intensity", "cutoff_angle", "beam_width" (radians),
  "shadow": true}`: Mitsuba's falloff is 1 for `theta <= beam_width`,
  `(cutoff_angle - theta) / (cutoff_angle - beam_width)` between, and 0 for
  `theta >= cutoff_angle`, `theta` the angle from the axis
  (`src/emitters/spot.cpp`, `falloff_curve`);
- `{"type": "directional", "direction" (unit, the way the light travels),
  "irradiance": [r, g, b] (W/m^2 on a surface facing the light), "shadow": true}`
- `{"type": "constant", "radiance": [r, g, b]}` (W/(m^2 sr))
- anything else: `{"type": "area" | "envmap" | <class name lowercased>,
  "supported": false}`.

**Definition.** For the G-buffer's surface interaction `si` at every pixel
centre (the same ray as `data_gen.gbuffer`: pixel-centre film position,
`sensor.sample_ray`, `scene.ray_intersect`), the direct illumination from
each delta emitter `k` (point, spot, directional; never the constant,
environment or area emitters) reflected toward the camera is

    L_k(x) = bsdf.eval(ctx, si, wo_k) * W_k(x),    V_k(x) in {0, 1}

with `(ds, W_k) = emitter.sample_direction(si, (0.5, 0.5))` (deterministic for
delta lights: `W = I falloff / d^2` for point and spot, `W = E` for
directional), `wo_k = si.to_local(ds.d)`, and `bsdf.eval` Mitsuba's BSDF value
*including* the cosine `cos(n, wo)` (the default `BSDFContext`, radiance
transport, every lobe). `V_k` is `not scene.ray_test(si.spawn_ray_to(ds.p))`.
The image is `sum_k L_k V_k`, summed in float32 in light order.

**Estimator.** None is needed: for delta lights every quantity is one exact
evaluation (no Monte Carlo noise, no standard error), done in float32 by
Mitsuba (vectorised on llvm, one pixel at a time on scalar; the two agree to
float32 rounding).

**Files.** `write_direct` stores `ref_direct.exr`: top-level RGB = `sum_k L_k
V_k`; layer `unshadowed` (RGB) = `sum_k L_k`; per delta light `k` the layers
`light_<k>` (RGB, `L_k`, unshadowed) and `visible_<k>` (`.Y`, 1 visible, 0
occluded); 0 everywhere at sky pixels; the camera; attributes
`data_gen.directLights` (`"0,1,3"`, the delta lights' indices) and
`data_gen.directVersion`. `read_direct` reads it without Mitsuba.

**Shadow maps.** For every delta light with `shadow: true`, `render_shadow_maps`
casts one ray per texel centre from the light's view and records the depth of
the first hit along the view's `+z` axis (world units; `+inf` where nothing is
hit), like `view_z`. Views are square, `size x size`, row 0 at the top, light
space `+x` right, `+y` up, `+z` forward (`p_light = world_to_light @ [p, 1]`,
a rigid map with the same handedness as ssfx cameras):

- spot: a perspective view from the light along its axis, full field of view
  `min(2 * cutoff_angle * 1.05, 170 deg)` in both axes;
- point: six 90-degree perspective faces along world `+x, -x, +y, -y, +z, -z`
  (faces 0..5; up is world `+y` for the x and z faces, world `+z` for the y
  faces); a point belongs to the face of the largest component of `p - light`;
- directional: an orthographic view along the light's direction covering the
  scene's bounding box (a square of half size `half_width = half_height`,
  the larger half extent plus 1%), its `z = 0` plane just before the box.

Texel `(i, j)` looks through `x = (2 (j + 0.5) / size - 1) tan(fov / 2)`,
`y = (1 - 2 (i + 0.5) / size) tan(fov / 2)` at `z = 1` (perspective) or starts
at `(x half_width, y half_height, 0)` (orthographic). `near`/`far` bound the
recorded depths (perspective: half the smallest and 1.01 times the largest
finite depth; orthographic: 0 and the box's depth). `write_shadow_maps` stores
them in `shadow_maps.exr`: layers `light<k>_face<f>` (`.Y`, the depth; `f` is 0
but for point lights), the top level repeating the first map, and per layer
the attributes `data_gen.shadow.<layer>.worldToLight` (M44d, the matrix as
is: row-major, column-vector convention, *not* transposed like
`worldToCamera`), `.projection` (`perspective` or `orthographic`), `.fovX`
(radians, perspective) or `.halfWidth`/`.halfHeight` (world units), `.near`,
`.far`, `.light`, `.face`, `.lightType`; `data_gen.shadowLayers` lists the
layers in order and `data_gen.shadowSize` the size. `read_shadow_maps` reads
them back without Mitsuba.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ssfx import frames as schema

DIRECT_VERSION = 1
"""Version of the direct reference and of the shadow maps; part of the settings."""

DEFAULT_SHADOW_SIZE = 256
#: Point, spot and directional: the emitters `ref_direct.exr` sums.
DELTA_TYPES = ("point", "spot", "directional")
#: Mitsuba class names of the emitters `emitter_table` describes.
_CLASS_TYPES = {
    "PointLight": "point",
    "SpotLight": "spot",
    "DirectionalEmitter": "directional",
    "ConstantBackgroundEmitter": "constant",
    "AreaLight": "area",
    "EnvironmentMapEmitter": "envmap",
}
#: Widest spot shadow map (full angle, degrees).
MAX_SPOT_FOV_DEG = 170.0
SPOT_MARGIN = 1.05
#: Rays per Mitsuba wavefront.
CHUNK_RAYS = 1 << 20
#: Cube-map faces of a point light: (forward, up) in world space.
CUBE_FACES = (
    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
)


def settings(shadow_size) -> dict:
    """The direct reference's settings as `meta.json` records them."""
    if (
        isinstance(shadow_size, bool)
        or not isinstance(shadow_size, int | np.integer)
        or not 1 <= shadow_size <= 8192
    ):
        raise ValueError(
            f"shadow map size must be an integer in 1..8192, got {shadow_size!r}"
        )
    return {"shadow_size": int(shadow_size), "version": DIRECT_VERSION}


# -- emitters ---------------------------------------------------------------------


def _vec(value, n: int = 3) -> np.ndarray:
    return np.asarray(value, np.float64).reshape(-1)[:n]


def _floats(value) -> list[float]:
    return [float(np.float32(v)) for v in np.asarray(value).reshape(-1)]


def _probe(emitter, p) -> tuple:
    """`(ds.p, ds.d, weight)` of `emitter.sample_direction` at point `p`."""
    import drjit as dr
    import mitsuba as mi

    it = dr.zeros(mi.SurfaceInteraction3f)
    it.p = mi.Point3f(*(float(v) for v in p))
    ds, weight = emitter.sample_direction(it, mi.Point2f(0.5, 0.5))
    return _vec(ds.p), _vec(ds.d), _vec(weight)


def _to_world(emitter) -> np.ndarray:
    import mitsuba as mi

    params = mi.traverse(emitter)
    m = params["to_world"] if "to_world" in params.keys() else emitter.world_transform()
    return np.asarray(m.matrix, np.float64).reshape(4, 4)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _scalar(params, key: str) -> float:
    return float(np.asarray(params[key], np.float64).reshape(-1)[0])


def describe_emitter(emitter) -> dict:
    """One entry of `emitter_table` (see the module docstring)."""
    import drjit as dr
    import mitsuba as mi

    name = emitter.class_name()
    kind = _CLASS_TYPES.get(name, name.lower())
    params = mi.traverse(emitter)
    if kind == "point":
        position = _vec(params["position"])
        _, _, weight = _probe(emitter, position + np.array([0.0, 0.0, 1.0]))
        return {
            "type": "point",
            "position": _floats(position),
            "intensity": _floats(weight),
            "shadow": True,
        }
    if kind == "spot":
        m = _to_world(emitter)
        position, axis = m[:3, 3], _unit(m[:3, 2])
        _, _, weight = _probe(emitter, position + axis)
        return {
            "type": "spot",
            "position": _floats(position),
            "direction": _floats(axis),
            "intensity": _floats(weight),
            "cutoff_angle": float(np.radians(_scalar(params, "cutoff_angle"))),
            "beam_width": float(np.radians(_scalar(params, "beam_width"))),
            "shadow": True,
        }
    if kind == "directional":
        _, d, weight = _probe(emitter, np.zeros(3))
        return {
            "type": "directional",
            "direction": _floats(_unit(-d)),
            "irradiance": _floats(weight),
            "shadow": True,
        }
    if kind == "constant":
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(0.0, 0.0, 1.0)
        return {"type": "constant", "radiance": _floats(_vec(emitter.eval(si)))}
    return {"type": kind, "supported": False}


def emitter_table(scene) -> list[dict]:
    """Every emitter of `scene`, in `scene.emitters()` order (`meta.json`)."""
    return [describe_emitter(e) for e in scene.emitters()]


def delta_lights(scene) -> list[tuple[int, object, dict]]:
    """`(k, emitter, entry)` of the scene's point, spot and directional lights."""
    return [
        (k, e, d)
        for k, (e, d) in enumerate((e, describe_emitter(e)) for e in scene.emitters())
        if d["type"] in DELTA_TYPES
    ]


# -- the direct reference ------------------------------------------------------------


def _film_rays(sensor):
    import drjit as dr
    import mitsuba as mi

    w, h = (int(v) for v in sensor.film().size())
    idx = dr.arange(mi.UInt32, w * h)
    x = mi.Float(idx % w) + 0.5
    y = mi.Float(idx // w) + 0.5
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x / w, y / h), mi.Point2f(0.5))
    return ray, w, h


def _direct_vectorized(scene, sensor, lights) -> tuple[dict, tuple[int, int]]:
    import drjit as dr
    import mitsuba as mi

    ray, w, h = _film_rays(sensor)
    si = scene.ray_intersect(ray)
    valid = si.is_valid()
    bsdf = si.bsdf(ray)
    ctx = mi.BSDFContext()
    out = {}
    for k, emitter, _ in lights:
        ds, weight = emitter.sample_direction(si, mi.Point2f(0.5, 0.5), valid)
        wo = si.to_local(ds.d)
        value = bsdf.eval(ctx, si, wo, valid) * weight
        value = dr.select(valid, value, 0.0)
        occluded = scene.ray_test(si.spawn_ray_to(ds.p), valid)
        visible = valid & ~occluded
        dr.eval(value, visible)
        out[k] = (
            np.asarray(value, np.float32).reshape(3, -1).T.reshape(h, w, 3),
            np.asarray(visible).reshape(h, w).astype(np.float32),
        )
    return out, (w, h)


def _direct_scalar(scene, sensor, lights) -> tuple[dict, tuple[int, int]]:
    import mitsuba as mi

    from .gbuffer import pixel_centre_rays

    w, h = (int(v) for v in sensor.film().size())
    out = {
        k: (np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32))
        for k, _, _ in lights
    }
    ctx = mi.BSDFContext()
    sample = mi.Point2f(0.5, 0.5)  # delta lights ignore it
    for i, j, ray in pixel_centre_rays(sensor, h, w):
        si = scene.ray_intersect(ray)
        if not si.is_valid():  # scalar masks do not protect calls
            continue
        bsdf = si.bsdf(ray)
        for k, emitter, _ in lights:
            ds, weight = emitter.sample_direction(si, sample)
            value = bsdf.eval(ctx, si, si.to_local(ds.d)) * weight
            out[k][0][i, j] = np.asarray(value, np.float32).reshape(-1)[:3]
            out[k][1][i, j] = 0.0 if scene.ray_test(si.spawn_ray_to(ds.p)) else 1.0
    return out, (w, h)


def render_direct(scene, sensor) -> dict[str, np.ndarray]:
    """The direct illumination of `scene`'s delta lights at `sensor`'s pixels.

    **Returns:** the layers of `ref_direct.exr`: `""` (the shadowed sum, RGB),
    `unshadowed` (RGB), and per delta light `k` `light_<k>` (RGB) and
    `visible_<k>` (`(h, w)`), float32.
    """
    import mitsuba as mi

    lights = delta_lights(scene)
    route = _direct_scalar if mi.variant().startswith("scalar") else _direct_vectorized
    if lights:
        per_light, (w, h) = route(scene, sensor, lights)
    else:
        per_light = {}
        w, h = (int(v) for v in sensor.film().size())
    total = np.zeros((h, w, 3), np.float32)
    unshadowed = np.zeros((h, w, 3), np.float32)
    layers: dict[str, np.ndarray] = {}
    for k, _, _ in lights:  # float32, in light order
        value, visible = per_light[k]
        total += value * visible[..., None]
        unshadowed += value
        layers[f"light_{k}"] = value
        layers[f"visible_{k}"] = visible
    return {"": total, "unshadowed": unshadowed, **layers}


def write_direct(path, layers: dict, *, camera, attributes=None,
                 overwrite: bool = False) -> Path:  # fmt: skip
    """Write `render_direct`'s layers as `ref_direct.exr`."""
    from ssfx.io import write_image

    lights = [int(k[len("light_") :]) for k in layers if k.startswith("light_")]
    return write_image(
        path,
        layers[""],
        camera=camera,
        layers={k: v for k, v in layers.items() if k},
        overwrite=overwrite,
        attributes={
            **(attributes or {}),
            "data_gen.reference": "direct",
            "data_gen.directLights": ",".join(str(k) for k in lights),
            "data_gen.directVersion": DIRECT_VERSION,
        },
    )


def read_direct(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """`ref_direct.exr`'s layers (no Mitsuba): `""` and `unshadowed` (RGB),
    `light_<k>` (RGB) and `visible_<k>` (`(h, w)`), float32."""
    from ssfx.io import read_layers

    raw = read_layers(path)
    if "" not in raw or "unshadowed" not in raw:
        raise ValueError(f"{path}: not a direct reference (no layer 'unshadowed')")
    return {k: np.asarray(v, np.float32) for k, v in raw.items()}


# -- shadow maps ----------------------------------------------------------------------


def look_matrix(origin, forward, up) -> np.ndarray:
    """World-to-light: rows `right, up, forward`, `right = forward x up`
    (light space `+x` right, `+y` up, `+z` forward, as ssfx cameras)."""
    f = _unit(forward)
    r = np.cross(f, np.asarray(up, np.float64))
    if np.linalg.norm(r) < 1e-6:
        r = np.cross(f, [0.0, 0.0, 1.0] if abs(f[1]) > 0.5 else [0.0, 1.0, 0.0])
    r = _unit(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = r, u, f
    m[:3, 3] = -m[:3, :3] @ np.asarray(origin, np.float64)
    return m


def _up_for(forward) -> list[float]:
    return [0.0, 0.0, 1.0] if abs(_unit(forward)[1]) > 0.99 else [0.0, 1.0, 0.0]


def _scene_box(scene) -> tuple[np.ndarray, np.ndarray]:
    box = scene.bbox()
    return _vec(box.min), _vec(box.max)


def light_views(scene, lights, size: int) -> list[dict]:
    """The shadow-map views of `lights` (`delta_lights` entries), without depth."""
    lo, hi = _scene_box(scene)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])  # fmt: skip
    views = []
    for k, _, entry in lights:
        if not entry.get("shadow", False):
            continue
        kind = entry["type"]
        base = {"light": k, "light_type": kind, "size": int(size)}
        if kind == "point":
            for f, (forward, up) in enumerate(CUBE_FACES):
                views.append({
                    **base, "face": f, "projection": "perspective",
                    "fov_x": math.pi / 2,
                    "world_to_light": look_matrix(entry["position"], forward, up),
                })  # fmt: skip
        elif kind == "spot":
            fov = min(2.0 * entry["cutoff_angle"] * SPOT_MARGIN,
                      math.radians(MAX_SPOT_FOV_DEG))  # fmt: skip
            views.append({
                **base, "face": 0, "projection": "perspective", "fov_x": fov,
                "world_to_light": look_matrix(
                    entry["position"], entry["direction"], _up_for(entry["direction"])
                ),
            })  # fmt: skip
        elif kind == "directional":
            d = _unit(entry["direction"])
            centre = 0.5 * (lo + hi)
            rot = look_matrix(centre, d, _up_for(d))
            local = (corners - centre) @ rot[:3, :3].T
            half = float(np.abs(local[:, :2]).max()) * 1.01 + 1e-6
            depth = float(np.abs(local[:, 2]).max())
            margin = 0.01 * depth + 1e-3
            origin = centre - d * (depth + margin)
            views.append({
                **base, "face": 0, "projection": "orthographic",
                "half_width": half, "half_height": half,
                "near": 0.0, "far": 2.0 * depth + 2.0 * margin,
                "world_to_light": look_matrix(origin, d, _up_for(d)),
            })  # fmt: skip
    return views


def _view_rays(view: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World origins, unit directions and the directions' light-space z, `(n, 3)`."""
    s = view["size"]
    c = (np.arange(s, dtype=np.float64) + 0.5) / s * 2.0 - 1.0
    x, y = np.meshgrid(c, -c)  # row 0 at the top (+y)
    m = view["world_to_light"]
    rot, origin = m[:3, :3], -m[:3, :3].T @ m[:3, 3]
    if view["projection"] == "perspective":
        t = math.tan(view["fov_x"] / 2)
        local = np.stack([x * t, y * t, np.ones_like(x)], -1).reshape(-1, 3)
        local /= np.linalg.norm(local, axis=-1, keepdims=True)
        o = np.broadcast_to(origin, local.shape)
        return o, local @ rot, local[:, 2]
    start = np.stack([x * view["half_width"], y * view["half_height"],
                      np.zeros_like(x)], -1).reshape(-1, 3)  # fmt: skip
    o = start @ rot + origin
    d = np.broadcast_to(rot[2], o.shape)
    return o, d, np.ones(o.shape[0])


def _first_hits(scene, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance to the first hit of each ray (`inf` for none)."""
    import mitsuba as mi

    n = o.shape[0]
    t = np.full(n, np.inf)
    if mi.variant().startswith("scalar"):
        for i in range(n):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i])))
            if si.is_valid():
                t[i] = float(si.t)
        return t
    for start in range(0, n, CHUNK_RAYS):
        sl = slice(start, start + CHUNK_RAYS)
        ray = mi.Ray3f(
            mi.Point3f(*(o[sl, i].astype(np.float32) for i in range(3))),
            mi.Vector3f(*(d[sl, i].astype(np.float32) for i in range(3))),
        )
        si = scene.ray_intersect(ray)
        hit = np.asarray(si.is_valid())
        t[sl] = np.where(hit, np.asarray(si.t, np.float64), np.inf)
    return t


def render_shadow_maps(
    scene, size: int = DEFAULT_SHADOW_SIZE, lights=None
) -> list[dict]:
    """Depth maps of every shadowing delta light (see the module docstring).

    **Returns:** one dict per map, in light then face order: `layer`, `light`,
    `face`, `light_type`, `size`, `projection`, `fov_x` or `half_width`/
    `half_height`, `near`, `far`, `world_to_light` (4x4 float64) and `depth`
    (`(size, size)` float32, `+inf` where nothing is hit).
    """
    size = settings(size)["shadow_size"]
    lights = delta_lights(scene) if lights is None else lights
    maps = []
    for view in light_views(scene, lights, size):
        o, d, dz = _view_rays(view)
        t = _first_hits(scene, o, d)
        depth = (t * dz).reshape(size, size).astype(np.float32)
        if view["projection"] == "perspective":
            finite = depth[np.isfinite(depth)]
            view["near"] = float(max(0.5 * finite.min(), 1e-4)) if finite.size else 0.01
            view["far"] = float(1.01 * finite.max()) if finite.size else 1.0
        view["layer"] = f"light{view['light']}_face{view['face']}"
        view["depth"] = depth
        maps.append(view)
    return maps


_SHADOW_PREFIX = "data_gen.shadow."


def write_shadow_maps(path, maps: list[dict], *, attributes=None,
                      overwrite: bool = False) -> Path:  # fmt: skip
    """Write `render_shadow_maps`'s maps as `shadow_maps.exr`."""
    from ssfx.io import write_image

    if not maps:
        raise ValueError("no shadow maps to write (the scene has no delta light)")
    attrs = {
        **(attributes or {}),
        "data_gen.reference": "shadow_maps",
        "data_gen.directVersion": DIRECT_VERSION,
        "data_gen.shadowSize": int(maps[0]["size"]),
        "data_gen.shadowLayers": ",".join(m["layer"] for m in maps),
    }
    for m in maps:
        p = f"{_SHADOW_PREFIX}{m['layer']}."
        attrs[p + "worldToLight"] = np.asarray(m["world_to_light"], np.float64)
        attrs[p + "projection"] = m["projection"]
        if m["projection"] == "perspective":
            attrs[p + "fovX"] = float(m["fov_x"])
        else:
            attrs[p + "halfWidth"] = float(m["half_width"])
            attrs[p + "halfHeight"] = float(m["half_height"])
        attrs[p + "near"] = float(m["near"])
        attrs[p + "far"] = float(m["far"])
        attrs[p + "light"] = int(m["light"])
        attrs[p + "face"] = int(m["face"])
        attrs[p + "lightType"] = m["light_type"]
    return write_image(
        path,
        maps[0]["depth"],
        layers={m["layer"]: m["depth"] for m in maps},
        overwrite=overwrite,
        attributes=attrs,
    )


def read_shadow_maps(path: str | os.PathLike) -> list[dict]:
    """`shadow_maps.exr` as `render_shadow_maps` returns it (no Mitsuba)."""
    return schema.read_shadow_maps(path)


# -- the frame-folder hook ----------------------------------------------------------


def render_and_write(
    scene, frame, folder, *, sensor, camera, attributes: dict,
    shadow_size: int = DEFAULT_SHADOW_SIZE,
) -> dict:  # fmt: skip
    """`render_direct` + shadow maps into a frame folder (`data_gen.render`'s
    hook); returns `{"direct": meta}` for `meta.json`'s references."""
    opts = settings(shadow_size)
    lights = delta_lights(scene)
    if not lights:
        raise ValueError(
            f"scene {frame.scene!r} has no point, spot or directional light: the "
            "direct reference needs one (try `ssfx render lights`)"
        )
    layers = render_direct(scene, sensor)
    attrs = {k: v for k, v in attributes.items() if k != "data_gen.spp"}
    write_direct(schema.reference_path(folder, "direct"), layers, camera=camera,
                 attributes=attrs, overwrite=True)  # fmt: skip
    maps = render_shadow_maps(scene, opts["shadow_size"], lights)
    files = [schema.reference_file("direct")]
    if maps:
        write_shadow_maps(Path(folder) / schema.SHADOW_MAPS, maps, attributes=attrs,
                          overwrite=True)  # fmt: skip
        files.append(schema.SHADOW_MAPS)
    covered = np.asarray(layers["unshadowed"]).any(-1)
    return {
        "direct": {
            "file": schema.reference_file("direct"),
            "files": files,
            "quantity": "direct illumination of the delta lights (point, spot, "
            "directional) at the G-buffer's surface points, bsdf.eval (cosine "
            "included) times the emitter's sample_direction weight, times a "
            "shadow-ray visibility (see data_gen.direct)",
            "lights": [k for k, _, _ in lights],
            "order": "sum over the delta lights in emitter order, float32: "
            "total += light_k * visible_k",
            "layers": ["unshadowed"]
            + [f"{n}_{k}" for k, _, _ in lights for n in ("light", "visible")],
            "shadow_maps": schema.SHADOW_MAPS if maps else None,
            "shadow_layers": [m["layer"] for m in maps],
            "shadow_size": opts["shadow_size"],
            "version": DIRECT_VERSION,
            "lit_fraction": float(covered.mean()),
            "mean": float(np.mean(layers[""])),
        }
    }
