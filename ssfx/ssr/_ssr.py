"""Screen-space reflections (SSR): reflection rays marched over the depth buffer.

For every pixel the G-buffer gives a view-space point `P`, a normal `n` and a
GGX roughness `alpha`. Each of `config.rays` reflection rays

1. picks a microfacet normal `m` from the GGX distribution of visible normals
   (Heitz 2018; `m = n` exactly for `alpha = 0`, a mirror) and reflects the
   view vector about it: `l = 2 (v . m) m - v`;
2. is marched in screen space by the DDA of McGuire & Mara 2014: the segment
   `P .. P + l * max_distance` (clipped at the near plane) is projected, and
   `steps` samples `stride` pixels apart walk along it from one pixel out, with
   the ray's depth interpolated *perspective-correctly* (`1 / z` is affine in
   screen space). A sample hits when the ray's depth range over its step
   reaches behind the depth buffer (`z_ray > z_scene`) but by less than
   `thickness` (the depth buffer stores only the front of each object; behind
   it lies `thickness` of assumed solid);
   or, with `SSRConfig(traversal="hiz")`, walks a min-max depth pyramid
   cell by cell, skipping cells the ray passes in front of (or far behind),
   down to the pixel whose tangent plane it crosses (Uludag 2014's Hi-Z
   tracing, with a max level for the thickness test);
3. refines the first hit by `refine_steps` bisections between the last sample
   in front and the hit, and a final secant step on the inverse-depth
   difference of the ray and the buffer's tangent plane, which is affine
   along the ray on a plane (the exact crossing, at sub-pixel positions);
4. reads the lit colour buffer at the hit (bilinear), and gets a confidence:
   zero when nothing was hit (the ray left the screen, ran out of steps or
   distance, or passed behind everything), faded near the screen edges,
   near the end of the march (distance or step budget) and on back faces
   (surfaces that face away from the ray, whose colour the buffer does not
   show).

The rays of a pixel are averaged with the weight `G1(l)` of their direction
(Smith masking: with VNDF sampling `f cos / pdf = F G1(l)`), so that
`config.rays -> infinity` converges to the lobe-normalised integral
`int L f cos dl / int f cos dl` of the incoming radiance (no Fresnel), the
quantity `data_gen/ssr.py` ray-traces.

**Output** is premultiplied: `radiance = sum_rays g c L / sum_rays g` and
`confidence = sum_rays g c / sum_rays g` (`c` the rays' confidences, `g` their
weights), so a ray with zero confidence contributes nothing (never a garbage
colour) and a renderer composites `radiance + (1 - confidence) * fallback`.

**Gradients.** The hit test's thickness side is soft,
`sigmoid((thickness - d_near) / hit_softness)`, and hits are combined by
front-to-back transmittance (`confidence_hit = 1 - prod_i (1 - w_i)`), so
thickness and softness get gradients; the fades are linear ramps of their
widths; the VNDF sample is a reparameterisation of fixed random numbers, so
the roughness scale gets a gradient through the ray direction; the secant
step makes the hit position (and so the colour read) depend smoothly on the
depths and the normals.

By default (`SSRConfig(gradient="implicit")`) reverse mode does not go
through the march. The march and the bisection run on stop-gradient inputs
and record what they decided: the hit step, the bisection path (one bit a
step) and the first `gradient_steps` steps whose soft weight carries a
gradient (`T w (1 - w) > 1e-7`; the others enter the transmittance as
constants). From that record the bracket (affine in the segment: `s_start +
(i + jitter) ds`, halved along the path) and the recorded weights are
rebuilt with gradient, and the secant step is taken on the rebuilt bracket.
The secant's root is where the ray's inverse depth meets the plane's,
`e(s*, theta) = 0`; on a plane `e` is affine in `s`, so the root does not
depend on the bracket and the secant's derivative is the implicit-function
derivative `ds*/dtheta = -(de/dtheta) / (de/ds)`. Gradient memory and time
do not depend on `steps`. The result is the derivative of the forward pass
with its discrete choices held, which is what autodiff through the march
computes too (`gradient="unrolled"`, a `lax.scan` with a checkpointed body
whose memory grows with the steps): the two agree to float64 rounding when
the recorded steps hold every step with a gradient (tested).
Design decisions:

- **Sub-pixel depth.** The depth buffer is read as the tangent plane of the
  containing pixel (from its depth and geometric normal), extrapolated by at
  most half a pixel (`ssfx._screen.plane_depth_at`, the reconstruction every
  effect shares, like the rays, positions and normals of
  `ssfx._screen.view_geometry`): exact on planes, so a ray that
  leaves a mirror floor at a grazing angle never hits the floor it starts
  from, and never a phantom surface between a foreground and a background
  pixel.
- **The front side of the hit test is hard** (with a relative epsilon): a
  soft front test gives every step of a ray that grazes a plane half a hit.
- **Sky** pixels (`GBuffer.sky`: no coverage, or a depth that is not finite
  and positive) are never hit (rays pass over them); sky origins output 0.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .._camera import Camera
from .._checks import check_choice, check_int, resolve_key
from .._entry import check_effect_args
from .._gbuffer import GBuffer
from .._params import Params, param
from .._safe import TINY, smooth_step
from .._screen import (
    MAX_PLANE_CORRECTION,
    ViewGeometry,
    dot,
    plane_depth_at,
    tangent_frame,
    unit,
    view_geometry,
)

#: A hit needs the ray behind the depth buffer by more than this fraction of
#: the depth: float32 rounding of a plane's extrapolated depth is ~1e-7
#: relative, so 1e-5 never reads a plane as behind itself, and is far below
#: any thickness worth modelling.
_BEHIND_EPS = 1e-5

#: The segment end is kept this fraction of the near distance in front of the
#: near plane (a ray toward the camera is clipped there, McGuire & Mara's
#: `csNearPlane` clip).
_NEAR_MARGIN = 1.01

#: Minimum screen length of a segment, in pixels: a ray straight into the
#: screen projects to a point; its samples then stay on the pixel (and find
#: nothing, as they should).
_MIN_SEGMENT_PX = 1e-3


#: A step's weight `w` carries a gradient when `T w (1 - w)` (`T` the
#: transmittance in front of it) exceeds this: the derivative of the hit mass
#: through the step is at most `T w (1 - w) / hit_softness` times that of
#: its soft-test argument, so the steps left out change it by less than
#: 1e-7 / hit_softness per unit.
_GRADIENT_WEIGHT = 1e-7

#: The secant step's derivative is dropped (its value kept) where the
#: inverse-depth gap across the bracket is below this fraction of the ray's
#: inverse depth: a grazing crossing, whose derivative ~ 1 / gap would be
#: float32 noise.
_MIN_SECANT_GAP = 1e-6


#: Width of the fade below `SSRParams.roughness_cutoff`, in GGX alpha.
ROUGHNESS_FADE = 0.1


class SSRConfig(eqx.Module):
    """Static settings of `ssr` (changing one recompiles).

    **Arguments:**

    - `steps`: march samples per ray (McGuire & Mara's `maxSteps`); with
      `stride` they bound the screen distance a ray can reach,
      `steps * stride` pixels.
    - `refine_steps`: bisection steps on the first hit (0: the hit is the
      first sample behind the depth buffer; then the secant step alone).
    - `rays`: reflection rays per pixel; more rays lower the noise of glossy
      reflections (mirror pixels trace the same direction `rays` times).
    - `traversal`: `"linear"`, the DDA above (`steps` samples `stride` pixels
      apart), or `"hiz"`, hierarchical traversal of a min-max depth pyramid
      (`steps` is then the iteration budget; `stride` is unused): each
      iteration tests the ray's depth range across one cell of the current
      level against the cell's nearest and farthest depth, skips the cell
      (and goes up a level) when the ray passes in front of everything in it
      or more than `thickness` behind, and goes down a level otherwise; at
      level 0 the pixel's tangent plane decides exactly (inverse depths of the
      ray and the plane are both affine along the ray inside a pixel).
    - `hiz_levels`: levels above the full-resolution one (cells of up to
      `2^hiz_levels` pixels).
    - `gradient_steps`: with the implicit gradient, the soft hit weights of
      the first this many march steps whose weight carries a gradient are
      differentiated per ray; the others enter the hit mass as constants. A
      ray that hits a surface at the default `hit_softness` has one such step
      (its weight saturates the transmittance); one that passes partly
      behind thin objects first has one more per object, and a soft test
      (`hit_softness` near `thickness`) gives several steps on the same
      surface. More steps cost one more gather per table each, not a step of
      memory.
    - `gradient`: how reverse mode gets through the march (the forward pass
      is the same either way). `"implicit"` (default): the march and the
      bisection run without gradient and record their discrete outcome (the
      hit step, the bisection path, the steps whose soft hit weight carries a
      gradient); the hit is then rebuilt differentiably from that record,
      with the final secant step on the inverse-depth difference giving the
      implicit-function derivative of the crossing. Gradient memory and time
      do not grow with `steps`. `"unrolled"`: autodiff through every step of
      the checkpointed march (memory grows with `steps`); kept to check the
      implicit gradient against and to measure it.
    """

    steps: int = eqx.field(static=True, default=64)
    refine_steps: int = eqx.field(static=True, default=4)
    rays: int = eqx.field(static=True, default=1)
    traversal: Literal["linear", "hiz"] = eqx.field(static=True, default="linear")
    hiz_levels: int = eqx.field(static=True, default=6)
    gradient_steps: int = eqx.field(static=True, default=4)
    gradient: Literal["implicit", "unrolled"] = eqx.field(
        static=True, default="implicit"
    )

    def __check_init__(self):
        check_int("steps", self.steps, minimum=1)
        check_int("refine_steps", self.refine_steps, minimum=0)
        check_int("rays", self.rays, minimum=1)
        check_choice("traversal", self.traversal, ("linear", "hiz"))
        check_int("hiz_levels", self.hiz_levels, minimum=0)
        check_int("gradient_steps", self.gradient_steps, minimum=1)
        check_choice("gradient", self.gradient, ("implicit", "unrolled"))


class SSRParams(Params):
    """Continuous parameters of `ssr` (new values never recompile).

    Every field is a scalar array. Defaults are for scenes in metres viewed
    from a few metres (the built-in scenes); `ssfx fit ssr` fits them to the
    ray-traced reflections of `data_gen`.

    **Arguments:**

    - `max_distance`: the longest reflection ray, world units, `> 0` (default
      10: beyond the extent of the built-in scenes).
    - `thickness`: how far behind the depth buffer a surface is assumed solid,
      world units, `> 0` (default 0.15: about the thickness of the built-ins'
      objects, balls of radius 0.12 to 0.35 m).
    - `stride`: pixels between march samples, `> 0` (default 1: every pixel).
    - `hit_softness`: width of the soft thickness test, world units, `>= 0`
      (0 is the hard test; default 0.01: 1 cm, small against the thickness,
      and wide enough that a fit sees the thickness).
    - `edge_fade`: confidence ramps from 0 at the screen edge to 1 at this
      fraction of the smaller image side, dimensionless, in (0, 0.5]
      (default 0.05).
    - `distance_fade`: confidence ramps to 0 over the last fraction of the
      march (of `max_distance` or of the step budget, whichever is used more),
      dimensionless, in (0, 1] (default 0.1).
    - `backface_fade`: confidence ramps from 0 at `dot(n_hit, -l) = 0` (the
      hit surface seen edge-on) to 1 at this cosine, dimensionless, in (0, 1];
      back faces get 0 (default 0.1).
    - `roughness_scale`: the rays' GGX alpha is `clip(scale * roughness, 0, 1)`,
      dimensionless, `> 0` (default 1: the G-buffer's).
    - `roughness_cutoff`: GGX alpha at and above which SSR gives no
      reflection (confidence 0: the fallback, a probe or ambient term, takes
      over, as FidelityFX SSSR's `roughnessThreshold`), with a linear fade over
      the `ROUGHNESS_FADE` below it; dimensionless, in (0, 1] (default 1:
      fully rough surfaces, which is what diffuse surfaces are in `data_gen`'s
      G-buffers, get none; FidelityFX's default is 0.2).
    """

    max_distance: Float[Array, ""] = param(10.0, unit="world units", gt=0)
    thickness: Float[Array, ""] = param(0.15, unit="world units", gt=0)
    stride: Float[Array, ""] = param(1.0, unit="pixels", gt=0)
    hit_softness: Float[Array, ""] = param(0.01, unit="world units", ge=0)
    edge_fade: Float[Array, ""] = param(0.05, unit="dimensionless", gt=0, le=0.5)
    distance_fade: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0, le=1)
    backface_fade: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0, le=1)
    roughness_scale: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    roughness_cutoff: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0, le=1)


class SSRResult(NamedTuple):
    """What `ssr` returns.

    - `radiance`: `(h, w, c)` premultiplied reflected radiance (the colour
      buffer's units): the confidence-weighted colour at the rays' hits.
    - `confidence`: `(h, w)` in [0, 1]: how much of the reflection the screen
      explains; 0 at sky pixels and where every ray missed.
    """

    radiance: Float[Array, "h w c"]
    confidence: Float[Array, "h w"]


def _vndf_reflect(v_local, alpha, u1, u2):
    """A reflected direction for the view `v_local` (tangent frame, `z` = n).

    Heitz 2018, "Sampling the GGX distribution of visible normals", Listing 1,
    with the double-`where` guards that keep `alpha = 0` (where `m = n`
    exactly) finite under `grad`. Returns `(l, g1)`: the reflected direction
    in the tangent frame and its Smith masking `G1(l)` (0 below the surface).
    """
    vx, vy, vz = v_local
    zero, one = jnp.zeros((), vz.dtype), jnp.ones((), vz.dtype)
    up_axis = (zero, zero, one)  # `unit`'s fallback: the normal itself
    vh = unit((alpha * vx, alpha * vy, vz), up_axis)
    lensq = vh[0] * vh[0] + vh[1] * vh[1]
    ok = lensq > TINY
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, lensq, 1.0)), 0.0)
    t1 = (jnp.where(ok, -vh[1] * inv, 1.0), jnp.where(ok, vh[0] * inv, 0.0), 0.0)
    t2 = (vh[1] * t1[2] - vh[2] * t1[1], vh[2] * t1[0] - vh[0] * t1[2])
    t2 = (*t2, vh[0] * t1[1] - vh[1] * t1[0])
    r = jnp.sqrt(u1)
    phi = 2.0 * math.pi * u2
    p1, p2 = r * jnp.cos(phi), r * jnp.sin(phi)
    s = 0.5 * (1.0 + vh[2])
    p2 = (1.0 - s) * jnp.sqrt(jnp.maximum(1.0 - p1 * p1, 0.0)) + s * p2
    rest = 1.0 - p1 * p1 - p2 * p2
    pz = jnp.where(rest > 0, jnp.sqrt(jnp.where(rest > 0, rest, 1.0)), 0.0)
    nh = tuple(p1 * a + p2 * b + pz * c for a, b, c in zip(t1, t2, vh, strict=True))
    m = unit((alpha * nh[0], alpha * nh[1], jnp.maximum(nh[2], 0.0)), up_axis)
    vm = dot(v_local, m)
    lz = 2.0 * vm * m[2] - vz
    l_local = (2.0 * vm * m[0] - vx, 2.0 * vm * m[1] - vy, lz)
    a2 = alpha * alpha
    root = jnp.sqrt(a2 + (1.0 - a2) * lz * lz)
    up = lz > 0
    g1 = jnp.where(up, 2.0 * lz / jnp.where(up, lz + root, 1.0), 0.0)
    return l_local, g1


def ssr(
    gbuffer: GBuffer,
    camera: Camera,
    color: Float[ArrayLike, "h w c"],
    params: SSRParams,
    *,
    config: SSRConfig = SSRConfig(),  # noqa: B008 (immutable, static)
    key: PRNGKeyArray | None = None,
) -> SSRResult:
    """Screen-space reflections of a lit colour buffer (see the module docstring).

    **Arguments:**

    - `gbuffer`: the G-buffer; `view_z`, `normal` (the reflection),
      `geo_normal` (sub-pixel depth) and `roughness` (GGX alpha) are read.
      Pixels with sky, non-finite or non-positive depth are sky.
    - `camera`: the camera that made it (same image size).
    - `color`: `(h, w, c)` lit colour of the same frame (linear radiance),
      what the reflections show.
    - `params`: `SSRParams` (distances in world units, fades, softness).
    - `config`: `SSRConfig` (static: steps, refinement, rays per pixel).
    - `key`: PRNG key of the rays' GGX samples and march jitter; `None` uses
      the fixed key `jax.random.key(0)`.

    **Returns:** an `SSRResult`: premultiplied `radiance` `(h, w, c)` and
    `confidence` `(h, w)` in [0, 1], both 0 at sky pixels. Composite with
    `radiance + (1 - confidence) * fallback`.

    ??? cite

        [McGuire, Mara 2014, "Efficient GPU screen-space ray tracing"](
        https://jcgt.org/published/0003/04/04/)

        ```bibtex
        @article{McGuire2014SSR,
          title = {Efficient {GPU} Screen-Space Ray Tracing},
          author = {McGuire, Morgan and Mara, Michael},
          journal = {Journal of Computer Graphics Techniques},
          volume = {3},
          number = {4},
          pages = {73--85},
          year = {2014},
        }
        ```

        [Stachowiak 2015, "Stochastic screen-space reflections"](
        https://www.ea.com/frostbite/news/stochastic-screen-space-reflections),
        SIGGRAPH Advances in Real-Time Rendering: several GGX rays per pixel.

        [Heitz 2018, "Sampling the GGX distribution of visible normals"](
        https://jcgt.org/published/0007/04/01/), JCGT 7(4).

        [Uludag 2014, "Hi-Z screen-space cone-traced reflections"](
        https://doi.org/10.1201/b16721), GPU Pro 5: the hierarchical traversal.
    """
    params, color = check_effect_args(
        gbuffer, camera, params, SSRParams, config, SSRConfig, key, color=color
    )
    return _ssr(gbuffer, camera, color, params, config, resolve_key(key))


def _ssr(gbuffer, camera, color, params, config, key):
    h, w = camera.shape
    dtype = jnp.result_type(gbuffer.view_z.dtype, color.dtype)
    n_rays = config.rays
    geometry = view_geometry(gbuffer, camera, dtype=dtype)
    sky = geometry.sky
    f = camera.focal_px.astype(dtype)
    jx, jy = camera.jitter_px[0].astype(dtype), camera.jitter_px[1].astype(dtype)
    p0 = geometry.position
    v = geometry.toward_camera  # unit
    n = geometry.normal  # unit; toward the camera at sky and zero normals
    normal_table = tuple(c.reshape(-1) for c in n)  # read at the hits

    # -- ray directions: GGX VNDF samples (Heitz 2018) -------------------------
    # A non-finite roughness is no information: fully rough (no reflection).
    roughness = gbuffer.roughness.astype(dtype)
    roughness = jnp.where(jnp.isfinite(roughness), roughness, 1.0)
    alpha = jnp.clip(roughness * params.roughness_scale.astype(dtype), 0.0, 1.0)
    u = jax.random.uniform(key, (3, n_rays, h, w), dtype)
    t_vec, b_vec = tangent_frame(*n)
    v_local = (dot(v, t_vec), dot(v, b_vec), jnp.maximum(dot(v, n), 1e-6))
    l_local, g1 = _vndf_reflect(v_local, alpha, u[0], u[1])
    direction = tuple(
        l_local[0] * t_vec[i] + l_local[1] * b_vec[i] + l_local[2] * n[i]
        for i in range(3)
    )  # (rays, h, w) each, camera space, unit

    # -- the segment and its projection (McGuire & Mara, Listing 1) ------------
    near = camera.near.astype(dtype) * _NEAR_MARGIN
    max_dist = params.max_distance.astype(dtype)
    toward = direction[2] < -TINY
    to_near = (p0[2] - near) / jnp.where(toward, -direction[2], 1.0)
    length = jnp.where(
        toward, jnp.minimum(max_dist, jnp.maximum(to_near, 0.0)), max_dist
    )
    p1 = tuple(a + d * length for a, d in zip(p0, direction, strict=True))
    k0 = 1.0 / p0[2]
    k1 = 1.0 / jnp.maximum(p1[2], near)
    h0x, h0y = geometry.pixel_x, geometry.pixel_y  # the pixel centres
    h1x = 0.5 * w + f * p1[0] * k1 - jx
    h1y = 0.5 * h - f * p1[1] * k1 - jy
    dx, dy = h1x - h0x, h1y - h0y
    seg_px = jnp.maximum(jnp.maximum(jnp.abs(dx), jnp.abs(dy)), _MIN_SEGMENT_PX)
    ds = params.stride.astype(dtype) / seg_px  # segment fraction per step
    s_start = 1.0 / seg_px  # one pixel out
    dk = k1 - k0
    seg = _Segment(h0x, h0y, dx, dy, k0, dk, s_start, ds, u[2])
    thickness = params.thickness.astype(dtype)
    softness = params.hit_softness.astype(dtype)
    shape = (n_rays, h, w)
    implicit = config.gradient == "implicit"
    # The march sees its inputs without gradient for the implicit gradient:
    # what it decides (discrete) is recorded and its hit rebuilt below.
    m_geometry, m_seg, m_thickness, m_softness = (
        jax.tree_util.tree_map(jax.lax.stop_gradient, x) if implicit else x
        for x in (geometry, seg, thickness, softness)
    )

    if config.traversal == "linear":
        march = _linear_march(
            m_geometry, m_seg, m_thickness, m_softness, shape, config.steps,
            record=implicit, n_slots=config.gradient_steps,
        )  # fmt: skip
        hit_mass = 1.0 - march.transmit
        # The crossing lies between the previous sample and the end of the
        # best sample's depth range (the range test looks half a step ahead).
        s_lo = jnp.maximum(march.s_best - m_seg.ds, 0.0)
        s_hi = march.s_best + 0.5 * m_seg.ds
        steps_used = None
    else:
        hiz = _hiz_march(
            m_geometry, z_pyramid(m_geometry, h, w, config.hiz_levels), shape,
            m_seg, m_thickness, m_softness, config.steps,
        )  # fmt: skip
        hit_mass, s_lo, s_hi, steps_used = hiz.mass, hiz.s_in, hiz.s_out, hiz.used

    # -- refinement: bisection, then a secant step on the depth difference -----

    def bisect(_, state):
        lo, hi, path = state
        mid = 0.5 * (lo + hi)
        d, surface, _ = _behind(m_geometry, m_seg, mid, w, h)
        inside = surface & (d > 0)
        path = 2 * path + (~inside).astype(jnp.int32)  # 1: the upper half kept
        return jnp.where(inside, lo, mid), jnp.where(inside, mid, hi), path

    if config.refine_steps:
        s_lo, s_hi, path = jax.lax.fori_loop(
            0, config.refine_steps, bisect, (s_lo, s_hi, jnp.zeros(shape, jnp.int32))
        )
    else:
        path = jnp.zeros(shape, jnp.int32)

    if implicit:
        # Rebuild, with gradient, what the march and the bisection decided:
        # their values are kept, their derivatives are those of the same
        # expressions with the discrete choices (hit step, bisection path,
        # Hi-Z pixel) held fixed; nothing of the march is differentiated.
        if config.traversal == "linear":
            lo0, hi0 = _linear_bracket(seg, march.i_best)
            hit_mass = _value_with_gradient_of(
                hit_mass,
                1.0 - march.rest * _kept_transmittance(
                    geometry, seg, march.slots, thickness, softness, w, h
                ),
            )  # fmt: skip
        else:
            lo0, hi0, mass = _hiz_rebuild(
                geometry, seg, hiz, m_seg.s_start, thickness, softness, w, h
            )
            hit_mass = _value_with_gradient_of(hit_mass, mass)
        scale = 2.0**-config.refine_steps
        path_f = path.astype(dtype)
        s_lo = _value_with_gradient_of(s_lo, lo0 + (hi0 - lo0) * (path_f * scale))
        s_hi = _value_with_gradient_of(
            s_hi, lo0 + (hi0 - lo0) * ((path_f + 1.0) * scale)
        )
    # The secant step on the inverse-depth difference, which is affine in `s`
    # on a tangent plane (`1/z` of the ray and of the plane are both affine in
    # screen space): on a plane it lands on the exact crossing, whatever the
    # bracket, and its derivative is the implicit-function derivative of the
    # crossing `e(s*, theta) = 0`, `ds*/dtheta = -(de/dtheta) / (de/ds)`.
    e_lo, ok_lo = _inverse_gap(geometry, seg, s_lo, w, h)
    e_hi, ok_hi = _inverse_gap(geometry, seg, s_hi, w, h)
    crossing = ok_lo & ok_hi & (e_lo <= 0) & (e_hi > 0)
    gap = e_hi - e_lo  # > 0 at a crossing
    frac = jax.lax.stop_gradient(
        jnp.where(crossing, -e_lo / jnp.where(crossing, gap, 1.0), 1.0)
    )
    # Grazing crossings (the gap below float32 resolution of the inverse
    # depth) keep the secant's value but not its derivative (~ 1 / gap).
    steep = crossing & (gap > _MIN_SECANT_GAP * seg.inv_depth(s_hi))
    frac = _value_with_gradient_of(
        frac, jnp.where(steep, -e_lo / jnp.where(steep, gap, 1.0), 1.0)
    )
    s_hit = s_lo + jnp.clip(frac, 0.0, 1.0) * (s_hi - s_lo)

    # -- the hit: colour, fades -------------------------------------------------
    x_hit, y_hit = h0x + s_hit * dx, h0y + s_hit * dy
    radiance = _bilinear(color.astype(dtype), x_hit, y_hit)  # (c, rays, h, w)
    ix = jnp.clip(x_hit, 0, w - 1).astype(jnp.int32)
    iy = jnp.clip(y_hit, 0, h - 1).astype(jnp.int32)
    flat = iy * w + ix
    n_hit = tuple(jnp.take(c, flat, mode="clip") for c in normal_table)
    facing_ray = -dot(n_hit, direction)
    fade_back = jnp.clip(facing_ray / params.backface_fade.astype(dtype), 0.0, 1.0)
    edge = jnp.minimum(jnp.minimum(x_hit, w - x_hit), jnp.minimum(y_hit, h - y_hit))
    edge_px = params.edge_fade.astype(dtype) * min(w, h)
    fade_edge = jnp.clip(edge / edge_px, 0.0, 1.0)
    # Fraction of the march used: of the distance (the perspective-correct 3D
    # fraction of the segment, times its clipped length) or of the steps.
    s_c = jnp.clip(s_hit, 0.0, 1.0)
    frac_3d = s_c * k1 / (k0 + s_c * dk)
    if steps_used is None:
        steps_used = (s_hit - s_start) / (config.steps * ds)
    used = jnp.maximum(frac_3d * length / max_dist, steps_used)
    fade_dist = jnp.clip((1.0 - used) / params.distance_fade.astype(dtype), 0.0, 1.0)
    confidence = hit_mass * fade_back * fade_edge * fade_dist

    # -- the pixel: G1-weighted mean over its rays ------------------------------
    weight = jnp.where(sky[None], 0.0, g1)
    total = jnp.sum(weight, axis=0)
    has = total > 0
    inv_total = jnp.where(has, 1.0 / jnp.where(has, total, 1.0), 0.0)
    wc = weight * confidence
    # Rough pixels get no reflection: linear in alpha over ROUGHNESS_FADE below
    # the cutoff (exactly 1 below the fade, so smoother pixels are untouched).
    cut = jnp.clip(
        (params.roughness_cutoff.astype(dtype) - alpha) / ROUGHNESS_FADE, 0.0, 1.0
    )
    inv_total = inv_total * cut
    conf = jnp.sum(wc, axis=0) * inv_total
    rad = jnp.einsum("rhw,crhw->hwc", wc, radiance) * inv_total[..., None]
    return SSRResult(rad.astype(color.dtype), conf.astype(color.dtype))


class _Segment(NamedTuple):
    """A ray's projected segment, all `(rays, h, w)` (or broadcast to it).

    `s` is the segment fraction: the screen point `(h0x, h0y) + s (dx, dy)` in
    pixels, the ray's inverse depth `k0 + s dk` (affine in screen space).
    """

    h0x: Array  # start (the pixel centre), pixels
    h0y: Array
    dx: Array  # segment extent, pixels
    dy: Array
    k0: Array  # inverse view depth at the start, 1 / world units
    dk: Array  # its change over the segment
    s_start: Array  # the first sample: one pixel out
    ds: Array  # segment fraction per march step
    jitter: Array  # in [0, 1): the march's sample offset, in steps

    def at(self, s):
        return self.h0x + s * self.dx, self.h0y + s * self.dy

    def inv_depth(self, s):
        return self.k0 + jnp.clip(s, 0.0, 1.0) * self.dk


@jax.custom_jvp
def _value_with_gradient_of(value, surrogate):
    """`value`, differentiated as `surrogate` (equal to it up to rounding).

    A `custom_jvp` rather than `value + (surrogate - stop_gradient(surrogate))`:
    without a derivative to take, the surrogate is dead code XLA removes, so
    the forward pass costs what it did before.
    """
    del surrogate
    return value


@_value_with_gradient_of.defjvp
def _value_with_gradient_of_jvp(primals, tangents):
    value, _ = primals
    _, d_surrogate = tangents
    return value, jnp.broadcast_to(d_surrogate, jnp.shape(value)).astype(value.dtype)


def _behind(geometry, seg, s, w, h):
    """Ray depth minus buffer depth at segment fraction `s`, the surface test,
    and the buffer depth."""
    z_s, surface = plane_depth_at(geometry, w, h, *seg.at(s))
    d = 1.0 / seg.inv_depth(s) - z_s
    return d, surface & (s <= 1.0), z_s


def _inverse_gap(geometry, seg, s, w, h):
    """Buffer inverse depth minus ray inverse depth at `s` (> 0: the ray is
    behind; affine in `s` on a pixel's tangent plane), and the surface test."""
    z_s, surface = plane_depth_at(geometry, w, h, *seg.at(s))
    return 1.0 / z_s - seg.inv_depth(s), surface & (s <= 1.0)


def _sample_hit(geometry, seg, s, thickness, softness, w, h):
    """`(reaches, weight)` of the march sample at `s`: whether the ray's depth
    range over its step (McGuire & Mara's rayZMin/rayZMax: steep rays must not
    jump over a surface) reaches behind the buffer, and the soft thickness
    test of its front."""
    z_s, surface = plane_depth_at(geometry, w, h, *seg.at(s))
    ka, kb = seg.inv_depth(s - 0.5 * seg.ds), seg.inv_depth(s + 0.5 * seg.ds)
    z_near = 1.0 / jnp.maximum(ka, kb)
    z_far = 1.0 / jnp.minimum(ka, kb)
    reaches = surface & (s <= 1.0) & (z_far - z_s > _BEHIND_EPS * z_s)
    hit = jnp.where(reaches, smooth_step(thickness - (z_near - z_s), softness), 0.0)
    return reaches, hit


def _step_s(seg, i):
    """Segment fraction of march step `i` (an integer array)."""
    return seg.s_start + (i.astype(seg.ds.dtype) + seg.jitter) * seg.ds


class _LinearMarch(NamedTuple):
    """What the linear march returns (`(rays, h, w)` each).

    `transmit` is `prod_i (1 - w_i)`, `s_best` the sample with the largest
    contribution `T_i w_i`. Recorded for the implicit gradient only (else
    `None`): `i_best`, that sample's step (-1: none); `slots`, `(k, *shape)`:
    the first `SSRConfig.gradient_steps` steps whose weight carries a
    gradient (-1: unused);
    `rest`, the product of `1 - w_i` over the other steps.
    """

    transmit: Array
    s_best: Array
    i_best: Array | None = None
    rest: Array | None = None
    slots: Array | None = None


def _linear_march(
    geometry, seg, thickness, softness, shape, steps, *, record, n_slots=0
):
    """The DDA march: `steps` samples `stride` pixels apart, front to back.

    Hits are composited by transmittance (`confidence = 1 - prod_i (1 - w_i)`).
    Without `record` it is a `lax.scan` with a checkpointed body for autodiff
    through it (memory grows with the per-step carry); with `record` it also
    keeps the discrete outcome `_LinearMarch` describes, from which the
    implicit gradient rebuilds the hit.
    """
    h, w = shape[-2:]
    dtype = seg.ds.dtype

    def step(carry, i):
        transmit, best, s_best = carry[:3]
        s = _step_s(seg, i)
        reaches, hit = _sample_hit(geometry, seg, s, thickness, softness, w, h)
        contribution = transmit * hit
        better = contribution > best
        out = (
            transmit * (1.0 - hit),
            jnp.where(better, contribution, best),
            jnp.where(better, s, s_best),
        )
        if record:
            i_best, rest, count, slots = carry[3:]
            bearing = reaches & (contribution * (1.0 - hit) > _GRADIENT_WEIGHT)
            take = bearing & (count < n_slots)
            slots = tuple(
                jnp.where(take & (count == k), i, slot) for k, slot in enumerate(slots)
            )  # separate arrays: an update of one row of a stack copies it
            out += (
                jnp.where(better, i, i_best),
                jnp.where(take, rest, rest * (1.0 - hit)),
                count + take.astype(jnp.int32),
                slots,
            )
        return out, None

    init = (
        jnp.ones(shape, dtype),
        jnp.zeros(shape, dtype),
        jnp.broadcast_to(seg.s_start, shape),
    )
    if record:
        none = jnp.full(shape, -1, jnp.int32)
        init += (none, jnp.ones(shape, dtype), jnp.zeros(shape, jnp.int32),
                 (none,) * n_slots)  # fmt: skip
        carry, _ = jax.lax.scan(step, init, jnp.arange(steps, dtype=jnp.int32))
        transmit, _, s_best, i_best, rest, _, slots = carry
        return _LinearMarch(transmit, s_best, i_best, rest, jnp.stack(slots))
    (transmit, _, s_best), _ = jax.lax.scan(
        jax.checkpoint(step), init, jnp.arange(steps)
    )
    return _LinearMarch(transmit, s_best)


def _linear_bracket(seg, i_best):
    """The bracket of the march's hit step `i_best`, as functions of the
    segment: from the previous sample to the end of the hit sample's depth
    range (the range test looks half a step ahead)."""
    s_best = jnp.where(i_best >= 0, _step_s(seg, i_best), seg.s_start)
    return jnp.maximum(s_best - seg.ds, 0.0), s_best + 0.5 * seg.ds


def _kept_transmittance(geometry, seg, slots, thickness, softness, w, h):
    """`prod_k (1 - w_k)` over the recorded steps `slots` `(k, rays, h, w)`,
    with gradient (one batched evaluation: one gather per table, not k)."""
    _, hit = _sample_hit(geometry, seg, _step_s(seg, slots), thickness, softness, w, h)
    free = 1.0 - jnp.where(slots >= 0, hit, 0.0)
    kept = free[0]
    for k in range(1, slots.shape[0]):  # a product over a leading axis is slow
        kept = kept * free[k]
    return kept


def _bilinear(image, x, y):
    """Bilinear read of `(h, w, c)` at `(x, y)` (clamped taps): `(c, *x.shape)`.

    Channels are split into `(h * w,)` planes and gathered one by one: a gather
    of `(h * w, 3)` rows is slower on XLA:CPU than three planar gathers
    (operations over a short minor axis are slow there).
    """
    h, w, c = image.shape
    sx, sy = x - 0.5, y - 0.5
    fx0, fy0 = jnp.floor(sx), jnp.floor(sy)
    fx, fy = sx - fx0, sy - fy0
    x0 = jnp.clip(fx0, 0, w - 1).astype(jnp.int32)
    y0 = jnp.clip(fy0, 0, h - 1).astype(jnp.int32)
    x1 = jnp.clip(fx0 + 1, 0, w - 1).astype(jnp.int32)
    y1 = jnp.clip(fy0 + 1, 0, h - 1).astype(jnp.int32)
    taps = (
        (y0 * w + x0, (1 - fx) * (1 - fy)),
        (y0 * w + x1, fx * (1 - fy)),
        (y1 * w + x0, (1 - fx) * fy),
        (y1 * w + x1, fx * fy),
    )
    planes = image.reshape(h * w, c).T
    out = []
    for k in range(c):
        out.append(sum(wt * jnp.take(planes[k], idx, mode="clip") for idx, wt in taps))
    return jnp.stack(out)


# -- hierarchical traversal (Hi-Z) ---------------------------------------------

#: Stand-ins for "no surface" in the min-max pyramid (sky and padding): a cell
#: of sky is nearer than nothing and farther than nothing, so every ray skips it.
_FAR = 1e30


class _Pyramid(NamedTuple):
    """Min-max depth pyramid, all levels flattened into one gather table each."""

    z_min: Array  # nearest depth of each cell (of the pixels' tangent planes)
    z_max: Array  # farthest depth of each cell
    offset: Array  # (levels + 1,) start of each level in the tables
    width: Array  # (levels + 1,) cells per row of each level
    height: Array  # (levels + 1,) rows of each level
    levels: int


def z_pyramid(geometry: ViewGeometry, h: int, w: int, levels: int) -> _Pyramid:
    """The min-max pyramid of a depth buffer read as tangent planes.

    Level 0 holds, per pixel, the nearest and farthest depth its tangent plane
    takes over the pixel (the corners, within `MAX_PLANE_CORRECTION`), so that
    the test of a coarse cell is conservative for the exact per-pixel test.
    Each level above is the min / max over 2x2 cells of the one below (odd
    sizes padded with "no surface"). Levels stop where a level is one cell.
    """
    code = geometry.depth_code.reshape(h, w)
    surface = code > 0
    slopes = jnp.abs(geometry.slope_x) + jnp.abs(geometry.slope_y)
    reach = jnp.minimum(0.5 * slopes.reshape(h, w), MAX_PLANE_CORRECTION)
    z_c = jnp.where(surface, code, 1.0)
    mins = [jnp.where(surface, z_c / (1.0 + reach), _FAR)]
    maxs = [jnp.where(surface, z_c / (1.0 - reach), -_FAR)]
    sizes = [(h, w)]
    for _ in range(levels):
        hh, ww = sizes[-1]
        if hh == 1 and ww == 1:
            break
        ph, pw = hh % 2, ww % 2
        lo = jnp.pad(mins[-1], ((0, ph), (0, pw)), constant_values=_FAR)
        hi = jnp.pad(maxs[-1], ((0, ph), (0, pw)), constant_values=-_FAR)
        nh, nw = (hh + ph) // 2, (ww + pw) // 2
        mins.append(lo.reshape(nh, 2, nw, 2).min(axis=(1, 3)))
        maxs.append(hi.reshape(nh, 2, nw, 2).max(axis=(1, 3)))
        sizes.append((nh, nw))
    offsets = np.cumsum([0] + [a * b for a, b in sizes[:-1]])
    return _Pyramid(
        jnp.concatenate([m.reshape(-1) for m in mins]),
        jnp.concatenate([m.reshape(-1) for m in maxs]),
        jnp.asarray(offsets, jnp.int32),
        jnp.asarray([b for _, b in sizes], jnp.int32),
        jnp.asarray([a for a, _ in sizes], jnp.int32),
        len(sizes) - 1,
    )


def _segment_px(seg):
    """The segment's screen length along its major axis, pixels."""
    return jnp.maximum(jnp.maximum(jnp.abs(seg.dx), jnp.abs(seg.dy)), _MIN_SEGMENT_PX)


def _cell_exit(seg, x, y, size):
    """Segment fraction where the ray leaves the `size`-px cell of `(x, y)`."""
    big = jnp.asarray(_FAR, seg.dx.dtype)
    x0 = jnp.floor(x / size) * size
    y0 = jnp.floor(y / size) * size
    bx = jnp.where(seg.dx > 0, x0 + size, x0)
    by = jnp.where(seg.dy > 0, y0 + size, y0)
    okx, oky = jnp.abs(seg.dx) > TINY, jnp.abs(seg.dy) > TINY
    sx = jnp.where(okx, (bx - seg.h0x) / jnp.where(okx, seg.dx, 1.0), big)
    sy = jnp.where(oky, (by - seg.h0y) / jnp.where(oky, seg.dy, 1.0), big)
    return jnp.minimum(jnp.minimum(sx, sy), 1.0)


def _pixel_entry(seg, ix, iy):
    """Segment fraction where the ray enters pixel `(ix, iy)` (float indices):
    the later of its crossings of the pixel's entry column and row."""
    big = jnp.asarray(_FAR, seg.dx.dtype)
    bx = jnp.where(seg.dx > 0, ix, ix + 1.0)
    by = jnp.where(seg.dy > 0, iy, iy + 1.0)
    okx, oky = jnp.abs(seg.dx) > TINY, jnp.abs(seg.dy) > TINY
    sx = jnp.where(okx, (bx - seg.h0x) / jnp.where(okx, seg.dx, 1.0), -big)
    sy = jnp.where(oky, (by - seg.h0y) / jnp.where(oky, seg.dy, 1.0), -big)
    return jnp.maximum(sx, sy)


def _pixel_stretch(geometry, seg, s, s_exit, ix, iy, width, height):
    """`(d_near, d_far, surface, z_a)`: the ray's least and largest depth
    behind pixel `(ix, iy)`'s tangent plane over its stretch `s .. s_exit`
    inside the pixel (the ends suffice: the inverse depths of the ray and of
    the plane are both affine along it), and the plane's depth at `s`."""
    z_a, surface = plane_depth_at(geometry, width, height, *seg.at(s))
    xe, ye = seg.at(s_exit)
    # The exit point lies on the pixel's border: read its plane there by
    # stepping back inside (the plane is the same all over the pixel).
    z_b, _ = plane_depth_at(
        geometry, width, height,
        jnp.clip(xe, ix, ix + 1.0 - 1e-4), jnp.clip(ye, iy, iy + 1.0 - 1e-4),
    )  # fmt: skip
    d_a = 1.0 / seg.inv_depth(s) - z_a
    d_b = 1.0 / seg.inv_depth(s_exit) - z_b
    return jnp.minimum(d_a, d_b), jnp.maximum(d_a, d_b), surface, z_a


class _HizMarch(NamedTuple):
    """What the Hi-Z march returns (`(rays, h, w)` each): the soft thickness
    weight of the first pixel whose tangent plane the ray crosses (0 if
    none), whether there is one, the segment interval inside that pixel (for
    the refinement) and the fraction of the iteration budget spent (for the
    distance fade)."""

    mass: Array
    found: Array
    s_in: Array
    s_out: Array
    used: Array


def _hiz_march(geometry, pyramid, shape, seg, thickness, softness, iterations):
    """Hierarchical traversal of the segment; see `SSRConfig.traversal`."""
    height, width = seg.h0x.shape[-2:]
    dtype = seg.dx.dtype
    top = pyramid.levels
    # A nudge past each cell boundary: 1e-3 px along the segment.
    nudge = 1e-3 / _segment_px(seg)

    def body(carry, _):
        s, level, found, done, s_in, s_out, mass, used = carry
        active = ~found & ~done
        x, y = seg.at(s)
        on = (x >= 0) & (x < width) & (y >= 0) & (y < height) & (s <= 1.0)
        size = jnp.left_shift(1, level).astype(dtype)
        s_exit = _cell_exit(seg, jnp.where(on, x, 0.0), jnp.where(on, y, 0.0), size)
        ka, kb = seg.inv_depth(s), seg.inv_depth(s_exit)
        z_near = 1.0 / jnp.maximum(ka, kb)
        z_far = 1.0 / jnp.minimum(ka, kb)
        # The cell at this level.
        cw = jnp.take(pyramid.width, level)
        ch = jnp.take(pyramid.height, level)
        ix = jnp.clip(jnp.floor(x / size).astype(jnp.int32), 0, cw - 1)
        iy = jnp.clip(jnp.floor(y / size).astype(jnp.int32), 0, ch - 1)
        cell = jnp.take(pyramid.offset, level) + iy * cw + ix
        z_min = jnp.take(pyramid.z_min, cell, mode="clip")
        z_max = jnp.take(pyramid.z_max, cell, mode="clip")
        maybe = (z_far > z_min * (1.0 + _BEHIND_EPS)) & (z_near < z_max + thickness)
        # Level 0: the exact test against the pixel's tangent plane at the two
        # ends of the ray's stretch inside the pixel.
        d_near, d_far, surf, z_a = _pixel_stretch(
            geometry, seg, s, s_exit, ix.astype(dtype), iy.astype(dtype),
            width, height,
        )  # fmt: skip
        crosses = surf & (d_far > _BEHIND_EPS * z_a) & (d_near < thickness)
        at_pixel = level == 0
        hit = active & on & at_pixel & crosses
        descend = active & on & ~at_pixel & maybe
        skip = active & on & ~hit & ~descend
        weight = smooth_step(thickness - d_near, softness)
        mass = jnp.where(hit, weight, mass)
        s_in = jnp.where(hit, s, s_in)
        s_out = jnp.where(hit, s_exit, s_out)
        used = used + active.astype(dtype)
        s = jnp.where(skip, s_exit + nudge, s)
        level = jnp.where(skip, jnp.minimum(level + 1, top), level)
        level = jnp.where(descend, level - 1, level)
        return (s, level, found | hit, done | (active & ~on), s_in, s_out, mass,
                used), None  # fmt: skip

    s0 = jnp.broadcast_to(seg.s_start, shape)
    init = (
        s0,
        jnp.zeros(shape, jnp.int32),
        jnp.zeros(shape, bool),
        jnp.zeros(shape, bool),
        s0,
        s0,
        jnp.zeros(shape, dtype),
        jnp.zeros(shape, dtype),
    )
    carry, _ = jax.lax.scan(jax.checkpoint(body), init, None, length=iterations)
    _, _, found, _, s_in, s_out, mass, used = carry
    return _HizMarch(mass, found, s_in, s_out, used / iterations)


def _hiz_rebuild(geometry, seg, march, s_start, thickness, softness, w, h):
    """The Hi-Z hit with gradient: `(s_in, s_out, mass)` of the hit pixel.

    The march's pixel is held; the ray's stretch inside it is rebuilt from
    the segment (it starts at the first sample, or a nudge past the pixel's
    entry, where the traversal stepped into it) and so is its soft thickness
    weight. `s_start` is the march's (value) first sample.
    """
    stop = jax.lax.stop_gradient
    x, y = stop(seg.at(march.s_in))
    ix = jnp.clip(jnp.floor(x), 0, w - 1)
    iy = jnp.clip(jnp.floor(y), 0, h - 1)
    entry = _pixel_entry(seg, ix, iy) + 1e-3 / _segment_px(seg)
    s_in = jnp.where(march.s_in == s_start, seg.s_start, entry)
    s_in = jnp.where(march.found, s_in, stop(march.s_in))
    s_out = jnp.where(march.found, _cell_exit(seg, *seg.at(s_in), 1.0),
                      stop(march.s_out))  # fmt: skip
    d_near, _, _, _ = _pixel_stretch(geometry, seg, s_in, s_out, ix, iy, w, h)
    mass = jnp.where(march.found, smooth_step(thickness - d_near, softness), 0.0)
    return s_in, s_out, mass
