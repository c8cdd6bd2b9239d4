"""Horizon-based ambient occlusion (Bavoil, Sainz, Dimitrov 2008)."""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .. import _screen as S
from .._camera import Camera
from .._checks import check_choice, check_int, resolve_key
from .._gbuffer import GBuffer
from .._params import Params, param
from .._safe import safe_div, safe_sqrt
from . import _common as C

#: The choices of `HBAOConfig.gradient`.
GRADIENTS: tuple[str, ...] = ("autodiff", "hand-written")

#: Elevation assigned to samples that cannot raise the horizon (off-screen or
#: sky): below any `sin h - sin t` (which is >= -2).
_NO_HORIZON = -4.0


class HBAOConfig(eqx.Module):
    """Static settings of `hbao` (changing one recompiles).

    **Arguments:**

    - `directions`: screen-space directions per pixel (`N_d` in Bavoil 2008).
      Default 8, the paper's and NVIDIA's HBAO+ default: with the 4x4 noise
      tile and blur that is 128 effective directions.
    - `steps`: ray-marching steps per direction (`N_s`). Default 4: horizons
      within the radius are found to a quarter of it; more steps matter only
      for thin occluders.
    - `falloff`: distance attenuation `W` (see `ssfx.ao._common.falloff`),
      applied to each horizon increment as in Bavoil's per-sample attenuation.
      Default `"smooth"`, whose shape matches the paper's `1 - r^2/R^2` near the
      point and fades to 0 at the radius without a ring.
    - `blur_passes`, `blur_radius`: the depth-aware blur (see `SSAOConfig`).
    - `gradient`: how the march is differentiated. `"autodiff"` (default):
      JAX's own derivative, in forward mode (`jax.jvp`, `jax.jacfwd`: the
      Levenberg-Marquardt fits) and reverse mode. `"hand-written"`: a custom
      VJP that re-fetches each tap instead of storing it, so reverse-mode
      memory stays flat in `steps` and time grows linearly (2.5-6x faster
      than `"autodiff"` at 4-16 steps, no faster at 2; 512x512: `docs/ao.md`,
      Performance).
      It supports reverse mode only (`jax.grad`, `jax.vjp`), hence not the
      default. Values are the same bit for bit.
    """

    directions: int = eqx.field(static=True, default=8)
    steps: int = eqx.field(static=True, default=4)
    falloff: str = eqx.field(static=True, default="smooth")
    blur_passes: int = eqx.field(static=True, default=1)
    blur_radius: int = eqx.field(static=True, default=2)
    gradient: str = eqx.field(static=True, default="autodiff")

    def __check_init__(self):
        check_int("directions", self.directions, minimum=1)
        check_int("steps", self.steps, minimum=1)
        check_choice("falloff", self.falloff, C.FALLOFFS)
        check_int("blur_passes", self.blur_passes, minimum=0)
        check_int("blur_radius", self.blur_radius, minimum=0)
        check_choice("gradient", self.gradient, GRADIENTS)


class HBAOParams(Params):
    """Continuous (fittable) values of `hbao`; new values never recompile.

    The radius is not a field: it is the `radius` input of `hbao` (world
    units), and `radius_multiplier` scales it.

    **Arguments:**

    - `radius_multiplier`: the marched radius is `radius * radius_multiplier`
      (dimensionless, > 0), projected per pixel to
      `radius_px = R * focal_px / view_z`. Default 1; fits tune it.
    - `angle_bias`: tangent bias, radians, in [0, pi/2): a horizon counts only
      above the tangent angle plus this bias (Bavoil 2008, Sec. 3.3). Planes
      are exact without it (the tangent is taken per sample, in the sample's
      own slice); default 0.1 rad (~6 degrees) hides the faceting of
      tessellated curved surfaces.
    - `power`: `AV_out = AV ** power` (the "power exponent" of HBAO+;
      dimensionless, > 0); 1 leaves the estimate unchanged.
    - `softness`: width of the smooth range cut of the `"constant"` falloff,
      world units (>= 0); `softness -> 0` is the hard cut at `R`. Default
      0.002.
    - `blur_depth_sigma`: relative depth tolerance of the blur, positive and
      dimensionless (default 0.05).
    """

    radius_multiplier: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    angle_bias: Float[Array, ""] = param(0.1, unit="radians", ge=0, lt=math.pi / 2)
    power: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    softness: Float[Array, ""] = param(0.002, unit="world units", ge=0)
    blur_depth_sigma: Float[Array, ""] = param(0.05, unit="dimensionless", gt=0)


class _Frame(NamedTuple):
    """Per-pixel values of the march, as separate `(h, w)` components."""

    px: Array
    py: Array
    pz: Array
    # Unit vector toward the camera, V = -P / |P|, and the normal.
    vx: Array
    vy: Array
    vz: Array
    nx: Array
    ny: Array
    nz: Array
    vn: Array  # V . n (> 0 for a visible surface)
    cx: Array  # pixel centre
    cy: Array
    cos_r: Array  # rotation of the direction set
    sin_r: Array
    jitter: Array  # step jitter in [0, 1)
    span_px: Array  # (radius_px - 1)_+: march length beyond the first pixel

    def expand(self) -> _Frame:
        return _Frame(*(c[..., None] for c in self))


def _frame(geometry, camera, radius, noise) -> _Frame:
    g = geometry
    px, py, pz = g.position
    nx, ny, nz = g.normal
    inv_len = 1.0 / jnp.sqrt(px * px + py * py + pz * pz)  # pz > 0
    vx, vy, vz = -px * inv_len, -py * inv_len, -pz * inv_len
    angle = 2.0 * jnp.pi * noise[..., 0]
    radius_px = S.radius_to_px(radius, g.view_z, camera.focal_px)
    return _Frame(
        px, py, pz, vx, vy, vz, nx, ny, nz,
        vx * nx + vy * ny + vz * nz,
        g.pixel_x, g.pixel_y, jnp.cos(angle), jnp.sin(angle), noise[..., 1],
        jnp.maximum(radius_px - 1.0, 0.0),
    )  # fmt: skip


class _Par(NamedTuple):
    """The scalar inputs of the per-sample maths (all differentiable)."""

    cos_b: Array  # cos and sin of the angle bias
    sin_b: Array
    radius: Array  # world units, multiplier applied
    softness: Array


def _par(params: HBAOParams, radius) -> _Par:
    bias = params.angle_bias
    return _Par(jnp.cos(bias), jnp.sin(bias), radius, params.softness)


def _offset(q, fr: _Frame):
    """`X = Q - P` of a fetched tap and the dot products the maths reads."""
    xx, xy, xz = q[0] - fr.px, q[1] - fr.py, q[2] - fr.pz
    x2 = xx * xx + xy * xy + xz * xz
    xv = xx * fr.vx + xy * fr.vy + xz * fr.vz
    xn = xx * fr.nx + xy * fr.ny + xz * fr.nz
    return (xx, xy, xz), x2, xv, xn


def _slice_terms(x2, xv, xn, vn, cos_b, sin_b, radius, softness, *, falloff):
    """Elevation above the biased tangent and falloff weight of a tap, from
    `|X|^2`, `X.V`, `X.n`, `V.n` (Bavoil 2008, Sec. 3)."""
    length = safe_sqrt(x2)
    sin_h = safe_div(xv, length)
    # Tangent of the sample's own slice (span of V and X): T = (V.n) X -
    # (X.n) V, so sin t = V.T / |T|. Per sample rather than per direction,
    # so that pixel-centre snapping never tilts a plane above its tangent.
    t2 = vn * vn * x2 - 2.0 * vn * xn * xv + xn * xn
    sin_t = safe_div(vn * xv - xn, safe_sqrt(t2))
    cos_t = safe_sqrt(1.0 - sin_t * sin_t)
    elevation = sin_h - (sin_t * cos_b + cos_t * sin_b)
    weight = C.soft_falloff(length, radius, falloff, softness)
    return elevation, weight


def _sample(code, pixel, camera, fr: _Frame, par: _Par, falloff):
    """Elevation and weight of one tap: `(elevation, weight, valid)`.

    `code` is the tap's gathered `depth_code`, `pixel` its `S.PixelIndex`;
    the elevation is `_NO_HORIZON` where the tap cannot raise the horizon
    (off-screen, sky, the centre itself).
    """
    q = S.point_at_pixel(code, pixel, camera)
    _, x2, xv, xn = _offset(q, fr)
    elevation, weight = _slice_terms(x2, xv, xn, fr.vn, *par, falloff=falloff)
    usable = (q.valid > 0) & ~q.sky & (x2 > 0)
    return jnp.where(usable, elevation, _NO_HORIZON), weight, q.valid


def _tap_pixel(camera, steps, fr: _Frame, dir_x, dir_y, j):
    """The pixel of step `j` (a Python int or a traced integer) of a direction.

    First step one pixel out (never the centre's own pixel), the rest spread
    over the projected radius, jittered per pixel. Piecewise constant in every
    input (a nearest fetch): no gradient flows through the tap positions.
    """
    h, w = camera.shape
    d = 1.0 + fr.span_px * ((j + fr.jitter) / steps)
    return S.pixel_index(fr.cx + d * dir_x, fr.cy + d * dir_y, w, h)


def _rotated(fr: _Frame, cos_k, sin_k):
    """Direction k rotated by the pixel's noise angle (no trigonometry here)."""
    return cos_k * fr.cos_r - sin_k * fr.sin_r, sin_k * fr.cos_r + cos_k * fr.sin_r


def _direction(depth_code, camera, par: _Par, config, fr: _Frame, cos_k, sin_k):
    """Attenuated horizon occlusion of one direction (or a trailing axis of them).

    Returns `(occlusion, valid)`: Bavoil's `sum_j W_j (sin h_j - sin h_{j-1})`
    over the steps that raise the horizon, and 1.0 where the direction's first
    step lies on-screen (else the direction is dropped).
    """
    dir_x, dir_y = _rotated(fr, cos_k, sin_k)
    horizon = jnp.zeros_like(dir_x)
    occlusion = jnp.zeros_like(dir_x)
    valid_first = None
    for j in range(config.steps):
        pixel = _tap_pixel(camera, config.steps, fr, dir_x, dir_y, j)
        code = jnp.take(depth_code, pixel.flat, mode="clip")
        elevation, weight, valid = _sample(code, pixel, camera, fr, par, config.falloff)
        if valid_first is None:
            valid_first = valid
        # Materialise the step's terms before the horizon chain, so that XLA
        # does not re-fuse earlier steps' arithmetic into the chain's gradient
        # (measured ~30% off the autodiff gradient at 1 x 4 steps).
        elevation, weight = jax.lax.optimization_barrier((elevation, weight))
        # Bavoil 2008, Eq. 4 with per-sample attenuation: each rise of the
        # horizon is weighted by W of the sample that raised it.
        raised = jnp.maximum(elevation, horizon)
        occlusion = occlusion + weight * (raised - horizon)
        horizon = raised
    return occlusion * valid_first, valid_first


def _directions(config) -> Array:
    """`(directions, 2)` table of the unrotated directions' cos and sin."""
    angles = 2.0 * np.pi * np.arange(config.directions) / config.directions
    return jnp.asarray(np.stack([np.cos(angles), np.sin(angles)], -1), jnp.float32)


def _accumulate_vectorised(geometry, camera, par, config, noise):
    """All directions at once on a trailing axis `(h, w, directions)`."""
    fr = _frame(geometry, camera, par.radius, noise).expand()
    table = _directions(config)
    occ, valid = _direction(
        geometry.depth_code, camera, par, config, fr, table[:, 0], table[:, 1]
    )
    return jnp.sum(occ, axis=-1), jnp.sum(valid, axis=-1)


_maybe_checkpoint = jax.checkpoint


def _march_loop(depth_code, camera, par, config, fr):
    """One direction per `fori_loop` step (steps unrolled), body checkpointed."""
    table = _directions(config)

    @_maybe_checkpoint
    def body(k, carry):
        occ_sum, valid_sum = carry
        occ, valid = _direction(
            depth_code, camera, par, config, fr, table[k, 0], table[k, 1]
        )
        return occ_sum + occ, valid_sum + valid

    zero = jnp.zeros(fr.px.shape, fr.px.dtype)
    return jax.lax.fori_loop(0, config.directions, body, (zero, zero))


def _accumulate_loop(geometry, camera, par, config, noise):
    """`_march_loop`, differentiated by JAX."""
    fr = _frame(geometry, camera, par.radius, noise)
    return _march_loop(geometry.depth_code, camera, par, config, fr)


# -- the hand-written backward pass of the march ----------------------------------
#
# Why JAX's own gradient is slow: the horizon chain `h_j = max(e_j, h_{j-1})`
# makes XLA re-fuse the chain of maxima, and the select pairs of `max`'s
# derivative, into every step's gradient. In the optimised HLO of the
# gradient (4 directions, blur off, 64x64) the `maximum` ops grow 28 -> 66 ->
# 190 and the `select` ops 463 -> 931 -> 2059 for 2 -> 4 -> 8 steps, while
# the gathers stay at 2 per step: the time grows quadratically in `steps`,
# and the checkpointed body keeps every step's intermediates of a direction.
#
# The occlusion of a direction is a sum over the taps that raise its horizon,
# `occ = sum_j r_j W_j (e_j - h_{j-1})` with `r_j = [e_j > h_{j-1}]` piecewise
# constant and `h_{j-1}` the elevation of the previous raising tap (or 0):
#
#     d occ = sum_j r_j [(e_j - h_{j-1}) dW_j + W_j de_j - W_j de_prev(j)].
#
# The backward pass replays the march one step at a time: the step's tap is
# re-fetched, `(e_j, W_j)` recomputed and pulled back with the cotangents
# `(r_j W_j, r_j (e_j - h_{j-1}))`; the last term, owed to the previous
# raising tap, is paid from a carried copy of that tap's unit pull-back (the
# pending raiser), and a tap's depth cotangent is scattered once, when it
# stops being the pending raiser. Nothing is stored per step: memory is
# O(h w) at any step count and time linear in it. At a tie `e_j == h_{j-1}`
# (two steps on one pixel) JAX splits `max`'s derivative in halves and this
# pass gives it all to the earlier tap: the two taps are the same function of
# the same depths, so the gradients agree.
#
# The pull-back is reduced by hand to what the per-sample maths depends on
# (`_slice_terms` of `|X|^2, X.V, X.n, V.n` and the four scalars): the tap's
# depth, the centre's depth (`P = view_z ray`; `V = -P/|P|` does not depend
# on it), the normal. Pulling back through every `_Frame` field instead
# compiled to 75 fusions per step (XLA duplicates a pull-back per output) and
# ran at 13x the forward pass.


class _Surface(NamedTuple):
    """The fields of `S.ViewGeometry` that `_frame` reads."""

    view_z: Array
    position: tuple
    normal: tuple
    pixel_x: Array
    pixel_y: Array


class _Fixed(NamedTuple):
    """Inputs of the march that only place taps (no gradient through them)."""

    camera: Camera
    ray: tuple
    pixel_x: Array
    pixel_y: Array
    noise: Array


def _fixed_frame(view_z, normal, par: _Par, fixed: _Fixed) -> _Frame:
    position = tuple(view_z * r for r in fixed.ray)  # as `S.view_geometry`
    surface = _Surface(view_z, position, normal, fixed.pixel_x, fixed.pixel_y)
    return _frame(surface, fixed.camera, par.radius, fixed.noise)


def _accumulate_custom_vjp(geometry, camera, par, config, noise):
    """`_accumulate_loop`'s values, with the hand-written backward pass.

    Differentiable: the depth table (taps), the centre's depth, the normal and
    `par`. No gradient flows to the camera through the march (the fits tune
    Params and depth, never the camera).
    """
    fixed = _Fixed(camera, geometry.ray, geometry.pixel_x, geometry.pixel_y, noise)

    @jax.custom_vjp
    def march(depth_code, view_z, normal, par, fixed):
        fr = _fixed_frame(view_z, normal, par, fixed)
        return _march_loop(depth_code, fixed.camera, par, config, fr)

    def fwd(*args):
        return march.fun(*args), args

    def bwd(res, cts):
        depth_code, view_z, normal, par, fixed = res
        fr = _fixed_frame(view_z, normal, par, fixed)
        grads = _march_bwd(depth_code, fr, fixed, par, config, cts[0])
        return (*grads, jax.tree_util.tree_map(jnp.zeros_like, fixed))

    march.defvjp(fwd, bwd)
    return march(
        geometry.depth_code,
        geometry.view_z,
        tuple(geometry.normal),
        par,
        jax.lax.stop_gradient(fixed),
    )


def _march_bwd(depth_code, fr: _Frame, fixed: _Fixed, par: _Par, config, ct_occ):
    """Cotangents of `(depth_code, view_z, normal, par)` for `ct_occ`."""
    camera, ray = fixed.camera, fixed.ray
    table = _directions(config)
    shape, dtype = fr.px.shape, fr.px.dtype
    zero = jnp.zeros(shape, dtype)
    # The scalars as maps: their cotangents accumulate per pixel and are
    # summed once at the end (a reduction per step would cost more).
    scalars = tuple(jnp.broadcast_to(s, shape) for s in par)
    v, n = (fr.vx, fr.vy, fr.vz), (fr.nx, fr.ny, fr.nz)
    terms = functools.partial(_slice_terms, falloff=config.falloff)

    def chain(g, x, dq):
        """Cotangents of `(x2, xv, xn, vn, *par)` to the tap's depth code and
        `(view_z, n_x, n_y, n_z, *par)` of the centre."""
        g_x2, g_xv, g_xn, g_vn = g[:4]
        dx = [
            2.0 * xi * g_x2 + vi * g_xv + ni * g_xn
            for xi, vi, ni in zip(x, v, n, strict=True)
        ]
        d_code = dx[0] * dq[0] + dx[1] * dq[1] + dx[2] * dq[2]
        d_z = -(dx[0] * ray[0] + dx[1] * ray[1] + dx[2] * ray[2])  # X = Q - z ray
        d_n = [
            xi * g_xn + vi * g_vn for xi, vi in zip(x, v, strict=True)
        ]  # also vn = V.n
        return d_code, (d_z, *d_n, *g[4:])

    def direction(k, acc):
        dir_x, dir_y = _rotated(fr, table[k, 0], table[k, 1])
        first = _tap_pixel(camera, config.steps, fr, dir_x, dir_y, 0)
        ct = ct_occ * first.inside.astype(dtype)  # dropped directions: 0

        def step(j, carry):
            acc_code, acc, horizon, pend_flat, pend_code, pend = carry
            pixel = _tap_pixel(camera, config.steps, fr, dir_x, dir_y, j)
            code = jnp.take(depth_code, pixel.flat, mode="clip")
            q, dq = jax.jvp(
                lambda c: tuple(S.point_at_pixel(c, pixel, camera)[:3]),
                (code,),
                (jnp.ones_like(code),),
            )
            x, x2, xv, xn = _offset(q, fr)
            (elevation, weight), pull = jax.vjp(terms, x2, xv, xn, fr.vn, *scalars)
            usable = (pixel.inside & (code > 0)) & (x2 > 0)
            elevation = jnp.where(usable, elevation, _NO_HORIZON)
            raised = elevation > horizon  # implies usable (horizon >= 0)
            # The unit pull-backs of e and of W; the step's cotangents are a
            # combination of the two.
            unit_code, unit = chain(pull((jnp.ones_like(code), zero)), x, dq)
            w_code, w_in = chain(pull((zero, jnp.ones_like(code))), x, dq)
            c_e = jnp.where(raised, ct * weight, 0.0)
            c_w = jnp.where(raised, ct * (elevation - horizon), 0.0)
            now_code = c_e * unit_code + c_w * w_code
            now = tuple(c_e * u + c_w * wi for u, wi in zip(unit, w_in, strict=True))
            # -W_j de_prev: owed by the pending raiser, which this tap replaces.
            owed = jnp.where(raised, -ct * weight, 0.0)
            acc = tuple(
                a + b + owed * u
                for a, b, u in zip(acc[:6], now[:6], pend[1:], strict=True)
            ) + tuple(a + b for a, b in zip(acc[6:], now[6:], strict=True))
            done = jnp.where(raised, pend_code + owed * pend[0], 0.0)
            acc_code = acc_code.at[pend_flat].add(done, mode="promise_in_bounds")
            pend_flat = jnp.where(raised, pixel.flat, pend_flat)
            pend_code = jnp.where(raised, now_code, pend_code)
            # `e` depends on the first six inputs only (not radius, softness).
            pend = tuple(
                jnp.where(raised, u, p)
                for u, p in zip((unit_code, *unit[:6]), pend, strict=True)
            )
            horizon = jnp.where(raised, elevation, horizon)
            return acc_code, acc, horizon, pend_flat, pend_code, pend

        acc_code, acc = acc
        init = (acc_code, acc, zero, jnp.zeros(shape, jnp.int32), zero, (zero,) * 7)
        acc_code, acc, _, pend_flat, pend_code, _ = jax.lax.fori_loop(
            0, config.steps, step, init
        )
        # The last raiser owes nothing (no later tap replaces it).
        acc_code = acc_code.at[pend_flat].add(pend_code, mode="promise_in_bounds")
        return acc_code, acc

    init = (jnp.zeros_like(depth_code), (zero,) * 8)
    acc_code, acc = jax.lax.fori_loop(0, config.directions, direction, init)
    d_par = _Par(
        *(jnp.sum(a).astype(s.dtype) for a, s in zip(acc[4:], par, strict=True))
    )
    return acc_code, acc[0], tuple(acc[1:4]), d_par


_STRATEGIES = {
    "vectorised": _accumulate_vectorised,
    "loop": _accumulate_loop,
    "custom_vjp": _accumulate_custom_vjp,
}
# Measured at 512x512, 8 directions x 4 steps, 2-core CPU shared with other
# jobs (median ms, forward / gradient w.r.t. depth and Params, two runs each):
# vectorised over a trailing direction axis 36-64 / 800-1560, `fori_loop` over
# directions with a checkpointed body 36-37 / 650-1260. The loop is as fast or
# faster and needs O(h w) memory instead of O(h w directions); it is used
# (`"custom_vjp"` for `HBAOConfig(gradient="hand-written")`: the same values).
_ACCUMULATE = "loop"


def hbao(
    gbuffer: GBuffer,
    camera: Camera,
    params: HBAOParams,
    *,
    radius: float | Float[ArrayLike, ""] = 0.5,
    config: HBAOConfig = HBAOConfig(),  # noqa: B008 (immutable, static)
    key: PRNGKeyArray | None = None,
) -> Float[Array, "h w"]:
    """Horizon-based ambient visibility: screen-space ray marching of horizons.

    For every pixel, `config.directions` screen-space directions (rotated per
    pixel by the 4x4 noise tile from `key`) are marched for `config.steps`
    steps over the projected radius `radius_px = R f / view_z`, `R = radius *
    radius_multiplier` (step positions
    jittered per pixel). Along each direction the elevation of the horizon is
    raised by every sample above it, each rise attenuated by `W(|X|)` of the
    sample's distance (Bavoil 2008, Eq. 4 and Sec. 3.2): the direction's
    occlusion is `sum W (sin h - sin t)` above the tangent angle `t` (taken
    from the G-buffer normal, plus `angle_bias`), and
    `AV = 1 - mean over directions`, then `AV ** power` after the blur.

    Bavoil's measure integrates `cos(elevation)` over the hemisphere around the
    view direction (uniform solid angle), not the cosine to the normal of the
    AV definition: on the same geometry it reads darker than ray-traced AV
    (GTAO corrects this).

    Border policy: a direction whose first step is off-screen is dropped and
    the mean renormalised over the others; later off-screen steps and sky
    samples never raise the horizon (count as unoccluded). A pixel with every
    direction dropped reads 1. Sky pixels output exactly 1.

    Gradients: `config.gradient="hand-written"` gives the march a
    hand-written backward pass (reverse mode only) that re-fetches each tap
    instead of storing it: memory O(h w) at any step count, time linear in
    `steps`. It differentiates with respect to the Params, `radius`, the depth
    and the normal; no gradient reaches the camera through the taps'
    positions (only through the shaded points).

    **Arguments:**

    - `gbuffer`: the frame's G-buffer (`view_z` and `normal` are used).
    - `camera`: the camera that saw it (same image size).
    - `params`: `HBAOParams` (radius multiplier, angle bias, power, softness,
      blur).
    - `radius`: the radius of the ambient visibility estimated, world units
      (> 0; default 0.5).
    - `config`: `HBAOConfig` (directions, steps, falloff, blur).
    - `key`: PRNG key of the noise tile; `None` uses `jax.random.key(0)`.

    **Returns:** ambient visibility, `(h, w)`, in [0, 1] (1 = unoccluded).

    ??? cite

        [Bavoil, Sainz, Dimitrov 2008, "Image-space horizon-based ambient
        occlusion"](https://doi.org/10.1145/1401032.1401061);
        [McGuire, Mara, Luebke 2012, "Scalable ambient obscurance"](
        https://research.nvidia.com/publication/scalable-ambient-obscurance)
        (the smooth falloff).

        ```bibtex
        @inproceedings{Bavoil2008HBAO,
          title = {Image-Space Horizon-Based Ambient Occlusion},
          author = {Bavoil, Louis and Sainz, Miguel and Dimitrov, Rouslan},
          booktitle = {ACM SIGGRAPH 2008 Talks},
          year = {2008},
        }
        ```
    """
    params, geometry, radius = C.prepare(
        gbuffer, camera, params, HBAOParams, config, HBAOConfig, key, radius
    )
    noise = C.tiled_noise(resolve_key(key), camera.shape, channels=2)
    strategy = "custom_vjp" if config.gradient == "hand-written" else _ACCUMULATE
    occ, valid = _STRATEGIES[strategy](
        geometry, camera, _par(params, radius), config, noise
    )
    av = C.visibility_from_sums(occ, valid)
    av = C.blur(av, geometry, config, params.blur_depth_sigma)
    av = jnp.clip(av, 0.0, 1.0)
    return C.finish(C.apply_power(av, params.power), geometry.sky)
