"""Pieces shared by the screen-space ambient-occlusion effects (SSAO, HBAO, GTAO).

## What every AO effect estimates

Ambient visibility, the same quantity the ray-traced ground truth in
`data_gen/ao.py` renders:

    AV(x) = 1 - (1/pi) * integral over the hemisphere around n of
            O(w) W(t) cos(w, n) dw

with `O(w) = 1` when a ray from `x` in direction `w` hits a surface within the
world-space radius `R` (at distance `t`), `W` a falloff in world units
(`falloff`), and `n` the G-buffer shading normal (flipped toward the viewer).

## Conventions (every effect in `ssfx.ao` follows them)

- **Output**: `Float[Array, "h w"]` in `[0, 1]`, 1 = unoccluded; sky pixels
  output exactly 1 (`finish`).
- **Space**: effects work in camera (view) space; positions are rebuilt from
  `view_z` alone (`view_geometry`), so gradients with respect to depth flow
  through every position. Normals come from the G-buffer; zero normals are
  replaced by the direction to the camera (a facing surface), which keeps them
  finite and never occludes a facing plane.
- **Radius**: given in world units, projected per pixel with `radius_to_px`.
- **Borders**: samples that project outside the image are *dropped*, never
  clamped to the edge (a clamped read invents a wall of edge pixels). The
  remaining samples are renormalised; when every sample of a pixel is
  off-screen there is no evidence of occlusion and the pixel reads 1
  (`visibility_from_sums`).
- **Sky samples** (samples landing on sky pixels) count as unoccluded.
- **Randomness**: one `key` argument; `None` means `default_key()`, the fixed
  key `jax.random.key(0)`, so that an effect without a key is deterministic.
  The key seeds a small tiled noise pattern (`tiled_noise`, 4x4 as in the
  classic SSAO lecture material) that rotates and jitters each pixel's
  samples; the depth-aware blur (`bilateral_blur`) then averages the pattern
  away.
- **Smooth tests**: hard comparisons (a sample behind the surface, an occluder
  within the radius) are replaced by logistic steps `smooth_step(x, softness)`
  with `softness` in world units; `softness -> 0` recovers the hard test
  exactly in floating point.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from .._camera import Camera
from .._gbuffer import GBuffer
from .._safe import safe_div, safe_sqrt

Falloff = Literal["constant", "linear", "smooth"]
FALLOFFS: tuple[str, ...] = ("constant", "linear", "smooth")

#: Side of the tiled noise pattern, in pixels. Four follows the lecture's SSAO
#: recipe and Bavoil 2008 (a 4x4 tile of random rotations): 16 distinct
#: rotations are enough to break up banding, and the tile is small enough for a
#: 5x5 blur (`bilateral_blur` with `radius=2`) to average it out exactly.
NOISE_TILE = 4

#: Seed of the key used when an effect is called with `key=None`.
DEFAULT_SEED = 0


# -- argument checks ------------------------------------------------------------


def as_float(x) -> Array:
    """`jnp.asarray`, with integer input cast to float32 (the `Params` converter)."""
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.float32)


def check_inputs(gbuffer: GBuffer, camera: Camera) -> None:
    """Raise `ValueError` unless the G-buffer has the camera's image size."""
    if tuple(gbuffer.shape) != tuple(camera.shape):
        raise ValueError(
            f"`gbuffer` has shape {tuple(gbuffer.shape)} but `camera` makes images "
            f"of shape {tuple(camera.shape)} (height, width)"
        )


def check_int(name: str, value, *, minimum: int) -> None:
    """Raise `ValueError` unless `value` is a Python int `>= minimum`."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or value < minimum
    ):
        raise ValueError(f"`{name}` must be an integer >= {minimum}, got {value!r}")


def check_choice(name: str, value, choices: tuple[str, ...]) -> None:
    """Raise `ValueError` unless `value` is one of `choices`."""
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}")


def check_positive(name: str, x: Array, *, allow_zero: bool = False) -> Array:
    """`eqx.error_if` that `x` is finite and positive (or `>= 0`); entry points only."""
    bad = (x < 0) if allow_zero else (x <= 0)
    bad = bad | ~jnp.isfinite(x)
    what = "non-negative" if allow_zero else "positive"
    return eqx.error_if(x, jnp.any(bad), f"`{name}` must be finite and {what}")


# -- keys and noise -------------------------------------------------------------


def default_key() -> PRNGKeyArray:
    """The key effects use when called with `key=None`: `jax.random.key(0)`."""
    return jax.random.key(DEFAULT_SEED)


def resolve_key(key: PRNGKeyArray | None) -> PRNGKeyArray:
    """`key`, or `default_key()` when it is `None`."""
    return default_key() if key is None else key


def noise_tile(
    key: PRNGKeyArray, *, tile: int = NOISE_TILE, channels: int = 2
) -> Float[Array, "tile tile channels"]:
    """A `tile x tile` pattern of stratified random numbers in `[0, 1)`.

    Each channel is a random permutation of the `tile^2` strata
    `[k / tile^2, (k + 1) / tile^2)`, with a uniform offset inside each stratum:
    over one tile every channel is spread evenly over `[0, 1)` (a rotation
    channel covers the circle evenly), which is what lets a blur over one tile
    average the pattern away.
    """
    n = tile * tile
    keys = jax.random.split(key, 2 * channels)
    out = []
    for c in range(channels):
        perm = jax.random.permutation(keys[2 * c], n).astype(jnp.float32)
        u = jax.random.uniform(keys[2 * c + 1], (n,), jnp.float32)
        out.append(((perm + u) / n).reshape(tile, tile))
    return jnp.stack(out, axis=-1)


def tiled_noise(
    key: PRNGKeyArray,
    shape: tuple[int, int],
    *,
    tile: int = NOISE_TILE,
    channels: int = 2,
) -> Float[Array, "h w channels"]:
    """`noise_tile(key)` repeated over an image of `shape = (h, w)`.

    Pixel `(i, j)` reads tile entry `(i % tile, j % tile)`.
    """
    h, w = shape
    pattern = noise_tile(key, tile=tile, channels=channels)
    reps = (-(-h // tile), -(-w // tile), 1)
    return jnp.tile(pattern, reps)[:h, :w]


# -- geometry -------------------------------------------------------------------


def radius_to_px(
    radius_world: Float[ArrayLike, "*#s"],
    view_z: Float[ArrayLike, "*#s"],
    focal_px: Float[ArrayLike, ""],
) -> Float[Array, "*s"]:
    """Screen-space size in pixels of a world-space length at depth `view_z`.

    `radius_px = radius_world * focal_px / view_z` (the pinhole projection of a
    length parallel to the image plane). `view_z <= 0` gives 0.
    """
    num, den = jnp.broadcast_arrays(
        jnp.asarray(radius_world) * focal_px, jnp.maximum(jnp.asarray(view_z), 0.0)
    )
    return safe_div(num, den)


class ViewGeometry(NamedTuple):
    """Camera-space geometry of a G-buffer, as the AO effects consume it.

    Vectors are kept as separate `(h, w)` components: on XLA:CPU, slicing and
    stacking `(h, w, 3)` arrays costs more under `grad` than all the AO
    arithmetic (measured: the gradient through a stacked position map was 4x
    that of the whole HBAO sample loop at 512x512).

    - `view_z`: `(h, w)` depth, world units; sky pixels hold 1.0 (finite
      arithmetic, always masked out).
    - `px`, `py`, `pz`: camera-space point of each pixel centre, rebuilt from
      `view_z` (differentiable in depth).
    - `nx`, `ny`, `nz`: camera-space unit normal; zero normals replaced by the
      unit vector toward the camera.
    - `sky`: `(h, w)` True where no surface is seen.
    - `depth_code`: `(h * w,)` the gather source of `fetch_view_position`:
      `view_z` where covered, 0 at sky (one gather gives depth and sky flag).
    """

    view_z: Float[Array, "h w"]
    px: Float[Array, "h w"]
    py: Float[Array, "h w"]
    pz: Float[Array, "h w"]
    nx: Float[Array, "h w"]
    ny: Float[Array, "h w"]
    nz: Float[Array, "h w"]
    sky: Bool[Array, "h w"]
    depth_code: Float[Array, " hw"]

    @property
    def position(self) -> Float[Array, "h w 3"]:
        """`(px, py, pz)` stacked on a last axis."""
        return jnp.stack([self.px, self.py, self.pz], axis=-1)

    @property
    def normal(self) -> Float[Array, "h w 3"]:
        """`(nx, ny, nz)` stacked on a last axis."""
        return jnp.stack([self.nx, self.ny, self.nz], axis=-1)


def view_geometry(gbuffer: GBuffer, camera: Camera) -> ViewGeometry:
    """Camera-space positions and normals of every pixel (see `ViewGeometry`)."""
    check_inputs(gbuffer, camera)
    h, w = camera.shape
    sky = gbuffer.sky | ~jnp.isfinite(gbuffer.view_z) | (gbuffer.view_z <= 0)
    view_z = jnp.where(sky, 1.0, gbuffer.view_z)
    inv_f = 1.0 / camera.focal_px
    cols = jnp.arange(w, dtype=view_z.dtype)[None, :]
    rows = jnp.arange(h, dtype=view_z.dtype)[:, None]
    px = (cols + (0.5 - 0.5 * w) + camera.jitter_px[0]) * inv_f * view_z
    py = ((0.5 * h - 0.5) - rows - camera.jitter_px[1]) * inv_f * view_z
    pz = view_z
    rot = camera.world_to_camera[:3, :3]
    wn = gbuffer.normal
    n = [rot[i, 0] * wn[..., 0] + rot[i, 1] * wn[..., 1] + rot[i, 2] * wn[..., 2]
         for i in range(3)]  # fmt: skip
    n2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
    ok = n2 > 0.25  # unit normals (flipped or not) pass; zero normals fail
    inv_n = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
    p2 = px * px + py * py + pz * pz
    inv_p = 1.0 / jnp.sqrt(p2)  # p2 >= z^2 > 0
    nx, ny, nz = (
        jnp.where(ok, c * inv_n, -pc * inv_p)
        for c, pc in zip(n, (px, py, pz), strict=True)
    )
    depth_code = jnp.where(sky, 0.0, view_z).reshape(-1)
    return ViewGeometry(view_z, px, py, pz, nx, ny, nz, sky, depth_code)


class Fetched(NamedTuple):
    """What `fetch_view_position` returns, all of the sample shape `*s`.

    - `x`, `y`, `z`: camera-space point seen at the sample's pixel centre
      (components kept apart: `(..., 3)` arrays with a short last axis are slow
      on XLA:CPU); 0 where not `valid` or `sky`.
    - `valid`: 1.0 where the sample lies on-screen (and is finite), else 0.0;
      dropped samples must be left out of the normalisation.
    - `sky`: True where the sample's pixel is sky (counts as unoccluded).
    """

    x: Float[Array, "*s"]
    y: Float[Array, "*s"]
    z: Float[Array, "*s"]
    valid: Float[Array, "*s"]
    sky: Bool[Array, "*s"]

    @property
    def position(self) -> Float[Array, "*s 3"]:
        """`(x, y, z)` stacked on a last axis."""
        return jnp.stack([self.x, self.y, self.z], axis=-1)


def fetch_view_position(
    geometry: ViewGeometry,
    camera: Camera,
    pixel_x: Float[ArrayLike, "*s"],
    pixel_y: Float[ArrayLike, "*s"],
) -> Fetched:
    """The camera-space point seen by the pixel that contains `(pixel_x, pixel_y)`.

    One `jnp.take` of the flattened depth map per sample (the fastest random
    gather on XLA:CPU, DESIGN.md); the point is rebuilt from the fetched depth
    at the *pixel centre* of the containing pixel, so it is an exact surface
    point (no interpolation across silhouettes). Off-screen samples are marked
    invalid and read nothing (never the clamped edge). The gradient flows into
    the fetched pixel's depth, not into the position (a nearest fetch is
    piecewise constant in position). Non-finite positions are invalid.

    **Arguments:**

    - `geometry`: from `view_geometry`.
    - `camera`: the camera of the frame.
    - `pixel_x`, `pixel_y`: continuous pixel coordinates (column, row; pixel
      centres at `i + 0.5`), any matching shape `*s`; put a tap axis last.

    **Returns:** a `Fetched` of shape `*s`.
    """
    x, y = jnp.asarray(pixel_x), jnp.asarray(pixel_y)
    h, w = camera.shape
    # Comparisons are False for nan, so non-finite positions are outside.
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    # Truncation equals floor on the clipped (non-negative) coordinates.
    ix = jnp.clip(jnp.where(inside, x, 0.0), 0, w - 1).astype(jnp.int32)
    iy = jnp.clip(jnp.where(inside, y, 0.0), 0, h - 1).astype(jnp.int32)
    code = jnp.take(geometry.depth_code, iy * w + ix, mode="clip")
    sky = inside & (code <= 0)
    surface = inside & (code > 0)
    z = jnp.where(surface, code, 0.0)
    inv_f = 1.0 / camera.focal_px
    cx = (ix.astype(z.dtype) + (0.5 - 0.5 * w) + camera.jitter_px[0]) * inv_f
    cy = ((0.5 * h - 0.5) - iy.astype(z.dtype) - camera.jitter_px[1]) * inv_f
    return Fetched(cx * z, cy * z, z, inside.astype(z.dtype), sky)


def tangent_frame(
    nx: Float[Array, "*s"], ny: Float[Array, "*s"], nz: Float[Array, "*s"]
) -> tuple[tuple[Array, Array, Array], tuple[Array, Array, Array]]:
    """Components of two unit vectors `t, b` with `(t, b, n)` orthonormal.

    Branch-free construction of Duff et al. 2017 ("Building an orthonormal
    basis, revisited"); finite for every unit normal `n = (nx, ny, nz)`.
    """
    sign = jnp.where(nz >= 0, 1.0, -1.0)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    t = (1.0 + sign * nx * nx * a, sign * b, -sign * nx)
    bb = (b, sign + ny * ny * a, -ny)
    return t, bb


# -- smooth tests and falloff ---------------------------------------------------


def smooth_step(
    x: Float[ArrayLike, "*s"], softness: Float[ArrayLike, "*#s"]
) -> Float[Array, "*s"]:
    """A differentiable `x > 0`: the logistic `sigmoid(x / softness)`.

    `softness` is in the units of `x` (world units for the AO depth and range
    tests). As `softness -> 0` the result saturates to exactly 0 or 1 in float
    arithmetic (the hard test; `x == 0` gives 0.5). `softness <= 0` is treated
    as a tiny positive value.
    """
    x = jnp.asarray(x)
    softness = jnp.maximum(jnp.asarray(softness), 1e-30)
    return jax.nn.sigmoid(x / softness)


def falloff(
    distance: Float[ArrayLike, "*s"],
    radius: Float[ArrayLike, "*#s"],
    kind: Falloff,
) -> Float[Array, "*s"]:
    """The distance weight `W(t)` of the AV definition, in world units.

    - `"constant"`: `W = 1` (plain ambient occlusion within the radius);
    - `"linear"`: `W = 1 - t/R`;
    - `"smooth"`: `W = (1 - (t/R)^2)^2`, McGuire et al. 2012's falloff, smooth
      at `t = R` so that occluders fade out without a visible ring.

    `W` is 0 for `t >= R` (the `constant` step at `R` is a hard cut: combine it
    with `smooth_step(R - t, softness)` where a gradient in `R` is needed).

    ??? cite

        [McGuire, Mara, Luebke 2012, "Scalable ambient obscurance"](
        https://research.nvidia.com/publication/scalable-ambient-obscurance)

        ```bibtex
        @inproceedings{McGuire2012SAO,
          title = {Scalable Ambient Obscurance},
          author = {McGuire, Morgan and Mara, Michael and Luebke, David},
          booktitle = {High-Performance Graphics},
          year = {2012},
        }
        ```
    """
    check_choice("falloff", kind, FALLOFFS)
    distance, radius = jnp.broadcast_arrays(jnp.asarray(distance), jnp.asarray(radius))
    u = jnp.clip(safe_div(distance, radius), 0.0, 1.0)
    if kind == "constant":
        return jnp.where(u < 1.0, 1.0, 0.0).astype(u.dtype)
    if kind == "linear":
        return 1.0 - u
    return jnp.square(1.0 - u * u)


def soft_falloff(
    distance: Float[ArrayLike, "*s"],
    radius: Float[ArrayLike, "*#s"],
    kind: Falloff,
    softness: Float[ArrayLike, "*#s"],
) -> Float[Array, "*s"]:
    """`falloff` with the `constant` cut at `R` relaxed to `smooth_step(R - t)`.

    `linear` and `smooth` already reach 0 continuously at `R` and are returned
    as they are; `constant` becomes `sigmoid((R - t) / softness)`, which has a
    gradient in `R` and `t` and tends to the hard cut as `softness -> 0`.
    """
    if kind == "constant":
        return smooth_step(jnp.asarray(radius) - jnp.asarray(distance), softness)
    return falloff(distance, radius, kind)


def falloff_radial_quantile(
    u: Float[ArrayLike, "*s"], kind: Falloff
) -> Float[Array, "*s"]:
    """Sample distances (as a fraction of `R`) whose survival function is `W`.

    A point sample at distance `r` along a direction is inside the scene exactly
    when the ray in that direction hit a surface at some `t < r` (height-field
    scenes). Drawing `r` with `P(r > t) = W(t)` therefore makes the expected
    point-sample occlusion the `W`-weighted ray occlusion of the AV
    definition. `u` in `[0, 1)`; returns `r / R` in `[0, 1]`:

    - `"constant"`: `r = R` (all samples on the sphere);
    - `"linear"`: `r = u R` (uniform);
    - `"smooth"`: `r = R sqrt(1 - sqrt(1 - u))`.
    """
    check_choice("falloff", kind, FALLOFFS)
    u = jnp.asarray(u)
    if kind == "constant":
        return jnp.ones_like(u)
    if kind == "linear":
        return u
    return jnp.sqrt(jnp.clip(1.0 - jnp.sqrt(jnp.clip(1.0 - u, 0.0, 1.0)), 0.0, 1.0))


# -- normalisation, blur and output ---------------------------------------------


def visibility_from_sums(
    occlusion: Float[Array, "*s"], weight: Float[Array, "*s"]
) -> Float[Array, "*s"]:
    """`1 - occlusion / weight`, and 1 (unoccluded) where no sample was valid.

    The border policy of every AO effect: off-screen samples add nothing to
    either sum, so the surviving samples are renormalised; a pixel with no
    surviving sample has no evidence of occlusion.
    """
    return 1.0 - safe_div(occlusion, weight, fallback=0.0)


def bilateral_blur(
    av: Float[Array, "h w"],
    view_z: Float[Array, "h w"],
    sky: Bool[Array, "h w"],
    *,
    radius: int,
    passes: int,
    depth_sigma: Float[ArrayLike, ""],
) -> Float[Array, "h w"]:
    """Depth-aware (cross-bilateral) separable blur that removes the noise tile.

    Each pass filters rows then columns with `2 radius + 1` taps: uniform
    spatial weights with the two end taps at half weight (for `radius = 2` and
    a 4x4 noise tile, an exact average over one period in flat regions), times
    a depth weight `exp(-((z_tap - z) / (depth_sigma * z))^2 / 2)` so that
    averaging stops at depth edges. Sky taps and off-screen taps get weight 0
    (the rest renormalised), sky pixels keep their value. Taps are static
    slices of a zero-padded image (as `ssfx.shift`), the fastest stencil on
    XLA:CPU; padding once per axis keeps the compiled graph small.

    **Arguments:**

    - `av`: `(h, w)` values to blur.
    - `view_z`: `(h, w)` finite depths (`ViewGeometry.view_z`).
    - `sky`: `(h, w)` sky mask.
    - `radius`: taps each side (static); 0 disables the blur.
    - `passes`: number of row+column passes (static); 0 disables the blur.
    - `depth_sigma`: relative depth tolerance (fraction of `view_z`, > 0).

    **Returns:** the blurred `(h, w)` map.
    """
    if radius == 0 or passes == 0:
        return av
    h, w = av.shape
    r = radius
    surface = (~sky).astype(av.dtype)
    spatial = [0.5 if abs(o) == r else 1.0 for o in range(-r, r + 1)]

    def taps(x, axis):
        # Zero padding: a tap outside the image reads surface 0 (weight 0).
        pad = [(r, r), (0, 0)] if axis == 0 else [(0, 0), (r, r)]
        xp = jnp.pad(x, pad)
        n = h if axis == 0 else w
        return [jax.lax.slice_in_dim(xp, o, o + n, axis=axis) for o in range(2 * r + 1)]

    inv_sigma_z = 1.0 / (jnp.maximum(depth_sigma, 1e-12) * view_z)
    # Weights depend only on depth, so they are the same in every pass.
    weights = []
    for axis in (0, 1):
        per_tap = []
        for o, (k, z_t, s_t) in enumerate(
            zip(spatial, taps(view_z, axis), taps(surface, axis), strict=True)
        ):
            if o == r:
                per_tap.append(k * surface)
                continue
            d = (z_t - view_z) * inv_sigma_z
            per_tap.append(k * s_t * jnp.exp(-0.5 * d * d))
        total = sum(per_tap)
        keep = sky | (total <= 0)
        weights.append((per_tap, total, keep))
    for _ in range(passes):
        for axis in (0, 1):
            per_tap, total, keep = weights[axis]
            acc = sum(wt * v for wt, v in zip(per_tap, taps(av, axis), strict=True))
            av = jnp.where(keep, av, safe_div(acc, total))
    return av


def apply_power(
    av: Float[Array, "*s"], power: Float[ArrayLike, ""]
) -> Float[Array, "*s"]:
    """`AV ** power` for `AV` in `[0, 1]`, with finite gradients at `AV = 0`."""
    positive = av > 0
    safe = jnp.where(positive, av, 1.0)
    return jnp.where(positive, jnp.exp(power * jnp.log(safe)), 0.0)


def apply_intensity(
    av: Float[Array, "*s"], intensity: Float[ArrayLike, ""]
) -> Float[Array, "*s"]:
    """`1 - intensity * (1 - AV)`: scales the occlusion linearly."""
    return 1.0 - intensity * (1.0 - av)


def finish(av: Float[Array, "h w"], sky: Bool[Array, "h w"]) -> Float[Array, "h w"]:
    """The output convention: clip to `[0, 1]`, sky pixels exactly 1."""
    return jnp.where(sky, 1.0, jnp.clip(av, 0.0, 1.0))


__all__ = [
    "DEFAULT_SEED",
    "FALLOFFS",
    "NOISE_TILE",
    "Falloff",
    "Fetched",
    "ViewGeometry",
    "apply_intensity",
    "as_float",
    "apply_power",
    "bilateral_blur",
    "check_choice",
    "check_inputs",
    "check_int",
    "check_positive",
    "default_key",
    "falloff",
    "falloff_radial_quantile",
    "fetch_view_position",
    "finish",
    "radius_to_px",
    "resolve_key",
    "safe_div",
    "safe_sqrt",
    "smooth_step",
    "soft_falloff",
    "tangent_frame",
    "tiled_noise",
    "noise_tile",
    "view_geometry",
    "visibility_from_sums",
]
