"""Shadow maps: a light's depth image, filtered into a shadow term (PCF).

A `ShadowMap` is the depth of the first surface seen from a light, rendered
with the camera conventions of the G-buffer (light space `+x` right, `+y`
up, `+z` along the view; depth along `+z`, world units; `+inf` where nothing
is hit), in a perspective projection (spot lights, the six faces of a point
light's cube) or an orthographic one (directional lights).

`shadow_visibility` projects each G-buffer point `p` into the map (depth
`z_p` along the light's axis, texel position `(u, v)`) and compares it with
the stored depths around it, percentage-closer filtering (Reeves et al.
1987): each texel `t` within the kernel passes with

    lit(t) = sigmoid((d_t + b - z_p) / (softness * s)),
    b = bias * s * (1 + min(tan theta, MAX_SLOPE)),

with `s` the world size of one texel at the point (`z_p 2 tan(fov_x / 2) / W`
for a perspective map, `2 half_width / W` for an orthographic one) and
`theta` the angle between the point's normal and the direction to the
light: a *slope-scaled* bias in texels, the depth a surface can move within
one texel, so one setting serves maps of any resolution and lights at any
distance (`ssfx.smooth_step`; the hard test as `softness -> 0`). The texels are
combined with bilinear weights of `(u, v)` (the hardware 2x2 PCF) on a
square of `(2 K + 1)^2` offsets, offset `o` weighing
`clip(pcf_radius + 1/2 - |o|_inf, 0, 1)` (`K = ShadowConfig.max_radius`), so
the term is continuous in the point, the bias, the softness and the kernel
radius, which a fit can tune (`ShadowParams`). A point outside every map of
the light (behind it, beyond its frustum) is lit.
"""

from __future__ import annotations

import collections
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._camera import _as_float
from .._checks import check_choice, check_int, check_shape, check_type
from .._gbuffer import GBuffer
from .._params import Params, param
from .._safe import safe_div, safe_sqrt, smooth_step

PROJECTIONS = ("perspective", "orthographic")

#: Largest `tan` of the angle between normal and light direction the slope
#: term of the bias follows (beyond: grazing light, where a bias cannot help).
MAX_SLOPE = 10.0


class ShadowMap(eqx.Module):
    """One depth image seen from a light.

    **Arguments:**

    - `depth`: `(H, W)` depth along the light's `+z` axis, world units,
      `+inf` where no surface is seen.
    - `world_to_light`: 4x4 rigid transform, world to light space (`+x`
      right, `+y` up, `+z` forward; column vectors).
    - `projection`: `"perspective"` or `"orthographic"`.
    - `fov_x`: full horizontal field of view, radians (perspective).
    - `half_width`, `half_height`: half extents of the view, world units
      (orthographic).
    """

    depth: Float[Array, "H W"] = eqx.field(converter=_as_float)
    world_to_light: Float[Array, "4 4"] = eqx.field(converter=_as_float)
    projection: str = eqx.field(static=True, default="perspective")
    fov_x: Float[Array, ""] = eqx.field(converter=_as_float, default=np.pi / 2)
    half_width: Float[Array, ""] = eqx.field(converter=_as_float, default=1.0)
    half_height: Float[Array, ""] = eqx.field(converter=_as_float, default=1.0)

    def __check_init__(self):
        check_shape("depth", self.depth, (None, None), "(height, width)")
        check_shape("world_to_light", self.world_to_light, (4, 4))
        check_choice("projection", self.projection, PROJECTIONS)

    @classmethod
    def from_record(cls, record) -> ShadowMap:
        """A map from one entry of `Frame.shadow_maps()` (keys `depth`,
        `world_to_light`, `projection`, `fov_x` or `half_width`/`half_height`)."""
        return cls(
            depth=np.asarray(record["depth"], np.float32),
            world_to_light=np.asarray(record["world_to_light"], np.float32).reshape(
                4, 4
            ),
            projection=str(record["projection"]),
            fov_x=float(record.get("fov_x", np.pi / 2)),
            half_width=float(record.get("half_width", 1.0)),
            half_height=float(record.get("half_height", 1.0)),
        )


def group_shadow_maps(
    records: Sequence[Mapping], index: Mapping[int, int] | None = None
) -> dict[int, list[ShadowMap]]:
    """The shadow maps of `Frame.shadow_maps()` records, grouped by light:
    `{emitter record position: [ShadowMap, ...]}` (a point light's six cube
    faces in order), or keyed by light number with `index` (`light_index`),
    the keys `shade`'s `visibility` takes."""
    groups: dict[int, list[ShadowMap]] = {}
    for rec in records:
        key = int(rec["light"]) if index is None else index[int(rec["light"])]
        groups.setdefault(key, []).append(ShadowMap.from_record(rec))
    return groups


class ShadowParams(Params):
    """Continuous (fittable) values of `shadow_visibility`.

    - `bias`: depth bias, texels of the map (>= 0), slope-scaled (see the
      module docstring): a stored depth within the bias in front of the
      point still lets it be lit (against the self-shadowing "acne" of a
      map's finite resolution).
    - `softness`: width of the depth comparison, texels (> 0).
    - `pcf_radius`: kernel radius, texels of the map (>= 0; 0 is the 2x2
      bilinear comparison alone).

    Defaults: `bias` 1.5 and `softness` 0.1 texels, `pcf_radius` 1 (the
    usual 3x3 kernel). Against the ray-traced visibility of the `lights`
    scene a bias of 1-1.5 texels is best at 128^2 and at 512^2 texels alike,
    and a kernel only blurs what are hard shadows (docs/shading.md).
    """

    bias: Float[Array, ""] = param(1.5, unit="pixels", ge=0)
    softness: Float[Array, ""] = param(0.1, unit="pixels", gt=0)
    pcf_radius: Float[Array, ""] = param(1.0, unit="pixels", ge=0)


class ShadowConfig(eqx.Module):
    """Static settings of `shadow_visibility`: `max_radius`, the half-width
    of the offset square in texels (`pcf_radius` beyond `max_radius - 1/2`
    is cut off; default 2)."""

    max_radius: int = eqx.field(static=True, default=2)

    def __check_init__(self):
        check_int("max_radius", self.max_radius, minimum=0)


def _project(m: ShadowMap, p: tuple) -> tuple[Array, Array, Array, Array]:
    """Texel coordinates `(u, v)` (continuous, texel centres at `i + 1/2`),
    depth along the axis, and whether the point lies in the map's frustum."""
    w2l = m.world_to_light
    q = [
        w2l[i, 0] * p[0] + w2l[i, 1] * p[1] + w2l[i, 2] * p[2] + w2l[i, 3]
        for i in range(3)
    ]
    hgt, wid = m.depth.shape
    if m.projection == "perspective":
        f = wid / (2.0 * jnp.tan(m.fov_x / 2.0))
        front = q[2] > 1e-6
        z = jnp.where(front, q[2], 1.0)
        u = f * q[0] / z + wid / 2.0
        v = -f * q[1] / z + hgt / 2.0
    else:
        front = q[2] > 0
        u = (q[0] / m.half_width + 1.0) * (wid / 2.0)
        v = (1.0 - q[1] / m.half_height) * (hgt / 2.0)
    inside = front & (u >= 0) & (u <= wid) & (v >= 0) & (v <= hgt)
    return u, v, q[2], inside


def _texel_and_direction(m: ShadowMap, p: tuple, z: Array):
    """The world size of one texel at the point (depth `z`) and the unit
    direction from the point to the light (`-axis` for an orthographic map)."""
    w2l = m.world_to_light
    rot = w2l[:3, :3]
    wid = m.depth.shape[1]
    if m.projection == "perspective":
        # Behind the light (outside the map, masked) a texel of 1 keeps the
        # comparison's width positive, and its gradient finite.
        texel = jnp.where(z > 1e-6, z, 1.0) * (2.0 * jnp.tan(m.fov_x / 2.0) / wid)
        origin = -(rot.T @ w2l[:3, 3])
        d = tuple(origin[i] - p[i] for i in range(3))
        inv = jax.lax.rsqrt(jnp.maximum(d[0] ** 2 + d[1] ** 2 + d[2] ** 2, 1e-30))
        to_light = tuple(d[i] * inv for i in range(3))
    else:
        texel = jnp.full_like(z, 2.0 * m.half_width / wid)
        to_light = tuple(-rot[2, i] for i in range(3))
    return texel, to_light


def _pcf(m: ShadowMap, u, v, z, offset, width, params, config: ShadowConfig) -> Array:
    hgt, wid = m.depth.shape
    depth = m.depth
    far = jnp.where(jnp.isfinite(depth), depth, 0.0)
    empty = ~jnp.isfinite(depth)
    x = u - 0.5
    y = v - 0.5
    x0 = jnp.floor(jax.lax.stop_gradient(x))
    y0 = jnp.floor(jax.lax.stop_gradient(y))
    fx, fy = x - x0, y - y0
    k = config.max_radius
    total = jnp.zeros_like(u)
    weight_sum = jnp.zeros_like(u)
    for oy in range(-k, k + 1):
        for ox in range(-k, k + 1):
            w_o = jnp.clip(params.pcf_radius + 0.5 - max(abs(ox), abs(oy)), 0.0, 1.0)
            lit = 0.0
            for dy, wy in ((0, 1.0 - fy), (1, fy)):
                for dx, wx in ((0, 1.0 - fx), (1, fx)):
                    cx = jnp.clip(x0 + ox + dx, 0, wid - 1).astype(jnp.int32)
                    cy = jnp.clip(y0 + oy + dy, 0, hgt - 1).astype(jnp.int32)
                    d = far[cy, cx]
                    t = smooth_step(d + offset - z, width)
                    t = jnp.where(empty[cy, cx], 1.0, t)
                    lit = lit + wx * wy * t
            total = total + w_o * lit
            weight_sum = weight_sum + w_o
    return safe_div(total, weight_sum, fallback=1.0)


def shadow_visibility(
    gbuffer: GBuffer,
    maps: ShadowMap | Sequence[ShadowMap],
    params: ShadowParams = ShadowParams(),  # noqa: B008 (immutable)
    *,
    config: ShadowConfig = ShadowConfig(),  # noqa: B008 (immutable, static)
) -> Float[Array, "h w"]:
    """A light's shadow term at every G-buffer point, from its shadow map(s).

    **Arguments:**

    - `gbuffer`: the frame's G-buffer (`position` is read).
    - `maps`: the light's `ShadowMap`, or the six faces of a point light's
      cube (a point uses the face whose frustum holds it; on a shared edge,
      the mean of the faces).
    - `params`: `ShadowParams` (bias, softness, kernel radius).
    - `config`: `ShadowConfig` (largest kernel).

    **Returns:** `(h, w)` visibility in [0, 1] (1 lit), the `visibility`
    entry of `ssfx.shade.shade` for that light.
    """
    check_type("gbuffer", gbuffer, GBuffer)
    check_type("params", params, ShadowParams)
    check_type("config", config, ShadowConfig)
    maps = [maps] if isinstance(maps, ShadowMap) else list(maps)
    if not maps:
        raise ValueError("`maps` must hold at least one ShadowMap")
    for i, m in enumerate(maps):
        check_type(f"maps[{i}]", m, ShadowMap)
    params = params.checked()
    # Positions and normals that are not usable numbers (NaN, inf, beyond
    # 1e15) are replaced before any arithmetic sees them; such a pixel is lit.
    usable = jnp.all(
        jnp.isfinite(gbuffer.position) & (jnp.abs(gbuffer.position) < 1e15), axis=-1
    ) & jnp.all(jnp.isfinite(gbuffer.normal), axis=-1)
    sky = gbuffer.sky | ~usable
    p = tuple(jnp.where(sky, 0.0, gbuffer.position[..., i]) for i in range(3))
    total = jnp.zeros(gbuffer.shape, gbuffer.position.dtype)
    count = jnp.zeros_like(total)
    n = tuple(jnp.where(sky, 0.0, gbuffer.normal[..., i]) for i in range(3))
    for m in maps:
        u, v, z, inside = _project(m, p)
        texel, to_light = _texel_and_direction(m, p, z)
        cos = jnp.clip(
            n[0] * to_light[0] + n[1] * to_light[1] + n[2] * to_light[2], 0, 1
        )
        # tan(theta), reaching MAX_SLOPE at grazing light (finite gradients
        # at cos = 1 and cos = 0).
        tan = safe_sqrt(1.0 - cos * cos) / jnp.maximum(cos, 1.0 / MAX_SLOPE)
        slope = 1.0 + jnp.minimum(tan, MAX_SLOPE)
        offset = params.bias * texel * slope
        width = params.softness * texel
        vis = _pcf(m, u, v, z, offset, width, params, config)
        total = total + jnp.where(inside, vis, 0.0)
        count = count + inside
    return jnp.where((count > 0) & ~sky, safe_div(total, count), 1.0)


#: Depth of the blocker `shadow_terms` puts in front of every texel (finite:
#: a non-finite depth is an empty texel).
_BLOCKER = -1e30


def shadow_terms(
    gbuffer: GBuffer,
    maps: Sequence,
    params: ShadowParams,
    *,
    config: ShadowConfig = ShadowConfig(),  # noqa: B008 (immutable, static)
) -> dict[int, Array]:
    """`{light number: shadow term}` of every light with shadow maps.

    `maps[i]` is light `i`'s tuple of `ShadowMap`s (six cube faces for a
    point light, one for a spot or directional light) or `None` (no shadow
    term: the light is unshadowed, and not in the result).

    The terms of `shadow_visibility(gbuffer, maps[i], params, config=config)`
    for every light `i`, with every face of one kind (projection and size)
    in one `vmap`: one traced PCF kernel per kind for all lights, not one per
    face (a cube map has six, and the compile time grows with each traced
    kernel). A light of several faces is lit by the mean of the faces whose
    frustum holds the point, 1 where none does (`shadow_visibility`'s rule):
    each face's frustum is found with the same call on a copy of the face
    whose every texel is a blocker in front of every point (0 inside the
    frustum, 1 outside; no gradient), in the same `vmap`.
    """
    groups: dict[tuple, list] = collections.defaultdict(list)
    for i, faces in enumerate(maps):
        for m in faces or ():
            groups[(m.projection, m.depth.shape)].append((i, m))
    frozen = jax.lax.stop_gradient(params)

    def one(m, p):
        return shadow_visibility(gbuffer, m, p, config=config)

    total: dict[int, Array] = {}
    count: dict[int, Array] = {}
    for faces in groups.values():
        f = len(faces)
        real = [m for _, m in faces]
        blocked = [eqx.tree_at(lambda m: m.depth, m, jnp.full_like(m.depth, _BLOCKER))
                   for m in real]  # fmt: skip
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *real, *blocked)
        per = jax.tree.map(lambda *xs: jnp.stack(xs), *[params] * f, *[frozen] * f)
        vis = jax.vmap(one)(stacked, per)
        for k, (i, _) in enumerate(faces):
            inside = vis[f + k] < 0.5
            t = jnp.where(inside, vis[k], 0.0)
            c = inside.astype(vis.dtype)
            total[i] = t if i not in total else total[i] + t
            count[i] = c if i not in count else count[i] + c
    return {
        i: jnp.where(count[i] > 0, safe_div(total[i], count[i]), 1.0)
        for i in sorted(total)
    }


__all__ = [
    "PROJECTIONS",
    "ShadowConfig",
    "ShadowMap",
    "ShadowParams",
    "group_shadow_maps",
    "shadow_visibility",
    "shadow_terms",
]
