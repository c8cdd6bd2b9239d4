"""Depth of field: a thin-lens circle of confusion and a depth-aware gather blur.

The lens is Mitsuba's `thinlens`: a uniform disk aperture of radius `A`
(world units) at the camera origin and a focus *plane* at `view_z = F` (the
plane `z = F` in camera space, not a sphere of radius `F`). A point at view
depth `z` images to a disk of radius

    coc_px(z) = A * f_px * |1/F - 1/z|,      f_px = W / (2 tan(fov_x / 2))

pixels. `circle_of_confusion` returns it signed: negative in front of the focus
plane (the near field), positive behind it (the far field); sky (`z = inf`)
gets the far limit `A f_px / F`, never `nan`.

The blur is a *scatter-as-gather*. Tap `q` at distance `r` from pixel `p`
spreads its colour uniformly over its own disk; `p` receives it with weight

    w(p, q) = cov(r, c_eff) / area(c_q),
    cov(r, c) = clip((c - r) / edge_px + 1/2, 0, 1),

where `area(c)` is the area the disk covers (each tap's weights sum to 1:
energy conservation), and `edge_px` is the width of the disk's anti-aliased
rim (the bokeh is a disk with a linear rim). Two samplings of the taps
(`DoFConfig(taps=...)`):

- *Bounded taps* (`taps=48`, `SPIRAL_TAPS`): the pixel itself (read exactly,
  standing for the disk of area 1 around it, radius `1/sqrt(pi)`) and a fixed
  golden-angle (Vogel) spiral of `taps` bilinear taps over the annulus beyond
  it, scaled to the radius `R = max(|CoC|) + edge_px / 2` (the dilated tile
  maximum of Jimenez 2014, with the frame as its one tile: every tap whose
  disk reaches a pixel lies within `R` of it). Tap `i` sits at
  `r_i^2 = r_0^2 + (R^2 - r_0^2) ((i + 1/2) / n)^(3/2)` (denser near the
  centre than equal-area, for the many pixels whose CoC is far below `R`) and
  stands for its share `a_i pi (R^2 - r_0^2)` of the annulus, so its weight is
  `a_i pi (R^2 - r_0^2) cov(r_i, c_eff) / area(c_q)` with the continuous
  `area(c) = cov(0, c) + integral_{r_0}^inf cov(r, c) 2 pi r dr` (closed form):
  the same split of the disk as the taps. The cost is `taps` reads per pixel
  whatever the CoC. The pattern has one scale per frame, not one per tile: on
  XLA:CPU a read at a per-tile offset is a gather at ~25 ns per element, and
  48 taps read per 8x8 tile took 2.2 s at 512x512 (slower than the dense
  gather, 1.3-1.7 s in the same loaded hour), where one offset per tap is two
  dynamic slices.
- *Exact* (`taps=None`, the default): every integer pixel offset of the square of
  half-width `max_radius_px + 1` (those beyond weigh 0), `area(c)` the
  discrete sum of `cov` over the offsets (exact on the grid); its cost grows
  with the square of `max_radius_px` (361 taps at 8). It stays the default:
  on the committed 64x48 thin-lens reference 48 spiral taps have 6% lower
  error, but over the nine lenses of `experiments/dof_study.py` (128x96) 2.9%
  higher, up to 10% at the larger apertures, where the spiral's speed would
  matter (docs/dof.md).

Neither has noise (a fixed pattern, no random numbers: `key` is accepted for
the library's uniform signature and unused).
The depth-aware part follows Scheuermann 2004: a tap *behind* `p` spreads
over `p` with `p`'s own circle of confusion, not its own,

    c_far  = c_q + b * (c_p - c_q),            (far field)
    c_near = c_q - b * max(c_q - c_p, 0),      (near field: at most c_p)
    b = sigmoid(dz / depth_softness),

with `dz = (1/z_p - 1/z_q) / max(1/z_p, 1/z_q)` the relative inverse-depth
difference (positive when `q` is behind). So blurred background never spills
onto an in-focus object (`c_p = 0`), a sharp foreground (small `c_q`) never
reaches past its own rim, and behind a blurred near-field pixel the far field
gathers the background within `c_p`: the background that the blurred
foreground hides in the pinhole image but the lens sees around it.

Near and far fields (Jimenez 2014): taps are split by the side of the focus
plane, `near(q) = clip(1/2 - s_q / near_transition_px, 0, 1)` with `s_q` the
signed CoC. The near field is *scattered over* the far field: its summed weight
at `p` is the fraction of `p` that blurred foreground covers,
`alpha = min(sum near w, 1)`, so a blurred foreground object fades out across
its silhouette on both sides, as in a thin-lens render, instead of stopping at
it. The far field is a normalised gather (`p` itself always counts, so it is
never empty):

    out = near_sum / max(near_weight, 1) + (1 - alpha) * far_sum / far_weight

Properties that the tests check: a constant image stays constant; a pixel on
the focus plane with nothing in front of it is unchanged and `A = 0` is the
identity (for the bounded taps when `edge_px <= 2 / sqrt(pi)`, about 1.13: a
wider rim reaches sub-pixel taps, where the exact gather has none before
distance 1); the output is continuous and piecewise smooth in `A`, `F`, the
blend parameters and the colour (the rim and the near/far ramp are linear
clips), with gradient 0 in `A` and `F` where the CoC is clamped at
`max_radius_px`.

The *pre-filtered* variant (`DoFConfig(downsample=k)`, k = 2 or 4) runs the
same gather on a `k x k` box-filtered (mip) image with CoCs divided by `k`, so
the same taps reach `k` times farther, upsamples the result bilinearly and
composites it over the full-resolution image where the CoC (or a neighbouring
foreground's) exceeds about `k` pixels. It trades sharpness of small blurs for
large radii at the cost of `1/k^2` of the taps.

??? cite "References"

    - T. Scheuermann, *Advanced Depth of Field*, GDC 2004 (gather with the
      centre's CoC limiting background samples).
    - J. Jimenez, *Next Generation Post Processing in Call of Duty: Advanced
      Warfare*, SIGGRAPH 2014 Advances in Real-Time Rendering (separate near
      and far fields, the near field's coverage as its alpha, half-resolution
      gathers).
    - M. Potmesil and I. Chakravarty, *A Lens and Aperture Camera Model for
      Synthetic Image Generation*, SIGGRAPH 1981 (the thin-lens circle of
      confusion).
    - H. Vogel, *A better way to construct the sunflower head*, Mathematical
      Biosciences 44, 1979 (the golden-angle spiral).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .._camera import Camera
from .._checks import check_choice, check_floating, check_int, check_shape, check_type
from .._entry import check_effect_args
from .._gbuffer import GBuffer, depth_is_sky
from .._params import Params, param

#: The mip factors of the pre-filtered variant: powers of two, so that the
#: box filter is one level of a mip pyramid; 4 already has 34% more error
#: than 2 on the committed reference (docs/dof.md), so no larger factor.
DOWNSAMPLE_FACTORS = (1, 2, 4)

#: The fewest spiral taps `DoFConfig(taps=...)` accepts: below 8 the spiral
#: does not go once around the disk (8 taps turn 7 golden angles, 2.5 turns).
MIN_TAPS = 8

#: The tap count the docs, tests and benchmarks use for the spiral
#: (`DoFConfig(taps=SPIRAL_TAPS)`): 48 taps had 6% lower MAE than the exact
#: gather on the committed 64x48 thin-lens reference (32: 5% lower; 64: 7%;
#: `python -m tests.test_dof_references`); Jimenez 2014 gathers 49.
SPIRAL_TAPS = 48


class DoFConfig(eqx.Module):
    """Static settings of `dof` (changing one recompiles).

    **Arguments:**

    - `max_radius_px`: the largest circle of confusion the gather resolves, in
      pixels of the gather's resolution; larger ones are clamped to it. The
      gather reads every integer offset within `max_radius_px + 1`
      (`(2 max_radius_px + 3)^2` taps, about 360 for the default 8), so its
      cost grows with the square of this.
    - `downsample`: 1 (full resolution), 2 or 4: the pre-filtered variant
      gathers on a `downsample x downsample` box-filtered image, reaching
      `downsample * max_radius_px` full-resolution pixels.
    - `taps`: the sampling of the gather. `None` (the default): the exact
      dense gather over every integer offset within `max_radius_px + 1` (no
      tap pattern; cost `(2 max_radius_px + 3)^2`). An integer `>= 8` (48,
      `SPIRAL_TAPS`, is the tested count): a golden-angle spiral of that many
      bilinear taps per pixel, scaled to the frame's largest CoC (cost
      independent of `max_radius_px`; 3.9x faster than the exact gather at
      512x512, with lower error on the committed thin-lens reference and
      higher at large apertures, docs/dof.md).
    """

    max_radius_px: int = eqx.field(static=True, default=8)
    downsample: int = eqx.field(static=True, default=1)
    taps: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        check_int("max_radius_px", self.max_radius_px, minimum=1)
        check_int("downsample", self.downsample, minimum=1)
        check_choice("downsample", self.downsample, DOWNSAMPLE_FACTORS)
        if self.taps is not None:
            check_int("taps", self.taps, minimum=MIN_TAPS)


class DoFParams(Params):
    """Continuous parameters of `dof` (new values never recompile).

    **Arguments:**

    - `aperture_radius`: radius `A` of the thin lens's disk aperture, world
      units, `>= 0` (0 is a pinhole: the identity). Mitsuba's `thinlens`
      `aperture_radius`. Default 0.01 (a generic start for fits; the
      `depth_range` scene's reference uses 0.025).
    - `focus_distance`: view depth `F` of the focus plane, world units, `> 0`
      (in front of the camera; a plane, as in Mitsuba's `thinlens`
      `focus_distance`). Default 2.
    - `edge_px`: width of the bokeh disk's linear rim, pixels, in (0, 2]
      (default 1: a disk box-filtered over one pixel; above 2 an in-focus
      pixel would read its neighbours).
    - `depth_softness`: width of the logistic "tap behind the pixel" test, in
      units of relative inverse depth (dimensionless), `> 0` (default 0.05:
      taps 5% farther count as behind with weight 0.73, 20% farther with
      0.98).
    - `near_transition_px`: width, in CoC pixels, of the ramp that splits taps
      into the near field (in front of the focus plane) and the far field,
      `> 0` (default 1: a tap within half a pixel of CoC of the focus plane is
      partly in both, so in-focus pixels meet both fields continuously).
    """

    aperture_radius: Float[Array, ""] = param(0.01, unit="world units", ge=0)
    focus_distance: Float[Array, ""] = param(2.0, unit="world units", gt=0)
    edge_px: Float[Array, ""] = param(1.0, unit="pixels", gt=0, le=2)
    depth_softness: Float[Array, ""] = param(0.05, unit="dimensionless", gt=0)
    near_transition_px: Float[Array, ""] = param(1.0, unit="pixels", gt=0)


# -- the circle of confusion ---------------------------------------------------


def _inverse_depth(view_z: Array, sky: Array) -> Array:
    """`1 / view_z`, and exactly 0 at `sky` pixels, with finite gradients
    (double `where`)."""
    return jnp.where(sky, 0.0, 1.0 / jnp.where(sky, 1.0, view_z)).astype(view_z.dtype)


def _signed_coc(inv_z: Array, camera: Camera, params: DoFParams) -> Array:
    focal_px = camera.focal_px.astype(inv_z.dtype)
    scale = params.aperture_radius.astype(inv_z.dtype) * focal_px
    return scale * (1.0 / params.focus_distance.astype(inv_z.dtype) - inv_z)


def circle_of_confusion(
    view_z: Float[ArrayLike, "h w"], camera: Camera, params: DoFParams
) -> Float[Array, "h w"]:
    """Signed thin-lens circle of confusion radius, in pixels.

    `A * f_px * (1/F - 1/z)`: negative in front of the focus plane (near
    field), positive behind it (far field), 0 on it. Sky pixels (`view_z` inf,
    non-finite or `<= 0`) get the far limit `A * f_px / F`. Not clamped.

    **Arguments:**

    - `view_z`: view-space depth (`GBuffer.view_z`), world units.
    - `camera`: gives `f_px = width / (2 tan(fov_x / 2))`.
    - `params`: `aperture_radius` and `focus_distance` are used.

    **Returns:** the `(h, w)` signed radius in pixels.
    """
    view_z = jnp.asarray(view_z)
    check_floating("view_z", view_z)
    check_shape("view_z", view_z, camera.shape, "the camera's (height, width)")
    check_type("params", params, DoFParams)
    params = params.checked()
    sky = depth_is_sky(view_z, camera)  # no coverage to read: the depth test
    return _signed_coc(_inverse_depth(view_z, sky), camera, params)


# -- the gather ------------------------------------------------------------------


def _disk_offsets(max_radius_px: int) -> tuple[int, np.ndarray, np.ndarray]:
    """The half-width of the tap square and the distinct tap distances with
    their multiplicities (for the per-pixel normaliser `area(c)`)."""
    half = max_radius_px + 1  # cov vanishes beyond c + edge/2 <= max + 1
    d = np.arange(-half, half + 1)
    r2 = (d[:, None] ** 2 + d[None, :] ** 2).ravel()
    r2 = r2[r2 < half**2]
    values, counts = np.unique(r2, return_counts=True)
    return half, np.sqrt(values.astype(np.float64)), counts


def _coverage(r, c, edge):
    """How much of the pixel at distance `r` a disk of radius `c` covers: a
    linear rim of width `edge` centred on the disk's edge."""
    return jnp.clip((c - r) / edge + 0.5, 0.0, 1.0)


def _gather(
    color: Array,  # (C, h, w)
    inv_z: Array,  # (h, w), 0 at sky
    coc: Array,  # (h, w) signed, pixels of this resolution, clamped
    params: DoFParams,
    max_radius_px: int,
) -> tuple[Array, Array]:
    """The near/far scatter-as-gather at one resolution.

    **Returns:** the blurred `(C, h, w)` image and the near field's coverage
    `alpha` `(h, w)`.
    """
    dtype = color.dtype
    h, w = inv_z.shape
    edge = params.edge_px.astype(dtype)
    softness = params.depth_softness.astype(dtype)
    transition = params.near_transition_px.astype(dtype)
    half, radii, counts = _disk_offsets(max_radius_px)

    c_abs = jnp.abs(coc)
    area = jnp.zeros_like(c_abs)
    for r, m in zip(radii, counts, strict=True):  # ~50 distinct distances
        area = area + float(m) * _coverage(float(r), c_abs, edge)
    inv_area = 1.0 / area  # >= cov(0, c) = 1/2 + c/edge > 0
    near = jnp.clip(0.5 - coc / transition, 0.0, 1.0)

    # Off-image taps read inv_area = 0: they carry no weight (dropped).
    pad2 = ((half, half), (half, half))
    p_color = jnp.pad(color, ((0, 0),) + pad2)
    p_inv_z = jnp.pad(inv_z, pad2)
    p_c = jnp.pad(c_abs, pad2)
    p_inv_area = jnp.pad(inv_area, pad2)
    p_near = jnp.pad(near, pad2)

    offsets = jnp.arange(-half, half + 1, dtype=jnp.int32)

    # Checkpointed: the row's backward pass then keeps only the carries of its
    # taps, not their ~15 intermediate maps (30% faster gradients, measured).
    @jax.checkpoint
    def tap(carry, dx, band_col, band, dyf):
        near_col, near_w, far_col, far_w = carry
        start = half + dx
        col_q = jax.lax.dynamic_slice_in_dim(band_col, start, w, axis=2)
        inv_q, c_q, ia_q, n_q = (
            jax.lax.dynamic_slice_in_dim(b, start, w, axis=1) for b in band
        )
        dxf = dx.astype(dtype)
        r = jnp.sqrt(dyf * dyf + dxf * dxf)
        # Relative inverse-depth difference, > 0 when q is behind p.
        den = jnp.maximum(inv_z, inv_q)
        dz = (inv_z - inv_q) / jnp.where(den > 0, den, 1.0)
        behind = jax.nn.sigmoid(dz / softness)
        # Near field: a tap behind p reaches at most p's own CoC.
        c_near = c_q - behind * jnp.maximum(c_q - c_abs, 0.0)
        # Far field: a tap behind p reaches exactly p's CoC (Scheuermann's
        # limit behind far pixels; behind a blurred near pixel it fills in
        # the background the foreground hides).
        c_far = c_q + behind * (c_abs - c_q)
        wn = _coverage(r, c_near, edge) * ia_q * n_q
        wf = _coverage(r, c_far, edge) * ia_q * (1.0 - n_q)
        return (
            near_col + wn * col_q,
            near_w + wn,
            far_col + wf * col_q,
            far_w + wf,
        ), None

    @jax.checkpoint
    def row(carry, dy):
        # One row of taps: a band of the padded maps, then a scan along it.
        # Nested scans compile in seconds; the taps unrolled in Python took
        # 20 s to compile under grad even at radius 5 (and ran no faster).
        start = half + dy
        band_col = jax.lax.dynamic_slice_in_dim(p_color, start, h, axis=1)
        band = tuple(
            jax.lax.dynamic_slice_in_dim(a, start, h, axis=0)
            for a in (p_inv_z, p_c, p_inv_area, p_near)
        )
        dyf = dy.astype(dtype)
        carry, _ = jax.lax.scan(
            lambda c, dx: tap(c, dx, band_col, band, dyf), carry, offsets
        )
        return carry, None

    zeros = jnp.zeros((h, w), dtype)
    init = (jnp.zeros_like(color), zeros, jnp.zeros_like(color), zeros)
    (near_col, near_w, far_col, far_w), _ = jax.lax.scan(row, init, offsets)

    # p itself always belongs to the far field, so that it is never empty (its
    # far weight is at least cov(0, c)/area > 0).
    self_w = _coverage(0.0, c_abs, edge) * inv_area * near
    far_col = far_col + self_w * color
    far_w = far_w + self_w
    far = far_col / far_w
    alpha = jnp.minimum(near_w, 1.0)
    out = near_col / jnp.maximum(near_w, 1.0) + (1.0 - alpha) * far
    return out, alpha


# -- the bounded-tap gather --------------------------------------------------------

#: Radius of the disk of area one pixel, `1 / sqrt(pi)`: the centre tap (the
#: pixel itself, read exactly) stands for that disk and the spiral covers the
#: annulus beyond it, so no area is counted twice and, at `A = 0`, no spiral
#: tap weighs anything for `edge_px <= 2 / sqrt(pi)` (the identity, exactly).
CENTRE_RADIUS_PX = float(1.0 / np.sqrt(np.pi))

#: The golden angle, radians: successive spiral taps turn by it (Vogel 1979).
_GOLDEN_ANGLE = float(np.pi * (3.0 - np.sqrt(5.0)))

#: Radial exponent of the spiral: tap `i` of `n` sits at the fraction
#: `((i + 1/2) / n) ** SPIRAL_EXPONENT` of the pattern's radius (past the
#: centre disk). 1/2 is equal-area (Vogel); 1 puts the taps uniformly in
#: radius, denser at the centre, where the many pixels with a small CoC
#: read (the pattern is scaled by the frame's largest CoC).
SPIRAL_EXPONENT = 0.75

#: Taps per checkpointed group of the bounded-tap gather's scan.
_GROUP = 8


def _spiral(taps: int) -> tuple[np.ndarray, ...]:
    """The tap pattern: unit directions `(cos, sin)` (golden-angle turns),
    the fraction `u_i` of the annulus's squared-radius span at each tap and the
    fraction `a_i` of the annulus's area each tap stands for (they sum to 1)."""
    i = np.arange(taps, dtype=np.float64)
    theta = i * _GOLDEN_ANGLE
    power = 2.0 * SPIRAL_EXPONENT  # of the radius fraction, for r^2
    u = ((i + 0.5) / taps) ** power
    bounds = (np.arange(taps + 1, dtype=np.float64) / taps) ** power
    return np.cos(theta), np.sin(theta), u, np.diff(bounds)


def _disk_moment(r, c, edge):
    """`integral_0^r cov(s, c) 2 pi s ds`: the area that the linear-rim disk of
    radius `c` covers within distance `r` of its centre (closed form)."""
    full = jnp.maximum(c - 0.5 * edge, 0.0)  # cov = 1 up to here
    end = c + 0.5 * edge  # cov = 0 beyond
    level = c / edge + 0.5  # cov(s) = level - s / edge on the rim
    t1 = jnp.minimum(r, full)
    t2 = jnp.clip(r, full, end)
    rim = level * (t2 * t2 - full * full) - (t2**3 - full**3) * (2.0 / 3.0) / edge
    return np.pi * (t1 * t1 + rim)


def _tap_area(c, edge):
    """`area(c)` of the bounded-tap gather: the centre pixel (area 1, coverage
    `cov(0, c)`) plus the disk's coverage of the annulus beyond
    `CENTRE_RADIUS_PX`: the split of the disk that the taps sample, so that a
    tap's light spread over its receivers sums to 1."""
    outer = _disk_moment(c + 0.5 * edge, c, edge) - _disk_moment(
        CENTRE_RADIUS_PX, c, edge
    )
    return _coverage(0.0, c, edge) + outer


def _tap_gather(
    color: Array,  # (C, h, w)
    inv_z: Array,  # (h, w), 0 at sky
    coc_of: Callable[[Array], Array],  # inverse depth -> signed clamped CoC
    params: DoFParams,
    max_radius_px: int,
    taps: int,
) -> tuple[Array, Array]:
    """The near/far scatter-as-gather of `_gather` with a spiral of `taps`
    bilinear taps per pixel (see the module docstring).

    **Returns:** the blurred `(C, h, w)` image and the near field's coverage
    `alpha` `(h, w)`.
    """
    dtype = color.dtype
    n_ch, h, w = color.shape
    edge = params.edge_px.astype(dtype)
    softness = params.depth_softness.astype(dtype)
    transition = params.near_transition_px.astype(dtype)

    coc = coc_of(inv_z)
    c_abs = jnp.abs(coc)
    inv_area = 1.0 / _tap_area(c_abs, edge)  # >= cov(0, c) > 0
    near = jnp.clip(0.5 - coc / transition, 0.0, 1.0)

    # The pattern's radius: every tap q whose disk reaches p lies within
    # max(c_p, c_q) + edge / 2 of p, so the frame's largest CoC plus the rim
    # (the dilated tile maximum with the frame as its one tile; see the
    # module docstring for why not smaller tiles).
    radius = jnp.maximum(jnp.max(c_abs) + 0.5 * edge, CENTRE_RADIUS_PX)
    r0_sq = CENTRE_RADIUS_PX**2
    annulus = np.pi * (radius * radius - r0_sq)

    # Sources: colour and inverse depth edge-extended (a bilinear tap on the
    # border reads the border) and a validity channel that is 0 off the
    # image, so that off-image taps are dropped as in the dense gather. One
    # pixel more than the reach, for the bilinear neighbour.
    pad = max_radius_px + 3
    pads = ((0, 0), (pad, pad), (pad, pad))
    src = jnp.concatenate(
        [
            jnp.pad(jnp.concatenate([color, inv_z[None]]), pads, mode="edge"),
            jnp.pad(jnp.ones((1, h, w), dtype), pads),
        ]
    )

    def fetch(x):
        """Tap `x`'s bilinear read of the sources, `(C + 2, h, w)`."""
        cos_i, sin_i, u_i, _ = x
        r = jnp.sqrt(r0_sq + (radius * radius - r0_sq) * u_i)
        dy, dx = r * sin_i, r * cos_i
        fy, fx = jnp.floor(dy), jnp.floor(dx)
        wy, wx = dy - fy, dx - fx
        y0 = pad + fy.astype(jnp.int32)
        x0 = pad + fx.astype(jnp.int32)
        # Lerp full-width rows in y, then slice and lerp in x (four 2-D
        # dynamic slices, or slices of one block, were 2.5-40x slower).
        r_a = jax.lax.dynamic_slice_in_dim(src, y0, h, axis=1)
        r_b = jax.lax.dynamic_slice_in_dim(src, y0 + 1, h, axis=1)
        rows = r_a + wy * (r_b - r_a)
        q_a = jax.lax.dynamic_slice_in_dim(rows, x0, w, axis=2)
        q_b = jax.lax.dynamic_slice_in_dim(rows, x0 + 1, w, axis=2)
        return q_a + wx * (q_b - q_a)

    def weigh(q, x):
        """Tap `x`'s near and far weights at every pixel, from its read `q`."""
        _, _, u_i, a_i = x
        r = jnp.sqrt(r0_sq + (radius * radius - r0_sq) * u_i)
        inv_q, valid_q = q[n_ch], q[n_ch + 1]
        coc_q = coc_of(inv_q)
        c_q = jnp.abs(coc_q)
        # Tap i stands for the area a_i * annulus of the pattern's disk.
        ia_q = (valid_q * (a_i * annulus)) / _tap_area(c_q, edge)
        n_q = jnp.clip(0.5 - coc_q / transition, 0.0, 1.0)
        den = jnp.maximum(inv_z, inv_q)
        dz = (inv_z - inv_q) / jnp.where(den > 0, den, 1.0)
        behind = jax.nn.sigmoid(dz / softness)
        c_near = c_q - behind * jnp.maximum(c_q - c_abs, 0.0)
        c_far = c_q + behind * (c_abs - c_q)
        wn = _coverage(r, c_near, edge) * ia_q * n_q
        wf = _coverage(r, c_far, edge) * ia_q * (1.0 - n_q)
        return wn, wf, q[:n_ch]

    # Software-pipelined, three taps in flight: step s adds the weights of
    # tap s - 2, weighs the read of tap s - 1 and reads tap s. What crosses a
    # step is a buffer; in one step, XLA:CPU fused the bilinear read and the
    # weights into each of the eight loops that use them and recomputed them
    # there (the forward pass took 2.2x longer, measured at 512x512).
    def step(carry, xs):
        (near_col, near_w, far_col, far_w), q_prev, (wn, wf, col) = carry
        x_prev, x = xs
        acc = (near_col + wn * col, near_w + wn, far_col + wf * col, far_w + wf)
        return (acc, fetch(x), weigh(q_prev, x_prev)), None

    # Nested scans, both checkpointed: the gradient stores the carries of
    # `_GROUP` steps and of the groups, not of every step.
    @jax.checkpoint
    def group(carry, xs):
        return jax.lax.scan(jax.checkpoint(step), carry, xs)[0], None

    # The centre tap: p itself, read exactly, in both fields as offset 0 of
    # the dense gather, plus the far-field share that keeps the far field
    # non-empty (so its far weight is cov(0, c) / area(c) > 0).
    self_w = _coverage(0.0, c_abs, edge) * inv_area
    self_n = self_w * near
    init = (self_n * color, self_n, self_w * color, self_w)
    # Taps 0..n-1, then empty ones (area 0) to drain the pipeline and fill the
    # last group.
    steps = -(-(taps + 2) // _GROUP) * _GROUP
    pattern = [np.zeros(steps + 1) for _ in range(4)]
    for p, a in zip(pattern, _spiral(taps), strict=True):
        p[1 : taps + 1] = a
    pattern = [jnp.asarray(p.reshape(-1), dtype) for p in pattern]
    xs = (
        tuple(p[:steps].reshape(-1, _GROUP) for p in pattern),  # to weigh
        tuple(p[1:].reshape(-1, _GROUP) for p in pattern),  # to read
    )
    zeros = jnp.zeros_like(inv_z)
    empty = jnp.zeros((n_ch + 2, h, w), dtype)
    carry = (init, empty, (zeros, zeros, jnp.zeros_like(color)))
    (near_col, near_w, far_col, far_w), _, _ = jax.lax.scan(group, carry, xs)[0]
    far = far_col / far_w
    alpha = jnp.minimum(near_w, 1.0)
    out = near_col / jnp.maximum(near_w, 1.0) + (1.0 - alpha) * far
    return out, alpha


def _box_down(x: Array, k: int) -> Array:
    """Mean over `k x k` blocks of the two trailing axes (edge-padded)."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % k, (-w) % k
    if ph or pw:
        pad = [(0, 0)] * (x.ndim - 2) + [(0, ph), (0, pw)]
        x = jnp.pad(x, pad, mode="edge")
    hk, wk = x.shape[-2] // k, x.shape[-1] // k
    x = x.reshape(x.shape[:-2] + (hk, k, wk, k))
    return x.mean(axis=(-3, -1))


def _up(x: Array, k: int, shape: tuple[int, int]) -> Array:
    """Bilinear upsampling by `k` (pixel centres aligned), cropped to `shape`."""
    hk, wk = x.shape[-2:]
    big = jax.image.resize(x, x.shape[:-2] + (hk * k, wk * k), method="linear")
    return big[..., : shape[0], : shape[1]]


def _max3(x: Array) -> Array:
    """3x3 maximum filter of an `(h, w)` map (edge-clamped)."""
    p = jnp.pad(x, 1, mode="edge")
    h, w = x.shape
    out = x
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out = jnp.maximum(out, p[dy : dy + h, dx : dx + w])
    return out


def dof(
    gbuffer: GBuffer,
    camera: Camera,
    color: Float[ArrayLike, "h w c"],
    params: DoFParams,
    *,
    config: DoFConfig = DoFConfig(),  # noqa: B008 (immutable, static)
    key: PRNGKeyArray | None = None,
) -> Float[Array, "h w c"]:
    """Thin-lens depth of field of a pinhole image.

    **Arguments:**

    - `gbuffer`: gives `view_z` and the sky mask (`GBuffer.sky`: sky is
      infinitely far).
    - `camera`: the pinhole camera of `color` (its focal length in pixels
      scales the CoC; jitter is irrelevant to a blur).
    - `color`: the pinhole render, `(h, w, c)` linear radiance (any channel
      count), the G-buffer's size.
    - `params`: `DoFParams`, the lens and the blend parameters.
    - `config`: `DoFConfig`, the gather's radius, mip level and sampling.
    - `key`: accepted for the library's uniform signature; the gather is
      deterministic and does not use it.

    **Returns:** the `(h, w, c)` image as the thin lens would see it, same
    dtype as `color`.

    ??? cite "References"

        Scheuermann, *Advanced Depth of Field*, GDC 2004; Jimenez, *Next
        Generation Post Processing in Call of Duty: Advanced Warfare*,
        SIGGRAPH 2014. See the module docstring for the estimator.
    """
    params, color = check_effect_args(
        gbuffer, camera, params, DoFParams, config, DoFConfig, key, color=color
    )

    dtype = color.dtype
    view_z = gbuffer.view_z.astype(dtype)
    inv_z = _inverse_depth(view_z, gbuffer.sky_for(camera))
    coc = _signed_coc(inv_z, camera, params)
    planar = jnp.moveaxis(color, -1, 0)  # (C, h, w): image axes stay minor
    k = config.downsample
    radius = float(config.max_radius_px)

    def coc_of(inv):  # the signed CoC in pixels of the gather's resolution
        return jnp.clip(_signed_coc(inv, camera, params) / k, -radius, radius)

    def gather(col, inv):
        if config.taps is None:
            return _gather(col, inv, coc_of(inv), params, config.max_radius_px)
        return _tap_gather(col, inv, coc_of, params, config.max_radius_px, config.taps)

    if k == 1:
        out, _ = gather(planar, inv_z)
    else:
        low_coc = coc_of(_box_down(inv_z, k))
        low, _ = gather(_box_down(planar, k), _box_down(inv_z, k))
        blurred = _up(low, k, color.shape[:2])
        # Where the low-resolution blur replaces the sharp image: the pixel's
        # own CoC, or that of near-field neighbours that scatter over it (a
        # 3x3 maximum at low resolution, as Jimenez's tile maximum), beyond
        # about k full-resolution pixels.
        low_near = _max3(jnp.maximum(-low_coc, 0.0))
        near_up = _up(low_near[None], k, color.shape[:2])[0] * k
        reach = jnp.maximum(jnp.abs(coc), near_up)
        t = jnp.clip(reach / k, 0.0, 1.0)
        out = planar + t * (blurred - planar)
    return jnp.moveaxis(out, 0, -1).astype(dtype)


__all__ = [
    "CENTRE_RADIUS_PX",
    "SPIRAL_TAPS",
    "DOWNSAMPLE_FACTORS",
    "MIN_TAPS",
    "DoFConfig",
    "DoFParams",
    "circle_of_confusion",
    "dof",
]
