"""XeGTAO's depth-aware spatial denoiser, smooth in depth.

Intel's XeGTAO removes the per-pixel noise of its slice rotation and step
jitter with a small edge-aware blur (`XeGTAO.hlsli`, `XeGTAO_CalculateEdges`
in the main pass, then `XeGTAO_Denoise` once per pass):

1. **Edges** (main pass). For each pixel and each of its four neighbours
   (left, right, top, bottom) a weight in [0, 1] from the depth difference
   `d = z_neighbour - z`, made slope-aware: along each axis the difference is
   also taken after removing the axis' central slope, which is the same for
   both sides, `(d_left + d_right) / 2` (half the second difference: zero on
   a surface whose depth is linear across the pixel), and the smaller of the
   two magnitudes counts. XeGTAO's weight is `saturate(1.25 - e / (0.011 z))`.
2. **Denoise passes** (`DenoisePasses`: XeGTAO's default is 1, `gtao`'s is
   2, the lower error against the ray-traced references; `GTAOConfig`).
   Each pass is a 3x3 blur:
   the centre with weight `beta` (`DenoiseBlurBeta` = 1.2 in the last pass,
   `beta / 5` in the earlier ones), the four neighbours with their edge
   weights, the four diagonals with `0.425` times the two two-step paths
   through the side neighbours (`centre -> left -> top-left` and
   `centre -> top -> top-left`). Before that the centre's edges are made
   symmetric (times the neighbour's edge back to the centre), and a pixel with
   three or four edges lets a little AO leak in from all neighbours (XeGTAO's
   `leak_threshold = 2.5`, `leak_strength = 0.5`), which removes isolated
   pixels.

Deliberate departures, each so that the result is differentiable in depth and
the parameters can be fitted:

- **Smooth edge weights.** `min(|a|, |b|)` becomes the smooth minimum of the
  squares `a^2 b^2 / (a^2 + b^2 + 1e-12)` (at most the smaller square and,
  where the squares are well above 1e-12, at least about half of it; the
  1e-12 keeps float32 gradients finite), and the linear ramp becomes
  `exp(-(e / (tolerance z))^2)`; its default `tolerance = 0.0099` puts the
  half weight where XeGTAO's ramp has it (`0.75 * 0.011 z`). The leak's
  `saturate(1.5 - s)` becomes a ramp whose corner is rounded over 0.1 (C1,
  equal to XeGTAO's away from the corner),
  and its `saturate(edge + leak)` becomes `edge + leak (1 - edge)` (equal at
  a hard edge, never above 1).
- **No 2-bit packing** of the edges (a bandwidth optimisation of GPUs; a step
  function of depth).
- **Borders and sky.** A neighbour off the image or at a sky pixel has weight
  0 (XeGTAO's point-clamp sampler reads the centre itself instead), and the
  slope term of an axis whose other neighbour is missing is left out (the
  plain difference counts). Sky pixels keep their value.
- **Values in full precision.** XeGTAO stores the AO term in 8 bits between
  passes (with its 1.5 scale); here the passes work on the floats.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from .._checks import check_finite, check_int, check_shape, check_value
from .._sampling import fetch_bilinear

#: XeGTAO's diagonal weight, `diagWeight = 0.85 * 0.5`, on each two-step path.
DIAGONAL_WEIGHT = 0.85 * 0.5

#: XeGTAO's leak: pixels whose four (symmetric) edge weights sum to less than
#: `4 - LEAK_THRESHOLD` take in up to `LEAK_STRENGTH` from every neighbour.
LEAK_THRESHOLD = 2.5
LEAK_STRENGTH = 0.5

#: Half width of the rounded corner of the leak ramp, in units of the edge sum.
LEAK_ROUNDING = 0.1

#: The non-final passes use `beta / EARLY_PASS_BETA_DIVISOR` (XeGTAO:
#: `DenoiseBlurBeta / 5` unless `finalApply`): they blur more.
EARLY_PASS_BETA_DIVISOR = 5.0

#: Depth differences are clipped to this many tolerances before squaring: the
#: weight there is `exp(-64^2) = 0` in any precision, and the squares of
#: differences of 1e8 tolerances (near/far ratios of hostile G-buffers) would
#: overflow float32.
_MAX_RELATIVE = 64.0

#: Added to the denominator of the smooth minimum `a^2 b^2 / (a^2 + b^2)`
#: (squared relative depth differences): finite gradients at `a = b = 0` and
#: wherever the square of the denominator underflows.
_SMOOTH_MIN_FLOOR = 1e-12


class DepthEdges(NamedTuple):
    """Per-pixel weights of the links to the four neighbours, `(h, w)` each,
    in [0, 1]: 1 continues the surface, 0 is a depth edge (or a neighbour
    that is off the image or sky)."""

    left: Float[Array, "h w"]
    right: Float[Array, "h w"]
    top: Float[Array, "h w"]
    bottom: Float[Array, "h w"]


def _taps(x: Array):
    """`tap(dx, dy)[i, j] = x[i + dy, j + dx]` for `|dx|, |dy| <= 1`, 0 off the
    image: one zero padding, then static slices (the fastest 3x3 stencil on
    XLA:CPU)."""
    h, w = x.shape
    padded = jnp.pad(x, 1)

    def tap(dx: int, dy: int) -> Array:
        return padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]

    return tap


def _smooth_relu(u: Array, half_width: float) -> Array:
    """`max(u, 0)` with its corner replaced by a parabola on `|u| < half_width`
    (continuous first derivative; equal to `max(u, 0)` elsewhere)."""
    inner = jnp.square(u + half_width) / (4.0 * half_width)
    return jnp.where(u >= half_width, u, jnp.where(u <= -half_width, 0.0, inner))


def depth_edges(
    view_z: Float[Array, "h w"],
    sky: Bool[Array, "h w"],
    depth_tolerance: Float[ArrayLike, ""],
) -> DepthEdges:
    """XeGTAO's edge weights of every pixel to its four neighbours.

    **Arguments:**

    - `view_z`: `(h, w)` view-space depth, finite and positive everywhere
      (`ssfx._screen.ViewGeometry.view_z`: 1 at sky), world units.
    - `sky`: `(h, w)` sky mask.
    - `depth_tolerance`: the relative depth difference (fraction of the
      pixel's `view_z`, dimensionless, > 0) at which a link's weight is
      `1/e`.

    **Returns:** `DepthEdges`; a link's weight is
    `exp(-smoothmin(d^2, c^2) / (depth_tolerance z)^2)` with `d` the depth
    difference to the neighbour and `c` the axis' slope-adjusted difference
    (module doc), 0 to sky and off-image neighbours and at sky pixels.
    """
    z = view_z
    surface = (~sky).astype(z.dtype)
    z_at, surface_at = _taps(z), _taps(surface)
    inv = 1.0 / (depth_tolerance * z)

    def relative(dx, dy):
        d = (z_at(dx, dy) - z) * inv
        return jnp.clip(d, -_MAX_RELATIVE, _MAX_RELATIVE)

    def link(d, c, opposite_ok):
        d2, c2 = d * d, c * c
        # Smooth minimum of the squares. `_SMOOTH_MIN_FLOOR` keeps the
        # gradient's `1 / total^2` finite where `total^2` would underflow
        # (float32, `total` < 1e-19: tiny depth differences or a huge
        # tolerance), with no switch; it changes the exponent by < 1e-12.
        m = d2 * c2 / (d2 + c2 + _SMOOTH_MIN_FLOOR)
        return jnp.exp(-jnp.where(opposite_ok, m, d2))

    out = []
    for (dx, dy), (ox, oy) in (
        ((-1, 0), (1, 0)),  # left, its opposite right
        ((1, 0), (-1, 0)),
        ((0, -1), (0, 1)),  # top, its opposite bottom
        ((0, 1), (0, -1)),
    ):
        d, d_opposite = relative(dx, dy), relative(ox, oy)
        # The slope-adjusted difference, the same on both sides of an axis.
        c = 0.5 * (d + d_opposite)
        opposite_ok = surface_at(ox, oy) > 0
        out.append(link(d, c, opposite_ok) * surface_at(dx, dy) * surface)
    return DepthEdges(*out)


def _blur_weights(edges: DepthEdges, surface: Array):
    """The eight neighbour weights of XeGTAO's 3x3 kernel, `{(dx, dy): w}`:
    symmetric, leaky side weights and two-step diagonal weights."""
    left, right, top, bottom = (_taps(e) for e in edges)
    # Symmetric: times the neighbour's link back to this pixel.
    c_l = edges.left * right(-1, 0)
    c_r = edges.right * left(1, 0)
    c_t = edges.top * bottom(0, -1)
    c_b = edges.bottom * top(0, 1)
    # Leak (XeGTAO: saturate(4 - threshold - sum) / (4 - threshold) * strength,
    # then saturate(edge + leak)), to the neighbours that exist.
    leak = _smooth_relu(
        (4.0 - LEAK_THRESHOLD) - (c_l + c_r + c_t + c_b), LEAK_ROUNDING
    ) * (LEAK_STRENGTH / (4.0 - LEAK_THRESHOLD))
    exists = _taps(surface)
    sides = {}
    for key, c in (((-1, 0), c_l), ((1, 0), c_r), ((0, -1), c_t), ((0, 1), c_b)):
        sides[key] = (c + leak * (1.0 - c)) * exists(*key) * surface
    c_l, c_r, c_t, c_b = sides[(-1, 0)], sides[(1, 0)], sides[(0, -1)], sides[(0, 1)]
    # Diagonals: centre -> side neighbour -> corner, both ways round, with the
    # side neighbour's own (raw) link to the corner.
    k = DIAGONAL_WEIGHT
    diagonals = {
        (-1, -1): k * (c_l * top(-1, 0) + c_t * left(0, -1)),
        (1, -1): k * (c_t * right(0, -1) + c_r * top(1, 0)),
        (-1, 1): k * (c_b * left(0, 1) + c_l * bottom(-1, 0)),
        (1, 1): k * (c_r * bottom(1, 0) + c_b * right(0, 1)),
    }
    return {**sides, **diagonals}


def edge_aware_denoise(
    values: Float[Array, "h w"] | tuple[Float[Array, "h w"], ...],
    edges: DepthEdges,
    sky: Bool[Array, "h w"],
    *,
    passes: int,
    blur_beta: Float[ArrayLike, ""],
) -> Float[Array, "h w"] | tuple[Float[Array, "h w"], ...]:
    """`passes` of XeGTAO's edge-aware 3x3 blur.

    **Arguments:**

    - `values`: an `(h, w)` map, or a tuple of maps blurred with the same
      weights (visibility and the bent normal's components).
    - `edges`: `depth_edges` of the same image.
    - `sky`: `(h, w)` sky mask: sky pixels keep their values and are read by
      no neighbour.
    - `passes`: number of passes (static, >= 0); 0 returns `values`.
    - `blur_beta`: weight of the centre pixel in the last pass against
      neighbour weights of at most 1 (dimensionless, > 0; earlier passes use
      `blur_beta / 5`, as XeGTAO). Larger is sharper.

    **Returns:** the blurred map(s), same structure as `values`: each pixel
    the weighted mean of itself and its eight neighbours.
    """
    check_int("passes", passes, minimum=0)
    passes = int(passes)
    if passes == 0:
        return values
    single = not isinstance(values, tuple)
    maps = (values,) if single else tuple(values)
    dtype = maps[0].dtype
    surface = (~sky).astype(dtype)
    weights = _blur_weights(edges, surface)
    neighbours = sum(weights.values())

    def blur(maps, centre):
        total = centre + neighbours
        out = []
        for m in maps:
            tap = _taps(m)
            acc = centre * m
            for (dx, dy), wt in weights.items():
                acc = acc + wt * tap(dx, dy)
            out.append(jnp.where(sky, m, acc / total))
        return tuple(out)

    beta = jnp.asarray(blur_beta, dtype)
    if passes > 1:
        early = beta / EARLY_PASS_BETA_DIVISOR
        maps = jax.lax.fori_loop(0, passes - 1, lambda _, ms: blur(ms, early), maps)
    maps = blur(maps, beta)
    return maps[0] if single else maps


def gtao_accumulate(
    history: Float[ArrayLike, "h w"],
    av: Float[ArrayLike, "h w"],
    alpha: Float[ArrayLike, ""],
    *,
    motion: Float[ArrayLike, "h w 2"] | None = None,
    valid: Float[ArrayLike, "h w"] | Bool[ArrayLike, "h w"] | None = None,
) -> Float[Array, "h w"]:
    """Temporal accumulation of AO over a TAA-style sequence (reprojected EMA).

    The exponential moving average `alpha * av + (1 - alpha) * history`, with
    the history read where this pixel's surface was in the previous frame.

    With a per-frame key (`gtao(..., key=k_t)`, a new slice rotation and step
    jitter each frame) and a spatial denoiser of 0 or 1 passes, this averages
    the estimator's noise over frames instead of over neighbours (XeGTAO
    leaves this to the renderer's TAA). Pure, jittable and differentiable in
    all its array arguments; the caller carries `history` from frame to
    frame (`jax.lax.scan`).

    **Arguments:**

    - `history`: `(h, w)` the previous output of `gtao_accumulate` (for the
      first frame, that frame's `av`), in the previous frame's pixel grid.
    - `av`: `(h, w)` this frame's ambient visibility (`gtao`, any AO effect).
    - `alpha`: weight of this frame, in (0, 1] (dimensionless; 1 keeps no
      history; about `1 / n` averages the last `n` frames' noise, TAA's
      usual 0.1).
    - `motion`: `(h, w, 2)` backward motion in pixels, jitter removed, the
      convention of `ssfx.aa.TAAFrame.motion`: `pixel + motion` is where this
      pixel's surface was in the previous frame. The history is read there,
      bilinearly; where that lies off the image this frame's `av` is used
      alone. `None`: a static camera (the history is read in place).
    - `valid`: `(h, w)` trust in the reprojected history, in [0, 1] (bool or
      float; e.g. 0 at disocclusions, found by comparing `prev_view_z` with
      the previous depth as `ssfx.aa.taa_update` does): the history's weight
      is `(1 - alpha) * valid`. `None`: 1 everywhere.

    **Returns:** `(h, w)` the accumulated AV, the next call's `history`.
    """
    av = jnp.asarray(av)
    history = jnp.asarray(history, av.dtype)
    check_shape("history", history, av.shape, "the shape of `av`")
    check_shape("av", av, (None, None))
    alpha = check_finite("alpha", jnp.asarray(alpha, av.dtype))
    check_shape("alpha", alpha, ())
    check_value("alpha", (alpha > 0) & (alpha <= 1), "in (0, 1]", alpha)
    keep = 1.0 - alpha
    if motion is not None:
        motion = jnp.asarray(motion, av.dtype)
        check_shape("motion", motion, (*av.shape, 2))
        h, w = av.shape
        cols, rows = jnp.meshgrid(
            jnp.arange(w, dtype=av.dtype) + 0.5, jnp.arange(h, dtype=av.dtype) + 0.5
        )
        centres = jnp.stack([cols, rows], axis=-1)
        # Clamped taps; `inside` is 1 on the image rectangle, 0 off it.
        history, inside = fetch_bilinear(history, centres + motion)
        keep = keep * inside
    if valid is not None:
        valid = jnp.asarray(valid)
        check_shape("valid", valid, av.shape, "the shape of `av`")
        keep = keep * valid.astype(av.dtype)
    return av + keep * (history - av)


__all__ = [
    "DIAGONAL_WEIGHT",
    "DepthEdges",
    "depth_edges",
    "edge_aware_denoise",
    "gtao_accumulate",
]
