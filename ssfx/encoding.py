"""G-buffer compression: quantised encodings of each channel and packed layouts.

A `GBuffer` holds 16 float32 channels per pixel (64 bytes). A real-time
renderer stores far less: a unit vector in two small integers, depth alone
(the position follows from the pixel's ray), 8-bit colours. This module gives
each of those encodings as a pair of pure, jittable `jax.numpy` functions (an
encoder to unsigned integer codes in `uint32` arrays, a decoder back to
float32), with its quantisation error stated as a formula or, for the
octahedral map, as measured; and `pack_gbuffer` / `unpack_gbuffer`, which
pack a whole G-buffer into a few `uint32` words per pixel with a
`GBufferLayout`.

- unit normals: the octahedral map, `bits` per component (2-16):
  `encode_octahedral`, `decode_octahedral`; error `OCTAHEDRAL_MAX_ERROR_DEG`
  (measured).
- depth `view_z`: `"linear"` fixed point in `[near, far]`, or reversed Z
  (`near / z`) in fixed point (`"reversed_fixed"`) or as a float
  (`"reversed_float"`), 8-32 bits: `encode_depth`, `decode_depth`; error
  `depth_error_bound`.
- position: not stored; `Camera.position_from_view_z` of the decoded depth
  (`unpack_gbuffer`); error: the depth error along the pixel's ray.
- albedo: the sRGB transfer curve (IEC 61966-2-1), `bits` per channel
  (default 8): `encode_srgb`, `decode_srgb`; error `srgb_error_bound`.
- roughness: linear fixed point in `[0, 1]` (default 8 bits):
  `encode_unorm`, `decode_unorm`; error `0.5 / (2**bits - 1)`.
- material id: the integer itself in `id_bits` bits: `encode_material_id`,
  `decode_material_id`; exact, or a `ValueError` when an id does not fit.
- coverage: not stored; sky is the depth code reserved for sky
  (`unpack_gbuffer`); exact (0 or 1).

Decoders are not differentiable (their inputs are integers); encode -> decode
round trips are jittable, which is what the bit-budget study
(`experiments/gbuffer_budget.py`, docs/gbuffer_encoding.md) runs.

Bad arguments raise at trace time: `ValueError` for a bit count out of range
(naming the argument and the range), `TypeError` for a code array that is not
integer, `ValueError` for a wrong shape; concrete codes larger than their bit
width and material ids that do not fit `id_bits` raise `ValueError` naming
the argument and the range (traced ids get an `eqx.error_if`).

??? cite

    [Cigolle, Donow, Evangelakos, Mara, McGuire, Meyer 2014, "A Survey of
    Efficient Representations for Independent Unit Vectors", JCGT 3(2)](https://jcgt.org/published/0003/02/01/)
    (the octahedral map, its snorm quantisation and the "precise" encoder that
    picks the best of the four neighbouring codes);
    IEC 61966-2-1:1999 (the sRGB transfer curve);
    [Reed 2015, "Depth Precision Visualized"](https://developer.nvidia.com/content/depth-precision-visualized)
    (reversed-Z stored as a float).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Integer, UInt32

from ._camera import Camera
from ._checks import check_floating, check_shape, check_type, is_concrete
from ._gbuffer import GBuffer, depth_is_sky
from ._safe import safe_normalize

# -- argument checks ----------------------------------------------------------------


def _check_bits(name: str, bits, lo: int, hi: int) -> int:
    if isinstance(bits, bool) or not isinstance(bits, int | np.integer):
        raise ValueError(f"`{name}` must be an integer in [{lo}, {hi}], got {bits!r}")
    if not lo <= bits <= hi:
        raise ValueError(f"`{name}` must be an integer in [{lo}, {hi}], got {bits}")
    return int(bits)


def _float_input(name: str, x, last: int | None = None) -> Array:
    x = jnp.asarray(x)
    check_floating(name, x)
    if last is not None and (x.ndim < 1 or x.shape[-1] != last):
        raise ValueError(f"`{name}` must have shape (..., {last}), got {x.shape}")
    return x.astype(jnp.float32)


def _code_input(name: str, code, bits: int, last: int | None = None) -> Array:
    """`code` as uint32, after checking that it is an integer array of codes of
    `bits` bits (the range is checked when the values are concrete)."""
    dtype = jnp.result_type(code)
    if not jnp.issubdtype(dtype, jnp.integer):
        raise TypeError(
            f"`{name}` must be an integer array of {bits}-bit codes (uint32), "
            f"got dtype {dtype}"
        )
    shape = tuple(np.shape(code))
    if last is not None and (not shape or shape[-1] != last):
        raise ValueError(f"`{name}` must have shape (..., {last}), got {shape}")
    if is_concrete(code):
        a = np.asarray(code)
        if a.size and (a.min() < 0 or int(a.max()) > 2**bits - 1):
            raise ValueError(
                f"`{name}` must hold {bits}-bit codes in [0, {2**bits - 1}], got "
                f"values in [{a.min()}, {a.max()}]"
            )
    return jnp.asarray(code).astype(jnp.uint32)


def _u32(value: int) -> Array:
    return jnp.asarray(value, jnp.uint32)


def _mask(bits: int) -> Array:
    return _u32(2**bits - 1)


def _to_uint(x: Float[Array, "*s"], top: int) -> UInt32[Array, "*s"]:
    """Round a float32 in `[0, top]` to the nearest integer, as uint32.

    float32 cannot hold every integer above 2**24: `top` as a float32 may
    round up to 2**32, which does not fit; the value is clipped to the largest
    float32 below 2**32 first, and the integer to `top`.
    """
    x = jnp.clip(jnp.round(x), 0.0, min(float(top), 4294967040.0))
    return jnp.minimum(x.astype(jnp.uint32), _u32(top))


# -- unit vectors: the octahedral map -------------------------------------------------

OCTAHEDRAL_MAX_ERROR_DEG: dict[tuple[int, bool], float] = {
    (8, False): 0.9462,
    (10, False): 0.2364,
    (12, False): 0.05893,
    (16, False): 0.003694,
    (8, True): 0.6359,
    (10, True): 0.1579,
    (12, True): 0.03944,
    (16, True): 0.002456,
}
"""Largest angle, in degrees, between a unit vector and its octahedral round
trip `decode_octahedral(encode_octahedral(n, bits=b, precise=p), bits=b)`,
keyed `(b, p)`; measured on 2**20 points of a Fibonacci sphere, the 6 axes
and 4096 points on each side of the fold (`python -m
experiments.gbuffer_budget --measure-octahedral`, float32 on an AMD EPYC
CPU). The mean errors are about a third of these (0.336, 0.0835, 0.0208,
0.00131 degrees for the plain encoder); each extra bit halves both. A dense
sample's maximum is a lower estimate of the supremum: `tests/test_encoding.py`
allows 1% over it.
"""


def _sign_not_zero(x: Array) -> Array:
    return jnp.where(x >= 0, 1.0, -1.0)


def _octahedral_square(n: Float[Array, "*s 3"]) -> Float[Array, "*s 2"]:
    """Cigolle et al. 2014, listing 1 (`float32x3_to_oct`): the point of the
    square `[-1, 1]^2` of a unit vector; the lower hemisphere is folded over
    the diagonals."""
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    l1 = jnp.abs(x) + jnp.abs(y) + jnp.abs(z)
    u, v = x / l1, y / l1
    fold = z < 0
    u_f = (1.0 - jnp.abs(v)) * _sign_not_zero(u)
    v_f = (1.0 - jnp.abs(u)) * _sign_not_zero(v)
    return jnp.stack([jnp.where(fold, u_f, u), jnp.where(fold, v_f, v)], axis=-1)


def _octahedral_vector(uv: Float[Array, "*s 2"]) -> Float[Array, "*s 3"]:
    """Cigolle et al. 2014, listing 2 (`oct_to_float32x3`): the unit vector of
    a point of the square."""
    u, v = uv[..., 0], uv[..., 1]
    z = 1.0 - jnp.abs(u) - jnp.abs(v)
    fold = z < 0
    x = jnp.where(fold, (1.0 - jnp.abs(v)) * _sign_not_zero(u), u)
    y = jnp.where(fold, (1.0 - jnp.abs(u)) * _sign_not_zero(v), v)
    return safe_normalize(jnp.stack([x, y, z], axis=-1))


def encode_octahedral(
    normal: Float[ArrayLike, "*s 3"], *, bits: int = 16, precise: bool = False
) -> UInt32[Array, "*s 2"]:
    """Encode unit vectors as two `bits`-bit integers (the octahedral map).

    The vector is projected onto the octahedron `|x| + |y| + |z| = 1`, whose
    lower half is folded over the upper one, giving a point `(u, v)` of the
    square `[-1, 1]^2`; each coordinate is stored as a signed-normalised
    integer `q = round(u * S)`, `S = 2**(bits - 1) - 1`, offset to
    `code = q + S` in `[0, 2 S]` (`2**bits - 1` levels centred on 0, so that
    0 and +-1 are exact: the six axes round-trip exactly; the code
    `2**bits - 1` is never produced). The map is continuous across the fold
    (the equator `z = 0`) and across the square's edges, so neighbouring
    vectors get neighbouring codes on either side.

    **Arguments:**

    - `normal`: `(..., 3)` unit vectors (any space). They are normalised
      first; a zero or non-finite vector encodes as `+z`.
    - `bits`: bits per component, 2 to 16 (a vector takes `2 * bits` bits).
    - `precise`: pick, of the four codes around `(u, v)`, the one whose
      decoded vector is closest to `normal` (Cigolle et al.'s `octPEncode`)
      instead of rounding each coordinate: a smaller maximum error for four
      decodes per vector.

    **Returns:** `(..., 2)` uint32 codes in `[0, 2**bits - 2]`. The largest
    angular error of a round trip is `OCTAHEDRAL_MAX_ERROR_DEG[(bits,
    precise)]` (measured): 0.95 degrees at 8 bits, 0.24 at 10, 0.059 at 12,
    0.0037 at 16 (precise: 0.64, 0.16, 0.039, 0.0025).
    """
    bits = _check_bits("bits", bits, 2, 16)
    if not isinstance(precise, bool):
        raise TypeError(f"`precise` must be a bool, got {precise!r}")
    n = _float_input("normal", normal, 3)
    n = safe_normalize(n)
    zero = jnp.all(n == 0, axis=-1, keepdims=True)
    n = jnp.where(zero, jnp.array([0.0, 0.0, 1.0], jnp.float32), n)
    scale = float(2 ** (bits - 1) - 1)
    uv = jnp.clip(_octahedral_square(n), -1.0, 1.0) * scale
    if not precise:
        q = jnp.round(uv)
    else:
        base = jnp.floor(uv)
        offsets = jnp.array([[0, 0], [1, 0], [0, 1], [1, 1]], jnp.float32)
        cand = jnp.clip(base[..., None, :] + offsets, -scale, scale)  # (..., 4, 2)
        dec = _octahedral_vector(cand / scale)
        # the closest by squared distance, not the largest dot product: at 16
        # bits `1 - dot ~ 1e-9` is below float32's resolution near 1
        dist = jnp.sum(jnp.square(dec - n[..., None, :]), axis=-1)
        best = jnp.argmin(dist, axis=-1)
        q = jnp.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return (q + scale).astype(jnp.uint32)


def decode_octahedral(
    code: Integer[ArrayLike, "*s 2"], *, bits: int = 16
) -> Float[Array, "*s 3"]:
    """Decode `encode_octahedral` codes to unit vectors.

    **Arguments:**

    - `code`: `(..., 2)` integer codes of `bits` bits.
    - `bits`: bits per component, as encoded (2 to 16).

    **Returns:** `(..., 3)` float32 unit vectors.
    """
    bits = _check_bits("bits", bits, 2, 16)
    code = _code_input("code", code, bits, 2)
    scale = float(2 ** (bits - 1) - 1)
    uv = jnp.clip((code.astype(jnp.float32) - scale) / scale, -1.0, 1.0)
    return _octahedral_vector(uv)


# -- depth ----------------------------------------------------------------------------

DEPTH_MODES = ("linear", "reversed_fixed", "reversed_float")
"""The depth encodings of `encode_depth`."""

#: float32 rounding in the encoders' arithmetic, relative to `z` (4 ulp; the
#: 32-bit fixed-point modes are limited by it, not by their step).
_F32_REL = 2.0**-21


def _check_mode(mode: str) -> str:
    if mode not in DEPTH_MODES:
        raise ValueError(f"`mode` must be one of {DEPTH_MODES}, got {mode!r}")
    return mode


def _reversed_float_shift(bits: int) -> int:
    """Low bits of the float32 pattern of `near / z` a `bits`-bit code drops.

    `d = near / z` lies in `(0, 1]`, so its float32 pattern is at most
    `0x3F800000 < 2**30` (sign 0, biased exponent at most 127): 30 bits hold
    it exactly. A code of `bits` bits keeps the top `bits` of those 30: 7 of
    exponent and `m = bits - 7` of mantissa (all 23 at 30 bits and more).
    """
    return max(30 - bits, 0)


def encode_depth(
    view_z: Float[ArrayLike, "*s"],
    camera: Camera,
    *,
    mode: str = "reversed_float",
    bits: int = 32,
) -> UInt32[Array, "*s"]:
    """Encode view-space depths as `bits`-bit integers.

    Three encodings, each with one code reserved for sky (a depth that is not
    finite, not positive or outside `[near, far]`, `ssfx.GBuffer.sky_for`'s
    test), so that `+inf` round-trips to `+inf`:

    - `"linear"`: fixed point in `[near, far]`,
      `code = round((z - near) / (far - near) * (2**bits - 2))`; sky is
      `2**bits - 1`. A constant absolute step `(far - near) / (2**bits - 2)`.
    - `"reversed_fixed"`: reversed Z with an infinite far plane, `d = near / z`
      in `(0, 1]`, stored in fixed point, `code = round(d * (2**bits - 1))`
      (at least 1); sky is 0 (`d = 0`, `z = inf`). Depths beyond
      `near * (2**bits - 1)` clamp to it.
    - `"reversed_float"`: the same `d = near / z` stored as a float (how GPUs
      store reversed Z): its float32 bit pattern (below `2**30`, see
      `depth_error_bound`) rounded to its top `bits` of 30 bits, i.e. a float
      with `m = min(bits - 7, 23)` mantissa bits; sky is 0. At 30 bits and
      more it is float32 `near / z` exactly.

    **Arguments:**

    - `view_z`: view-space depths (world units), any shape; `+inf` for sky.
    - `camera`: the camera whose `near` and `far` the encodings use.
    - `mode`: one of `DEPTH_MODES`.
    - `bits`: 8 to 32.

    **Returns:** uint32 codes of `view_z`'s shape. `decode_depth` inverts it
    with the error `depth_error_bound` states.
    """
    _check_mode(mode)
    bits = _check_bits("bits", bits, 8, 32)
    check_type("camera", camera, Camera)
    z = _float_input("view_z", view_z)
    sky = depth_is_sky(z, camera)
    near, far = camera.near, camera.far
    z = jnp.where(sky, near, z)
    if mode == "linear":
        top = 2**bits - 2
        t = (z - near) / (far - near)
        code = _to_uint(t * float(top), top)
        return jnp.where(sky, _u32(2**bits - 1), code)
    d = near / z
    if mode == "reversed_fixed":
        top = 2**bits - 1
        code = jnp.maximum(_to_uint(d * float(top), top), _u32(1))
    else:
        pattern = jax.lax.bitcast_convert_type(d, jnp.uint32)
        shift = _reversed_float_shift(bits)
        if shift:  # round to nearest: float patterns are monotone in the value
            pattern = jnp.right_shift(pattern + _u32(2 ** (shift - 1)), _u32(shift))
        code = jnp.maximum(pattern, _u32(1))
    return jnp.where(sky, _u32(0), code)


def decode_depth(
    code: Integer[ArrayLike, "*s"],
    camera: Camera,
    *,
    mode: str = "reversed_float",
    bits: int = 32,
) -> Float[Array, "*s"]:
    """Decode `encode_depth` codes to view-space depths (`+inf` for sky).

    **Arguments:**

    - `code`: integer codes of `bits` bits, as `encode_depth` made them.
    - `camera`: the camera the codes were made with (its `near` and `far`).
    - `mode`, `bits`: as encoded.

    **Returns:** float32 `view_z` of `code`'s shape, world units; `+inf` at the
    sky code.
    """
    _check_mode(mode)
    bits = _check_bits("bits", bits, 8, 32)
    check_type("camera", camera, Camera)
    code = _code_input("code", code, bits)
    near, far = camera.near, camera.far
    if mode == "linear":
        top = 2**bits - 2
        z = near + code.astype(jnp.float32) / float(top) * (far - near)
        return jnp.where(code == _u32(2**bits - 1), jnp.inf, z)
    if mode == "reversed_fixed":
        d = code.astype(jnp.float32) / float(2**bits - 1)
    else:
        shift = _reversed_float_shift(bits)
        pattern = jnp.left_shift(code, _u32(shift)) if shift else code
        d = jax.lax.bitcast_convert_type(pattern, jnp.float32)
    sky = code == _u32(0)
    return jnp.where(sky, jnp.inf, near / jnp.where(sky, 1.0, d))


def depth_error_bound(
    view_z: Float[ArrayLike, "*s"],
    camera: Camera,
    *,
    mode: str = "reversed_float",
    bits: int = 32,
) -> Float[Array, "*s"]:
    """The largest `|decode_depth(encode_depth(z)) - z|` at each depth `z`.

    With `eps = 2**-21` (float32 rounding of the arithmetic, 4 ulp of `z`):

    - `"linear"`: `(far - near) / (2 (2**bits - 2)) + eps z`: a constant
      absolute error, half a step; relative error `~ step / (2 z)`, largest
      near the camera.
    - `"reversed_fixed"`: with `h = 1 / (2 (2**bits - 1))` the half step of
      `d = near / z`, `z * h z / (near - h z) + eps z`: a relative error
      `~ z / (2 near (2**bits - 1))` that grows linearly with `z` (valid for
      `z < near / h`; farther depths clamp).
    - `"reversed_float"`: with `m = min(bits - 7, 23)` mantissa bits and
      `r = 2**-(m + 1)`, `z * r / (1 - r) + eps z`: a constant relative error,
      `2**-(bits - 6)` to first order (1e-3 at 16 bits, 3.8e-6 at 24, float32
      rounding at 30 and more).

    **Arguments:** as `encode_depth`.

    **Returns:** float32 absolute bounds (world units) of `view_z`'s shape; 0 at
    sky (it round-trips exactly).
    """
    _check_mode(mode)
    bits = _check_bits("bits", bits, 8, 32)
    check_type("camera", camera, Camera)
    z = _float_input("view_z", view_z)
    sky = depth_is_sky(z, camera)
    z = jnp.where(sky, camera.near, z)
    near, far = camera.near, camera.far
    if mode == "linear":
        bound = (far - near) / (2.0 * (2.0**bits - 2.0)) + jnp.zeros_like(z)
    elif mode == "reversed_fixed":
        h = 0.5 / (2.0**bits - 1.0)
        bound = jnp.where(
            h * z < near, z * h * z / jnp.maximum(near - h * z, 1e-30), jnp.inf
        )
    else:
        r = 2.0 ** -(min(bits - 7, 23) + 1)
        bound = z * r / (1.0 - r)
    return jnp.where(sky, 0.0, bound + _F32_REL * z)


# -- colour and scalars ----------------------------------------------------------------


def srgb_from_linear(linear: Float[ArrayLike, "*s"]) -> Float[Array, "*s"]:
    """The sRGB transfer curve (IEC 61966-2-1), linear `[0, 1]` to encoded.

    `12.92 x` for `x <= 0.0031308`, else `1.055 x**(1/2.4) - 0.055`; inputs
    are clipped to `[0, 1]`.
    """
    x = jnp.clip(jnp.asarray(linear, jnp.float32), 0.0, 1.0)
    high = x > 0.0031308
    # exp(p log x) instead of x**p (several times faster on XLA:CPU)
    powered = 1.055 * jnp.exp(jnp.log(jnp.where(high, x, 1.0)) / 2.4) - 0.055
    return jnp.where(high, powered, 12.92 * x)


def linear_from_srgb(encoded: Float[ArrayLike, "*s"]) -> Float[Array, "*s"]:
    """The inverse sRGB transfer curve (IEC 61966-2-1), encoded `[0, 1]` to linear.

    `c / 12.92` for `c <= 0.04045`, else `((c + 0.055) / 1.055)**2.4`.
    """
    c = jnp.clip(jnp.asarray(encoded, jnp.float32), 0.0, 1.0)
    high = c > 0.04045
    powered = jnp.exp(2.4 * jnp.log(jnp.where(high, (c + 0.055) / 1.055, 1.0)))
    return jnp.where(high, powered, c / 12.92)


def encode_srgb(
    albedo: Float[ArrayLike, "*s"], *, bits: int = 8
) -> UInt32[Array, "*s"]:
    """Encode linear values in `[0, 1]` (albedo) as `bits`-bit sRGB codes.

    `code = round(srgb_from_linear(x) * (2**bits - 1))`, per value (a colour
    takes `3 * bits` bits). Values outside `[0, 1]` are clipped (Mitsuba's
    albedo of a rough conductor can exceed 1); NaN encodes as 0.

    **Arguments:**

    - `albedo`: linear values, any shape (`(h, w, 3)` for an albedo image).
    - `bits`: 1 to 16 (8 is the usual `R8G8B8_SRGB`).

    **Returns:** uint32 codes of `albedo`'s shape; `decode_srgb` inverts them
    with the error `srgb_error_bound`.
    """
    bits = _check_bits("bits", bits, 1, 16)
    x = _float_input("albedo", albedo)
    x = jnp.where(jnp.isnan(x), 0.0, x)
    top = 2**bits - 1
    return _to_uint(srgb_from_linear(x) * float(top), top)


def decode_srgb(code: Integer[ArrayLike, "*s"], *, bits: int = 8) -> Float[Array, "*s"]:
    """Decode `encode_srgb` codes to linear values in `[0, 1]`.

    **Arguments:**

    - `code`: integer codes of `bits` bits.
    - `bits`: as encoded (1 to 16).

    **Returns:** float32 linear values of `code`'s shape.
    """
    bits = _check_bits("bits", bits, 1, 16)
    code = _code_input("code", code, bits)
    return linear_from_srgb(code.astype(jnp.float32) / float(2**bits - 1))


def srgb_error_bound(
    albedo: Float[ArrayLike, "*s"], *, bits: int = 8
) -> Float[Array, "*s"]:
    """The largest `|decode_srgb(encode_srgb(x)) - x|` at each value `x` in `[0, 1]`.

    Half a code step in sRGB, `h = 0.5 / (2**bits - 1)`, becomes in linear
    terms at most `h * L'(min(srgb_from_linear(x) + h, 1))`, where `L'` is the
    slope of `linear_from_srgb` (increasing in `c`: `1 / 12.92` on the linear
    segment, `2.4 / 1.055 ((c + 0.055) / 1.055)**1.4` above it); plus float32
    rounding (`2**-21`). At 8 bits: 1.5e-4 for dark values, 4.5e-3 at 1.
    Values outside `[0, 1]` are clipped first, so their error is that of the
    clipped value plus the clipping.
    """
    bits = _check_bits("bits", bits, 1, 16)
    x = jnp.clip(_float_input("albedo", albedo), 0.0, 1.0)
    h = 0.5 / (2**bits - 1)
    c = jnp.minimum(srgb_from_linear(x) + h, 1.0)
    slope_high = 2.4 / 1.055 * jnp.exp(1.4 * jnp.log((c + 0.055) / 1.055))
    slope = jnp.where(c > 0.04045, slope_high, 1.0 / 12.92)
    return h * slope + 2.0**-21


def encode_unorm(
    value: Float[ArrayLike, "*s"], *, bits: int = 8
) -> UInt32[Array, "*s"]:
    """Encode values in `[0, 1]` as `bits`-bit linear fixed point (roughness).

    `code = round(x * (2**bits - 1))`; the round trip's error is at most half
    a step, `0.5 / (2**bits - 1)` (0.00196 at 8 bits), for `x` in `[0, 1]`.
    Values outside `[0, 1]` are clipped; NaN encodes as 1 (for roughness: fully
    rough, how every effect reads a non-finite roughness).

    **Arguments:**

    - `value`: values, any shape.
    - `bits`: 1 to 32.

    **Returns:** uint32 codes of `value`'s shape.
    """
    bits = _check_bits("bits", bits, 1, 32)
    x = _float_input("value", value)
    x = jnp.clip(jnp.where(jnp.isnan(x), 1.0, x), 0.0, 1.0)
    top = 2**bits - 1
    return _to_uint(x * float(top), top)


def decode_unorm(
    code: Integer[ArrayLike, "*s"], *, bits: int = 8
) -> Float[Array, "*s"]:
    """Decode `encode_unorm` codes: `code / (2**bits - 1)`, float32 in `[0, 1]`.

    **Arguments:**

    - `code`: integer codes of `bits` bits.
    - `bits`: as encoded (1 to 32).
    """
    bits = _check_bits("bits", bits, 1, 32)
    code = _code_input("code", code, bits)
    return code.astype(jnp.float32) / float(2**bits - 1)


def encode_material_id(
    material_id: Integer[ArrayLike, "*s"], *, id_bits: int
) -> UInt32[Array, "*s"]:
    """Store material ids as `id_bits`-bit codes (the id itself: exact).

    **Arguments:**

    - `material_id`: integer ids (0 at sky, 1, 2, ... for surfaces).
    - `id_bits`: bits per id, 1 to 31; ids must lie in `[0, 2**id_bits - 1]`.

    **Returns:** uint32 codes of `material_id`'s shape.

    **Raises:** `TypeError` for a non-integer array; `ValueError` naming
    `material_id`, the range and `id_bits` when an id does not fit (checked now
    for concrete ids; traced ids get an `eqx.error_if`, an error when the
    computation runs).
    """
    id_bits = _check_bits("id_bits", id_bits, 1, 31)
    dtype = jnp.result_type(material_id)
    if not jnp.issubdtype(dtype, jnp.integer):
        raise TypeError(f"`material_id` must be an integer array, got dtype {dtype}")
    top = 2**id_bits - 1
    what = f"ids in [0, {top}] (`id_bits`={id_bits})"
    if is_concrete(material_id):
        a = np.asarray(material_id)
        if a.size and (a.min() < 0 or int(a.max()) > top):
            raise ValueError(
                f"`material_id` must hold {what}, got values in "
                f"[{a.min()}, {a.max()}]: raise `id_bits` or renumber the ids"
            )
        ids = jnp.asarray(a.astype(np.int64)).astype(jnp.int32)
    else:
        ids = jnp.asarray(material_id).astype(jnp.int32)
        ids = eqx.error_if(
            ids, (ids < 0) | (ids > top), f"`material_id` must hold {what}"
        )
    return ids.astype(jnp.uint32)


def decode_material_id(
    code: Integer[ArrayLike, "*s"], *, id_bits: int
) -> Integer[Array, "*s"]:
    """Decode `encode_material_id` codes to int32 ids.

    **Arguments:**

    - `code`: integer codes of `id_bits` bits.
    - `id_bits`: as encoded (1 to 31).
    """
    id_bits = _check_bits("id_bits", id_bits, 1, 31)
    return _code_input("code", code, id_bits).astype(jnp.int32)


# -- whole G-buffers -------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Slot:
    """Where a layout keeps one field: `word`, bits `offset .. offset + bits - 1`.

    A field of several components (`normal`: 2, `albedo`: 3) keeps them
    side by side, component `i` at `offset + i * bits // components`.
    """

    field: str
    word: int
    offset: int
    bits: int
    components: int


@dataclasses.dataclass(frozen=True)
class GBufferLayout:
    """How `pack_gbuffer` stores a G-buffer in `uint32` words per pixel.

    The fields, in this order, are placed first-fit into 32-bit words (each in
    the first word with room; a field never straddles two words): `view_z`
    (`depth_bits`), `material_id` (`id_bits`), `normal` (2 x `normal_bits`),
    `albedo` (3 x `albedo_bits`, R lowest), `roughness` (`roughness_bits`),
    `geo_normal` (2 x `geo_normal_bits`, or nothing). `slots` lists the result
    and `table()` prints it. Not stored: the position (rebuilt from the depth
    with `Camera.position_from_view_z`) and the coverage (the depth's sky code).

    **Arguments:**

    - `name`: a label.
    - `depth_mode`, `depth_bits`: the `encode_depth` encoding of `view_z`.
    - `normal_bits`: octahedral bits per component of the shading normal (2-16).
    - `geo_normal_bits`: the same for the geometric normal, 2-16, or 0 to store
      none and decode the geometric normal as the shading normal.
    - `albedo_bits`: sRGB bits per channel (1-10).
    - `roughness_bits`: linear bits of the roughness (1-32).
    - `id_bits`: bits of the material id (1-31).
    - `precise_normals`: encode normals with `encode_octahedral(...,
      precise=True)`.
    """

    name: str
    depth_mode: str = "reversed_float"
    depth_bits: int = 32
    normal_bits: int = 16
    geo_normal_bits: int = 12
    albedo_bits: int = 8
    roughness_bits: int = 8
    id_bits: int = 8
    precise_normals: bool = False

    def __post_init__(self):
        _check_mode(self.depth_mode)
        _check_bits("depth_bits", self.depth_bits, 8, 32)
        _check_bits("normal_bits", self.normal_bits, 2, 16)
        if self.geo_normal_bits != 0:
            _check_bits("geo_normal_bits", self.geo_normal_bits, 2, 16)
        _check_bits("albedo_bits", self.albedo_bits, 1, 10)
        _check_bits("roughness_bits", self.roughness_bits, 1, 32)
        _check_bits("id_bits", self.id_bits, 1, 31)
        if not isinstance(self.precise_normals, bool):
            raise TypeError(
                f"`precise_normals` must be a bool, got {self.precise_normals!r}"
            )

    @property
    def slots(self) -> tuple[Slot, ...]:
        """Every stored field with its word and bits, first-fit in field order."""
        fields = [
            ("view_z", self.depth_bits, 1),
            ("material_id", self.id_bits, 1),
            ("normal", 2 * self.normal_bits, 2),
            ("albedo", 3 * self.albedo_bits, 3),
            ("roughness", self.roughness_bits, 1),
        ]
        if self.geo_normal_bits:
            fields.append(("geo_normal", 2 * self.geo_normal_bits, 2))
        used: list[int] = []
        out = []
        for name, bits, components in fields:
            word = next((i for i, u in enumerate(used) if u + bits <= 32), None)
            if word is None:
                used.append(0)
                word = len(used) - 1
            out.append(Slot(name, word, used[word], bits, components))
            used[word] += bits
        return tuple(out)

    @property
    def words(self) -> int:
        """uint32 words per pixel."""
        return 1 + max(s.word for s in self.slots)

    @property
    def bytes_per_pixel(self) -> int:
        """`4 * words` (the float32 G-buffer takes 64)."""
        return 4 * self.words

    def table(self) -> str:
        """The layout as a Markdown table: word, bits, field, encoding."""
        enc = {
            "view_z": f"`{self.depth_mode}` depth, {self.depth_bits} bits",
            "material_id": f"id, {self.id_bits} bits",
            "normal": f"octahedral, 2 x {self.normal_bits} bits (u low, v high)",
            "albedo": f"sRGB, 3 x {self.albedo_bits} bits (R low, B high)",
            "roughness": f"linear, {self.roughness_bits} bits",
            "geo_normal": f"octahedral, 2 x {self.geo_normal_bits} bits",
        }
        lines = ["| word | bits | field | encoding |", "|---|---|---|---|"]
        for s in sorted(self.slots, key=lambda s: (s.word, s.offset)):
            lines.append(
                f"| {s.word} | {s.offset}-{s.offset + s.bits - 1} | `{s.field}` "
                f"| {enc[s.field]} |"
            )
        return "\n".join(lines)


LAYOUTS: dict[str, GBufferLayout] = {
    "full": GBufferLayout("full"),
    "compact": GBufferLayout("compact", depth_bits=24, geo_normal_bits=0),
}
"""The two layouts `pack_gbuffer` knows by name.

`"full"` (4 words, 16 bytes per pixel): word 0 reversed-Z float32 depth
(`near / z`, 32 bits; sky 0); word 1 material id (bits 0-7) and sRGB albedo
(8-31); word 2 the shading normal, octahedral 2 x 16 bits; word 3 roughness
(0-7) and the geometric normal, octahedral 2 x 12 bits (8-31).

`"compact"` (3 words, 12 bytes): word 0 reversed-Z float depth at 24 bits
(0-23) and material id (24-31); word 1 the shading normal, 2 x 16 bits;
word 2 sRGB albedo (0-23) and roughness (24-31); the geometric normal is
not stored (decoded as the shading normal).
"""


def _layout(layout) -> GBufferLayout:
    if isinstance(layout, GBufferLayout):
        return layout
    if isinstance(layout, str) and layout in LAYOUTS:
        return LAYOUTS[layout]
    raise ValueError(
        f"`layout` must be a GBufferLayout or one of {tuple(LAYOUTS)}, got {layout!r}"
    )


def _pack_components(codes: Array, slot: Slot) -> Array:
    """`(..., c)` codes of `bits // c` bits each to one uint32 field."""
    per = slot.bits // slot.components
    field = _u32(0)
    for i in range(slot.components):
        field = jnp.bitwise_or(field, jnp.left_shift(codes[..., i], _u32(i * per)))
    return field


def _unpack_components(field: Array, slot: Slot) -> Array:
    per = slot.bits // slot.components
    return jnp.stack(
        [
            jnp.bitwise_and(jnp.right_shift(field, _u32(i * per)), _mask(per))
            for i in range(slot.components)
        ],
        axis=-1,
    )


def pack_gbuffer(
    gbuffer: GBuffer, camera: Camera, *, layout: str | GBufferLayout = "full"
) -> UInt32[Array, "h w k"]:
    """Pack a G-buffer into `layout.words` uint32 words per pixel.

    Each field is encoded as its `GBufferLayout` says (see `LAYOUTS` for the
    bit positions of `"full"` and `"compact"`) and OR-ed into its word at its
    offset. Sky (`gbuffer.sky_for(camera)`) is the depth's sky code; at sky
    pixels the normals are stored as `+z` and the id as 0. A zero or non-finite
    normal of a covered pixel (no information, which the effects read as facing
    the camera) is stored as `-camera.forward`, facing the camera.

    **Arguments:**

    - `gbuffer`: the G-buffer.
    - `camera`: its camera (the depth encodings use `near` and `far`).
    - `layout`: `"full"`, `"compact"` or a `GBufferLayout`.

    **Returns:** `(h, w, layout.words)` uint32 words. `unpack_gbuffer` decodes
    them.

    **Raises:** `ValueError` naming `material_id` when an id does not fit the
    layout's `id_bits`.
    """
    layout = _layout(layout)
    check_type("gbuffer", gbuffer, GBuffer)
    check_type("camera", camera, Camera)
    check_shape("gbuffer", gbuffer.view_z, camera.shape, "the camera's size")
    sky = gbuffer.sky_for(camera)
    view_z = jnp.where(sky, jnp.inf, gbuffer.view_z)

    def normal_codes(n, bits):
        n = safe_normalize(n)
        missing = jnp.all(n == 0, axis=-1, keepdims=True) & ~sky[..., None]
        n = jnp.where(missing, -camera.forward, n)
        return encode_octahedral(n, bits=bits, precise=layout.precise_normals)

    codes = {
        "view_z": encode_depth(
            view_z, camera, mode=layout.depth_mode, bits=layout.depth_bits
        )[..., None],
        "material_id": encode_material_id(
            jnp.where(sky, 0, gbuffer.material_id), id_bits=layout.id_bits
        )[..., None],
        "normal": normal_codes(gbuffer.normal, layout.normal_bits),
        "albedo": encode_srgb(gbuffer.albedo, bits=layout.albedo_bits),
        "roughness": encode_unorm(gbuffer.roughness, bits=layout.roughness_bits)[
            ..., None
        ],
    }
    if layout.geo_normal_bits:
        codes["geo_normal"] = normal_codes(gbuffer.geo_normal, layout.geo_normal_bits)
    words = [jnp.zeros(camera.shape, jnp.uint32) for _ in range(layout.words)]
    for slot in layout.slots:
        field = _pack_components(codes[slot.field], slot)
        words[slot.word] = jnp.bitwise_or(
            words[slot.word], jnp.left_shift(field, _u32(slot.offset))
        )
    return jnp.stack(words, axis=-1)


def unpack_gbuffer(
    words: Integer[ArrayLike, "h w k"],
    camera: Camera,
    *,
    layout: str | GBufferLayout = "full",
) -> GBuffer:
    """Decode `pack_gbuffer` words to a `GBuffer`.

    The depth is decoded (`+inf` at the sky code), the coverage is 1 where it
    is not sky, the positions are `camera.position_from_view_z` of the depth
    (the pixel centres' rays), the normals are decoded (zero at sky, as the
    geometric normal is the shading normal when the layout stores none), the
    albedo and roughness decoded, the id 0 at sky.

    **Arguments:**

    - `words`: `(h, w, layout.words)` uint32 words of `pack_gbuffer`.
    - `camera`: the camera they were packed with.
    - `layout`: the layout they were packed with.

    **Returns:** the `GBuffer` (float32; `material_id` int32). Per field, its
    difference from the packed one is the encoding's error (the module
    docstring); a pixel's position differs by its depth error along the pixel
    ray, and by the distance of the packed position from that ray.
    """
    layout = _layout(layout)
    check_type("camera", camera, Camera)
    dtype = jnp.result_type(words)
    if not jnp.issubdtype(dtype, jnp.integer):
        raise TypeError(f"`words` must be a uint32 array, got dtype {dtype}")
    check_shape(
        "words",
        words,
        (*camera.shape, layout.words),
        f"the camera's (height, width) and the {layout.words} words of "
        f"layout {layout.name!r}",
    )
    words = jnp.asarray(words).astype(jnp.uint32)
    fields = {}
    for slot in layout.slots:
        raw = jnp.right_shift(words[..., slot.word], _u32(slot.offset))
        if slot.bits < 32:
            raw = jnp.bitwise_and(raw, _mask(slot.bits))
        fields[slot.field] = _unpack_components(raw, slot)
    view_z = decode_depth(
        fields["view_z"][..., 0], camera, mode=layout.depth_mode, bits=layout.depth_bits
    )
    covered = jnp.isfinite(view_z)
    cov3 = covered[..., None]
    position = camera.position_from_view_z(jnp.where(covered, view_z, 1.0))
    normal = decode_octahedral(fields["normal"], bits=layout.normal_bits)
    if layout.geo_normal_bits:
        geo = decode_octahedral(fields["geo_normal"], bits=layout.geo_normal_bits)
    else:
        geo = normal
    return GBuffer(
        view_z=view_z,
        position=jnp.where(cov3, position, 0.0),
        normal=jnp.where(cov3, normal, 0.0),
        geo_normal=jnp.where(cov3, geo, 0.0),
        albedo=decode_srgb(fields["albedo"], bits=layout.albedo_bits),
        roughness=decode_unorm(fields["roughness"][..., 0], bits=layout.roughness_bits),
        material_id=jnp.where(
            covered,
            decode_material_id(fields["material_id"][..., 0], id_bits=layout.id_bits),
            0,
        ),
        coverage=covered.astype(jnp.float32),
    )


def angle_deg(
    a: Float[ArrayLike, "*s 3"], b: Float[ArrayLike, "*s 3"]
) -> Float[Array, "*s"]:
    """The angle between vectors, in degrees (float32; `atan2` of the cross and
    dot products, accurate for small angles)."""
    a = jnp.asarray(a, jnp.float32)
    b = jnp.asarray(b, jnp.float32)
    cross = jnp.linalg.norm(jnp.cross(a, b), axis=-1)
    return jnp.degrees(jnp.arctan2(cross, jnp.sum(a * b, axis=-1)))


__all__ = [
    "DEPTH_MODES",
    "LAYOUTS",
    "OCTAHEDRAL_MAX_ERROR_DEG",
    "GBufferLayout",
    "Slot",
    "angle_deg",
    "decode_depth",
    "decode_material_id",
    "decode_octahedral",
    "decode_srgb",
    "decode_unorm",
    "depth_error_bound",
    "encode_depth",
    "encode_material_id",
    "encode_octahedral",
    "encode_srgb",
    "encode_unorm",
    "linear_from_srgb",
    "pack_gbuffer",
    "srgb_error_bound",
    "srgb_from_linear",
    "unpack_gbuffer",
]
