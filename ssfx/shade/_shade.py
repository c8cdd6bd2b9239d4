"""The lighting pass: direct light from point, spot and directional lights
over the G-buffer, brute force or with tiled or clustered light culling.

For each covered pixel (surface point `x`, shading normal `n`, view
direction `v` to the camera, diffuse albedo `rho`, GGX alpha from the
G-buffer; the rest of its material from the material table) the outgoing
radiance toward the camera is

    L(x) = sum_lights f(v, l) cos(n, l) E_l(x) V_l(x) + L_env rho A(x)

with `f cos` the material's BRDF times cosine (`ssfx.shade._brdf`, Mitsuba's
`eval`), `l` the unit direction to the light, `V_l` its visibility (1
without a shadow term) and `E_l` the irradiance it delivers at normal
incidence:

- point / spot light: `E = I * falloff(angle to the axis) * W(d / radius) / d^2`,
  `d` the distance, `W(x) = clip(1 - x^4, 0, 1)^2` the light-volume window
  (1 for an unbounded light), `falloff` Mitsuba's spot profile;
- directional light: `E = irradiance`, `l = -direction`.

The ambient term `L_env rho A` is the constant environment seen by a
Lambertian surface of albedo `rho` under ambient visibility `A` (1 unless an
AO map is given); the specular part of the environment is the job of
screen-space reflections, not of this pass.

**Culling.** A bounded light (`radius < inf`) contributes exactly 0 beyond
its radius, so a pixel only needs the lights whose spheres reach it:

- *tiled* (`ShadeConfig(culling="tiled")`): the image is cut into
  `tile_px` square tiles; each tile's frustum (its four side planes through
  the camera and the depth range `[z_min, z_max]` of its surfaces) is tested
  against every light's sphere, and the first `max_lights` lights that pass
  form the tile's list; shading loops over the list.
- *clustered* (`culling="clustered"`): each tile's list is split again by
  `depth_slices` exponential slices of view depth (from the frame's nearest
  to its farthest surface), and a pixel loops over its cluster's list.

Both are conservative tests of the exact window, so they equal the brute
force sum up to float rounding. A tile or cluster with more lights than
`max_lights` is an error (raised by `eqx.error_if` when the result is used),
never a light silently lost.
"""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._camera import Camera
from .._checks import check_choice, check_int, check_shape, check_type
from .._gbuffer import GBuffer
from .._safe import safe_acos, safe_div
from .._screen import check_same_size, dot, unit
from ._brdf import (
    MIN_ALPHA,
    TRANSMITTANCE_RES,
    fresnel_conductor,
    fresnel_dielectric,
    ggx_d,
    smith_g1,
)
from ._scene import POINT_CONE, Lights, Materials

CULLING = ("none", "tiled", "clustered")

#: Largest world coordinate the pass shades (squared distances stay finite
#: in float32); a pixel beyond it is left unlit.
MAX_COORDINATE = 1e15

#: A local light closer to a point than this (world units) does not light it
#: (the inverse-square law has no finite value at the light).
MIN_DISTANCE = 1e-6


class ShadeConfig(eqx.Module):
    """Static settings of `shade` (changing one recompiles).

    **Arguments:**

    - `culling`: `"none"` (every light at every pixel, the brute force sum),
      `"tiled"` or `"clustered"` (see the module docstring). Culling needs
      every local light bounded (`Lights.radius` finite).
    - `tile_px`: tile size in pixels (default 16, the usual compute-shader
      group).
    - `depth_slices`: depth slices per tile for clustered culling (default 16).
    - `max_lights`: length of a tile's (or cluster's) light list (default 64).
      Clustered culling first gathers each tile's lights into a list of
      `depth_slices * max_lights` (the most its clusters can hold), then
      splits it by slice.
    """

    culling: str = eqx.field(static=True, default="none")
    tile_px: int = eqx.field(static=True, default=16)
    depth_slices: int = eqx.field(static=True, default=16)
    max_lights: int = eqx.field(static=True, default=64)

    def __check_init__(self):
        check_choice("culling", self.culling, CULLING)
        check_int("tile_px", self.tile_px, minimum=1)
        check_int("depth_slices", self.depth_slices, minimum=1)
        check_int("max_lights", self.max_lights, minimum=1)


# -- per-pixel surface data ---------------------------------------------------------


class _Surface(eqx.Module):
    x: tuple
    n: tuple
    v: tuple
    cos_v: Array
    alpha: Array
    diffuse: tuple  # per-channel coefficient of T_l * cos_l (already / pi)
    fresnel: object  # per-pixel Fresnel inputs
    plastic: Array | None  # (h, w) roughplastic mask, None if the table has none
    conductor: Array | None
    row: Array | None  # flat offset of the pixel's transmittance row
    table: Array | None
    lit: Array  # covered pixels with a shading model
    rho: tuple  # diffuse albedo (0 where unusable)
    sky: Array  # no surface, or one the pass cannot use


def _surface(gbuffer: GBuffer, camera: Camera, materials: Materials) -> _Surface:
    dtype = gbuffer.position.dtype
    sky = gbuffer.sky_for(camera)
    mid = jnp.where(sky, 0, gbuffer.material_id)
    count = len(materials.model)
    mid = jnp.clip(mid, 0, count - 1)
    models = np.array(materials.model)
    is_ = {m: np.asarray(models == m, np.float32) for m in set(materials.model)}

    def per_pixel(table_column):
        return jnp.take(jnp.asarray(table_column, dtype), mid)

    # A covered pixel whose position, normal or albedo is not a usable number
    # (NaN, inf, beyond MAX_COORDINATE) is left unlit, and its values are
    # replaced before any arithmetic sees them (finite gradients).
    def usable(a, bound):
        return jnp.all(jnp.isfinite(a) & (jnp.abs(a) < bound), axis=-1)

    good = (
        usable(gbuffer.position, MAX_COORDINATE)
        & usable(gbuffer.normal, 2.0)
        & usable(gbuffer.albedo, MAX_COORDINATE)
        & jnp.isfinite(gbuffer.roughness)
    )
    sky = sky | ~good
    mid = jnp.where(sky, 0, mid)
    position = jnp.where(good[..., None], gbuffer.position, 0.0)
    normal = jnp.where(good[..., None], gbuffer.normal, 0.0)
    x = tuple(position[..., i] for i in range(3))
    n = tuple(normal[..., i] for i in range(3))
    o = camera.origin.astype(dtype)
    v = unit(tuple(o[i] - x[i] for i in range(3)), (0.0, 0.0, 1.0))
    cos_v = dot(n, v)
    alpha = jnp.where(good, jnp.clip(gbuffer.roughness, MIN_ALPHA, 1e3), 1.0)
    lit = ~sky & (per_pixel(np.asarray(models != "none", np.float32)) > 0)
    rho = tuple(jnp.where(good, gbuffer.albedo[..., i], 0.0) for i in range(3))

    diffuse_mask = per_pixel(is_.get("diffuse", np.zeros(count, np.float32)))
    diffuse = [diffuse_mask * rho[i] / np.pi for i in range(3)]
    plastic = conductor = row = table = None
    fres = {}
    if "roughplastic" in is_:
        plastic = per_pixel(is_["roughplastic"])
        ior = jnp.take(materials.ior.astype(dtype), mid)
        fdr = jnp.take(materials.internal_reflectance.astype(dtype), mid)
        nonlin = per_pixel(np.asarray(materials.nonlinear, np.float32))
        table = materials.transmittance.astype(dtype).reshape(-1)
        row = mid * TRANSMITTANCE_RES
        t_v = _lerp_rows(table, row, cos_v)
        for i in range(3):
            den = 1.0 - jnp.where(nonlin > 0, rho[i] * fdr, fdr)
            coef = safe_div(rho[i], den * np.pi * ior * ior) * t_v
            diffuse[i] = diffuse[i] + plastic * coef
        fres["ior"] = ior
    if "roughconductor" in is_:
        conductor = per_pixel(is_["roughconductor"])
        fres["eta"] = tuple(
            jnp.take(materials.eta[:, i].astype(dtype), mid) for i in range(3)
        )
        fres["k"] = tuple(
            jnp.take(materials.k[:, i].astype(dtype), mid) for i in range(3)
        )
    fres["spec"] = tuple(
        jnp.take(materials.specular_reflectance[:, i].astype(dtype), mid)
        for i in range(3)
    )
    return _Surface(
        x=x,
        n=n,
        v=v,
        cos_v=cos_v,
        alpha=alpha,
        diffuse=tuple(diffuse),
        fresnel=fres,
        plastic=plastic,
        conductor=conductor,
        row=row,
        table=table,
        lit=lit,
        rho=rho,
        sky=sky,
    )


def _lerp_rows(table: Array, row: Array, mu: Array) -> Array:
    """Per-pixel linear interpolation in the flat table at offset `row`."""
    x = jnp.clip(mu, 0.0, 1.0) * (TRANSMITTANCE_RES - 1)
    i0 = jnp.clip(jnp.floor(x), 0, TRANSMITTANCE_RES - 2).astype(jnp.int32)
    t = x - i0
    lo = jnp.take(table, row + i0)
    hi = jnp.take(table, row + i0 + 1)
    return lo + t * (hi - lo)


def _reflect(s: _Surface, wl: tuple, irradiance: tuple) -> tuple:
    """`f(v, wl) cos(n, wl) * irradiance` per channel at every pixel of `s`
    (each of `l`, `irradiance` broadcasts against the image)."""
    cos_l = dot(s.n, wl)
    h = unit(tuple(s.v[i] + wl[i] for i in range(3)), s.n)
    cos_h = dot(s.n, h)
    cos_vh = dot(s.v, h)
    cos_lh = dot(wl, h)
    ok = s.lit & (s.cos_v > 0) & (cos_l > 0)
    lobe = None
    if s.plastic is not None or s.conductor is not None:
        d = ggx_d(cos_h, s.alpha)
        g = smith_g1(s.cos_v, cos_vh, s.alpha) * smith_g1(cos_l, cos_lh, s.alpha)
        lobe = safe_div(d * g, 4.0 * s.cos_v)
    t_l = 1.0
    if s.plastic is not None:
        t_l = jnp.where(s.plastic > 0, _lerp_rows(s.table, s.row, cos_l), 1.0)
        f_plastic = fresnel_dielectric(jnp.clip(cos_vh, 0.0, 1.0), s.fresnel["ior"])
    cos_l_pos = jnp.maximum(cos_l, 0.0)
    out = []
    for i in range(3):
        value = s.diffuse[i] * t_l * cos_l_pos
        if lobe is not None:
            f = 0.0
            if s.plastic is not None:
                f = s.plastic * f_plastic
            if s.conductor is not None:
                fc = fresnel_conductor(
                    jnp.clip(cos_vh, 0.0, 1.0), s.fresnel["eta"][i], s.fresnel["k"][i]
                )
                f = f + s.conductor * fc
            value = value + f * s.fresnel["spec"][i] * lobe
        out.append(jnp.where(ok, value * irradiance[i], 0.0))
    return tuple(out)


# -- lights -----------------------------------------------------------------------

#: Columns of the packed local-light table.
_P, _A, _I, _CC, _CB, _CUT, _INV, _R = 0, 3, 6, 9, 10, 11, 12, 13
_COLUMNS = 14


def _pack(lights: Lights, dtype) -> Array:
    """One row per local light: position, unit axis, intensity, cos(cutoff),
    cos(beam), cutoff, 1 / transition width, radius."""
    axis = lights.direction.astype(dtype)
    norm = jnp.sqrt(jnp.maximum(jnp.sum(axis * axis, -1, keepdims=True), 1e-30))
    cut = lights.cutoff_angle.astype(dtype)
    beam = lights.beam_width.astype(dtype)
    return jnp.concatenate(
        [
            lights.position.astype(dtype),
            axis / norm,
            lights.intensity.astype(dtype),
            jnp.cos(cut)[:, None],
            jnp.cos(beam)[:, None],
            cut[:, None],
            safe_div(1.0, cut - beam)[:, None],
            lights.radius.astype(dtype)[:, None],
        ],
        axis=1,
    )


def _local_irradiance(s: _Surface, row) -> tuple[tuple, tuple]:
    """Unit direction to a local light and its irradiance at every pixel;
    `row[j]` is column `j` of the packed light (scalars or image-shaped)."""
    p = (row[_P], row[_P + 1], row[_P + 2])
    dx = tuple(p[i] - s.x[i] for i in range(3))
    d2 = dot(dx, dx)
    # A light within MIN_DISTANCE of the point (on the surface) lights nothing.
    away = d2 > MIN_DISTANCE**2
    inv_d = jnp.where(away, jax.lax.rsqrt(jnp.where(away, d2, 1.0)), 0.0)
    wl = tuple(dx[i] * inv_d for i in range(3))
    # Spot falloff (Mitsuba's `spot`): the angle of -wl to the axis.
    cos_t = -dot(wl, (row[_A], row[_A + 1], row[_A + 2]))
    point = row[_CUT] >= POINT_CONE - 1e-6
    ramp = (row[_CUT] - safe_acos(cos_t)) * row[_INV]
    falloff = jnp.where(cos_t >= row[_CB], 1.0, ramp)
    falloff = jnp.where(point, 1.0, jnp.where(cos_t > row[_CC], falloff, 0.0))
    # Light-volume window (exactly 1 for an infinite radius).
    x2 = d2 * jnp.square(safe_div(1.0, row[_R]))
    window = jnp.square(jnp.clip(1.0 - x2 * x2, 0.0, 1.0))
    e = falloff * window * inv_d * inv_d
    return wl, tuple(row[_I + i] * e for i in range(3))


# -- visibility -------------------------------------------------------------------


def _visibility(
    visibility: Mapping[int, Array] | None, lights: Lights, shape, dtype
) -> tuple[Array, np.ndarray, list]:
    """The shadow terms as a stack `(S + 1, h, w)` (slot 0: all ones), the
    slot of each local light and the map (or None) of each directional one."""
    n, m = lights.count, lights.sun_count
    visibility = dict(visibility or {})
    for key in visibility:
        if not (isinstance(key, (int, np.integer)) and 0 <= int(key) < n + m):
            raise ValueError(
                f"`visibility` keys must be light indices in [0, {n + m}) (local "
                f"lights first, then directional ones), got {key!r}"
            )
        check_shape(f"visibility[{key}]", visibility[key], shape, "(height, width)")
    local = sorted(k for k in visibility if k < n)
    slots = np.zeros(max(n, 1), np.int32)
    maps = [jnp.ones(shape, dtype)]
    for s_, k in enumerate(local, start=1):
        slots[k] = s_
        maps.append(jnp.asarray(visibility[k], dtype))
    suns = [visibility.get(n + j) for j in range(m)]
    return jnp.stack(maps), slots, suns


# -- culling ----------------------------------------------------------------------


class LightLists(eqx.Module):
    """Per-tile (or per-cluster) light lists: `index` `(..., max_lights)`
    light numbers, `valid` whether each entry holds a light, `count` the
    number of lights that passed the test (more than `max_lights` is an
    overflow)."""

    index: Array
    valid: Array
    count: Array


def _tile_bounds(gbuffer: GBuffer, camera: Camera, tile: int):
    """Tile grid `(ty, tx)`, view-depth range of each tile's surfaces (empty
    tiles: `z_min = inf`), and the padded image shape."""
    h, w = camera.shape
    ty, tx = -(-h // tile), -(-w // tile)
    sky = gbuffer.sky_for(camera)
    z = jnp.where(sky, jnp.inf, gbuffer.view_z)
    pad = ((0, ty * tile - h), (0, tx * tile - w))
    zmin = jnp.pad(z, pad, constant_values=jnp.inf)
    zmax = jnp.pad(
        jnp.where(sky, -jnp.inf, gbuffer.view_z), pad, constant_values=-jnp.inf
    )
    zmin = zmin.reshape(ty, tile, tx, tile).min(axis=(1, 3))
    zmax = zmax.reshape(ty, tile, tx, tile).max(axis=(1, 3))
    return ty, tx, zmin, zmax


def _sphere_in_tiles(camera: Camera, centres, radius, ty, tx, tile, zmin, zmax):
    """`(ty, tx, n)`: does each light's sphere (view-space centres) meet each
    tile's frustum slab `[zmin, zmax]`? Conservative (plane tests)."""
    h, w = camera.shape
    f = camera.focal_px
    jx, jy = camera.jitter_px[0], camera.jitter_px[1]
    cx, cy, cz = centres
    # Side planes through the origin: x_px = f x / z + w/2 - jx (docs: pixel
    # centre convention), so the tile's columns [c0, c1] bound x / z.
    c0 = jnp.arange(tx) * tile
    r0 = jnp.arange(ty) * tile
    sx0 = (c0 - w / 2 + jx) / f
    sx1 = (jnp.minimum(c0 + tile, w) - w / 2 + jx) / f
    sy0 = -(jnp.minimum(r0 + tile, h) - h / 2 + jy) / f  # y up: rows grow down
    sy1 = -(r0 - h / 2 + jy) / f

    def dist(slope, coord, sign):
        # Signed distance to the plane coord = slope * z, inside positive.
        return (
            sign * (coord[None, None] - slope * cz[None, None]) / jnp.sqrt(1 + slope**2)
        )

    r = radius[None, None]
    inside = (
        (dist(sx0[None, :, None], cx, 1.0) >= -r)
        & (dist(sx1[None, :, None], cx, -1.0) >= -r)
        & (dist(sy0[:, None, None], cy, 1.0) >= -r)
        & (dist(sy1[:, None, None], cy, -1.0) >= -r)
        & (cz[None, None] + r >= zmin[..., None])
        & (cz[None, None] - r <= zmax[..., None])
    )
    return inside


def _select(mask: Array, k: int) -> LightLists:
    """The first `k` set entries along the last axis of `mask`."""
    n = mask.shape[-1]
    score = jnp.where(mask, n - jnp.arange(n), 0)
    top, index = jax.lax.top_k(score, min(k, n))
    valid = top > 0
    if k > n:  # pad to the static list length
        pad = [(0, 0)] * (mask.ndim - 1) + [(0, k - n)]
        index = jnp.pad(index, pad)
        valid = jnp.pad(valid, pad)
    return LightLists(index=index, valid=valid, count=jnp.sum(mask, -1))


def light_lists(
    gbuffer: GBuffer, camera: Camera, lights: Lights, config: ShadeConfig
) -> LightLists:
    """The light lists of `config.culling` (`"tiled"`: `(ty, tx, max_lights)`;
    `"clustered"`: `(ty, tx, depth_slices, max_lights)`), for inspection and
    for the benchmark; `shade` builds them itself."""
    if config.culling == "none":
        raise ValueError('`light_lists` needs `config.culling` "tiled" or "clustered"')
    dtype = gbuffer.position.dtype
    tile = config.tile_px
    ty, tx, zmin, zmax = _tile_bounds(gbuffer, camera, tile)
    p = jax.lax.stop_gradient(lights.position.astype(dtype))
    c = camera.world_to_view(p)
    centres = (c[:, 0], c[:, 1], c[:, 2])
    radius = jax.lax.stop_gradient(lights.radius.astype(dtype))
    cam = jax.lax.stop_gradient(camera)
    zmin, zmax = jax.lax.stop_gradient((zmin, zmax))
    inside = _sphere_in_tiles(cam, centres, radius, ty, tx, tile, zmin, zmax)
    if config.culling == "tiled":
        return _select(inside, config.max_lights)
    # A tile's lights are the union of its clusters' lists: at most
    # `depth_slices * max_lights` of them without some cluster overflowing.
    tile_capacity = min(lights.count, config.depth_slices * config.max_lights)
    lists = _select(inside, tile_capacity)
    # Clustered: split each tile's list by exponential depth slices.
    lo, hi = _depth_range(zmin, zmax)
    z0, z1 = _slice_edges(zmin, zmax, lo, hi, config.depth_slices)
    cz = centres[2][lists.index]  # (ty, tx, k)
    r = radius[lists.index]
    meets = (
        lists.valid[:, :, None, :]
        & (cz[:, :, None, :] + r[:, :, None, :] >= z0[..., None])
        & (cz[:, :, None, :] - r[:, :, None, :] <= z1[..., None])
        & (z0 <= z1)[..., None]
    )
    sub = _select(meets, config.max_lights)
    index = jnp.take_along_axis(
        jnp.broadcast_to(lists.index[:, :, None, :], meets.shape), sub.index, axis=-1
    )
    count = jnp.where(
        lists.count[..., None] > tile_capacity, lists.count[..., None], sub.count
    )
    return LightLists(index=index, valid=sub.valid, count=count)


# -- the pass ---------------------------------------------------------------------


def shade(
    gbuffer: GBuffer,
    camera: Camera,
    lights: Lights,
    materials: Materials,
    *,
    visibility: Mapping[int, Float[Array, "h w"]] | None = None,
    ambient_visibility: Float[Array, "h w"] | None = None,
    config: ShadeConfig = ShadeConfig(),  # noqa: B008 (immutable, static)
) -> Float[Array, "h w 3"]:
    """Deferred shading: the direct light reflected toward the camera.

    **Arguments:**

    - `gbuffer`, `camera`: the frame (positions, shading normals, albedo,
      roughness and material ids are read).
    - `lights`: `Lights` (point, spot, directional, constant environment).
    - `materials`: `Materials`, the table `material_id` indexes.
    - `visibility`: optional shadow terms, `{light index: (h, w) map in
      [0, 1]}`, local lights numbered first, then directional ones
      (`ssfx.shade.light_index` maps emitter records to these numbers); a
      light without a map is unshadowed. `shadow_visibility` makes one from a
      shadow map.
    - `ambient_visibility`: optional `(h, w)` ambient visibility (an AO map)
      multiplying the environment term.
    - `config`: `ShadeConfig` (culling).

    **Returns:** linear RGB radiance `(h, w, 3)`; 0 at sky pixels.
    """
    check_type("gbuffer", gbuffer, GBuffer)
    check_type("camera", camera, Camera)
    check_type("lights", lights, Lights)
    check_type("materials", materials, Materials)
    check_type("config", config, ShadeConfig)
    check_same_size(gbuffer, camera)
    if config.culling != "none" and lights.count and not lights.bounded:
        raise ValueError(
            f"`config.culling={config.culling!r}` needs bounded lights (finite "
            "`Lights.radius`); build them with `Lights.from_emitters(..., "
            "threshold=...)` or use culling='none'"
        )
    dtype = gbuffer.position.dtype
    shape = camera.shape
    s = _surface(gbuffer, camera, materials)
    stack, slots, sun_maps = _visibility(visibility, lights, shape, dtype)
    zero = jnp.zeros(shape, dtype)
    acc = (zero, zero, zero)

    # Directional lights: every pixel.
    for j in range(lights.sun_count):
        d = lights.sun_direction[j].astype(dtype)
        d = d / jnp.sqrt(jnp.sum(d * d))
        e = tuple(lights.sun_irradiance[j, i].astype(dtype) for i in range(3))
        if sun_maps[j] is not None:
            e = tuple(e[i] * jnp.asarray(sun_maps[j], dtype) for i in range(3))
        c = _reflect(s, (-d[0], -d[1], -d[2]), e)
        acc = tuple(acc[i] + c[i] for i in range(3))

    if lights.count:
        packed = _pack(lights, dtype)
        if config.culling == "none":
            local = _brute(s, packed, stack, jnp.asarray(slots), shape)
        else:
            lists = light_lists(gbuffer, camera, lights, config)
            lists = eqx.error_if(
                lists,
                jnp.any(lists.count > config.max_lights),
                f"a {'tile' if config.culling == 'tiled' else 'cluster'} holds more "
                f"lights than ShadeConfig.max_lights={config.max_lights}: raise it "
                "or bound the lights more tightly",
            )
            local = _culled(
                gbuffer, camera, s, packed, stack, jnp.asarray(slots), lists, config
            )
        acc = tuple(acc[i] + local[i] for i in range(3))

    env = lights.environment.astype(dtype)
    av = 1.0 if ambient_visibility is None else jnp.asarray(ambient_visibility, dtype)
    out = [jnp.where(s.sky, 0.0, acc[i] + env[i] * s.rho[i] * av) for i in range(3)]
    return jnp.stack(out, axis=-1)


def _brute(s, packed, stack, slots, shape):
    """Every local light at every pixel: a loop over the lights, each step
    rematerialised under `grad` (memory of one step, not of all)."""

    @jax.checkpoint
    def contribution(row, slot):
        wl, e = _local_irradiance(s, tuple(row[j] for j in range(_COLUMNS)))
        vis = stack[slot]
        return _reflect(s, wl, tuple(e[i] * vis for i in range(3)))

    def body(acc, xs):
        row, slot = xs
        c = contribution(row, slot)
        return tuple(acc[i] + c[i] for i in range(3)), None

    zero = jnp.zeros(shape, packed.dtype)
    acc, _ = jax.lax.scan(body, (zero, zero, zero), (packed, slots))
    return acc


def _tiles(a: Array, tile: int, ty: int, tx: int) -> Array:
    """`(h, w)` image to `(ty, tile, tx, tile)` blocks, padded by repeating
    the edge (masks with False): the padding is a copy of real pixels, so no
    arithmetic on it is singular, and it is cut off again (`_untile`)."""
    h, w = a.shape
    pad = ((0, ty * tile - h), (0, tx * tile - w))
    if a.dtype == jnp.bool_:
        a = jnp.pad(a, pad, constant_values=False)
    else:
        a = jnp.pad(a, pad, mode="edge")
    return a.reshape(ty, tile, tx, tile)


def _untile(a: Array, h: int, w: int) -> Array:
    ty, tile, tx, _ = a.shape
    return a.reshape(ty * tile, tx * tile)[:h, :w]


def _culled(gbuffer, camera, s, packed, stack, slots, lists, config):
    """The local lights of each tile's (or cluster's) list: a loop over list
    positions; tiled steps read one light per tile (broadcast over its
    pixels), clustered steps one light per pixel (its cluster's)."""
    h, w = camera.shape
    tile = config.tile_px
    ty, tx = -(-h // tile), -(-w // tile)
    table = s.table

    def blocks(a):
        return _tiles(a, tile, ty, tx)

    st = jax.tree_util.tree_map(
        blocks, eqx.tree_at(lambda q: q.table, s, None, is_leaf=lambda x: x is None)
    )
    st = eqx.tree_at(lambda q: q.table, st, table, is_leaf=lambda x: x is None)
    stack_b = jax.vmap(blocks)(stack)  # (S + 1, ty, tile, tx, tile)

    if config.culling == "tiled":
        index, valid = lists.index, lists.valid  # (ty, tx, k)

        @jax.checkpoint
        def contribution(idx, ok):
            rows = packed[idx]  # (ty, tx, C)
            row = tuple(rows[:, None, :, None, j] for j in range(_COLUMNS))
            wl, e = _local_irradiance(st, row)
            slot = jnp.broadcast_to(slots[idx][:, None, :, None], (ty, tile, tx, tile))
            vis = jnp.take_along_axis(stack_b, slot[None], axis=0)[0]
            vis = vis * ok[:, None, :, None]
            return _reflect(st, wl, tuple(e[i] * vis for i in range(3)))

    else:
        # The pixel's cluster: its tile and the depth slice of its surface.
        _, _, zmin, zmax = _tile_bounds(gbuffer, camera, tile)
        lo, hi = _depth_range(zmin, zmax)
        z0, z1 = _slice_edges(zmin, zmax, lo, hi, config.depth_slices)
        sl = _pixel_slice(blocks(gbuffer.finite_view_z(camera=camera)), z0, z1)
        tile_id = (
            jnp.arange(ty)[:, None, None, None] * tx
            + jnp.arange(tx)[None, None, :, None]
        )
        cluster = tile_id * config.depth_slices + sl  # (ty, tile, tx, tile)
        k = lists.index.shape[-1]
        index = lists.index.reshape(-1, k)
        valid = lists.valid.reshape(-1, k)

        @jax.checkpoint
        def contribution(idx, ok):
            idx = jnp.take(idx, cluster)  # this position of each pixel's list
            ok = jnp.take(ok, cluster)
            rows = packed[idx]  # (ty, tile, tx, tile, C)
            row = tuple(rows[..., j] for j in range(_COLUMNS))
            wl, e = _local_irradiance(st, row)
            vis = jnp.take_along_axis(stack_b, slots[idx][None], axis=0)[0] * ok
            return _reflect(st, wl, tuple(e[i] * vis for i in range(3)))

    xs = (jnp.moveaxis(index, -1, 0), jnp.moveaxis(valid, -1, 0))

    def body(acc, x):
        c = contribution(*x)
        return tuple(acc[i] + c[i] for i in range(3)), None

    zero = jnp.zeros((ty, tile, tx, tile), packed.dtype)
    acc, _ = jax.lax.scan(body, (zero, zero, zero), xs)
    return tuple(_untile(a, h, w) for a in acc)


def _depth_range(zmin, zmax):
    """The nearest and farthest surface depth of the frame (1 and 1.001 if
    it has none), the range the depth slices divide."""
    lo = jnp.min(zmin)
    lo = jnp.where(jnp.isfinite(lo), lo, 1.0)
    hi = jnp.max(jnp.where(jnp.isfinite(zmax), zmax, lo))
    return lo, jnp.maximum(hi, lo * (1 + 1e-3))


def _slice_edges(zmin, zmax, lo, hi, s):
    edges = lo * (hi / lo) ** (jnp.arange(s + 1) / s)
    z0 = jnp.maximum(edges[:-1][None, None, :], zmin[..., None])
    z1 = jnp.minimum(edges[1:][None, None, :], zmax[..., None])
    z1 = jnp.where(jnp.arange(s) == s - 1, zmax[..., None], z1)
    z0 = jnp.where(jnp.arange(s) == 0, zmin[..., None], z0)
    return z0, z1


def _pixel_slice(z, z0, z1):
    """The slice `s` of each pixel: the first whose `[z0, z1]` holds its depth."""
    s = z0.shape[-1]
    zb = z[..., None]  # (ty, tile, tx, tile, 1)
    lo = z0[:, None, :, None, :]
    hi = z1[:, None, :, None, :]
    inside = (zb >= lo) & (zb <= hi)
    first = jnp.argmax(inside, axis=-1)
    return jnp.where(jnp.any(inside, -1), first, s - 1).astype(jnp.int32)


__all__ = [
    "CULLING",
    "LightLists",
    "ShadeConfig",
    "light_lists",
    "shade",
]
