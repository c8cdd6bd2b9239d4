"""The BRDFs of the lighting pass, with Mitsuba 3's conventions.

Three models, each the `eval` of the Mitsuba plugin of the same name (the
value returned includes the cosine of the light direction, as Mitsuba's
`BSDF::eval` does):

- `diffuse`: `rho / pi * cos_l`.
- `roughconductor` (GGX): `F_c(v.h) * D(h) * G1(v) G1(l) / (4 cos_v) *
  specular_reflectance`, with `F_c` the unpolarised Fresnel reflectance of a
  conductor of complex index `eta + i k`.
- `roughplastic` (GGX): the specular layer `F_d(v.h) * D G / (4 cos_v) *
  specular_reflectance` with `F_d` the dielectric Fresnel of `eta`, plus the
  diffuse base `rho / (1 - Fdr_int) / (pi eta^2) * T(cos_v) T(cos_l) * cos_l`
  (`rho * Fdr_int` in the denominator when `nonlinear`), where `T(mu)` is the
  rough interface's transmittance for incidence cosine `mu` and `Fdr_int` its
  internal diffuse reflectance: both integrals over the visible normals of the
  GGX distribution, tabulated per material (`rough_transmittance`).

`D` is the isotropic GGX (Trowbridge-Reitz) distribution of roughness `alpha`
(Mitsuba's `alpha`, the G-buffer's `roughness`) and `G1` Smith's separable
masking term. Directions are unit vectors in one space (world space here),
as component tuples; `v` points to the camera, `l` to the light, and both
must lie above the shading normal for a non-zero value (one-sided BSDFs).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._safe import safe_div, safe_sqrt
from .._screen import Vec3, dot, unit

#: Entries of a roughplastic material's transmittance table, on `mu =
#: linspace(0, 1, TRANSMITTANCE_RES)` (Mitsuba's `MI_ROUGH_TRANSMITTANCE_RES`).
TRANSMITTANCE_RES = 64

#: Smallest GGX alpha evaluated (a smooth surface has no finite BRDF; the
#: G-buffer writes 0 for mirrors, which the lighting pass skips).
MIN_ALPHA = 1e-4


def ggx_d(cos_h: ArrayLike, alpha: ArrayLike) -> Array:
    """The isotropic GGX distribution `D(h)` of `cos_h = n.h`; 0 for `cos_h <= 0`.

    `1 / (pi a^2 (sin^2/a^2 + cos^2)^2)`, Mitsuba's form.
    """
    a2 = alpha * alpha
    c2 = cos_h * cos_h
    s2 = jnp.maximum(1.0 - c2, 0.0)
    den = np.pi * a2 * jnp.square(s2 / a2 + c2)
    return jnp.where(cos_h > 0, safe_div(1.0, den), 0.0)


def smith_g1(cos_v: ArrayLike, cos_vh: ArrayLike, alpha: ArrayLike) -> Array:
    """Smith's GGX masking `G1(v, h)` from `cos_v = n.v`, `cos_vh = v.h`.

    `2 / (1 + sqrt(1 + alpha^2 tan^2))`, 0 where `v` sees the back of the
    microfacet (`(v.h) (n.v) <= 0`), 1 at normal incidence.
    """
    c2 = cos_v * cos_v
    tan2 = safe_div(jnp.maximum(1.0 - c2, 0.0), c2)
    g = 2.0 / (1.0 + jnp.sqrt(1.0 + alpha * alpha * tan2))
    return jnp.where(cos_vh * cos_v > 0, g, 0.0)


def fresnel_conductor(cos_i: ArrayLike, eta: ArrayLike, k: ArrayLike) -> Array:
    """Unpolarised Fresnel reflectance of a conductor, complex index `eta + i k`.

    `cos_i` in [0, 1] is the cosine of incidence on the microfacet. The
    closed form of Mitsuba's `fresnel_conductor` (Moeller's "Optics").
    """
    cos_i, eta, k = jnp.asarray(cos_i), jnp.asarray(eta), jnp.asarray(k)
    c2 = cos_i * cos_i
    s2 = 1.0 - c2
    s4 = s2 * s2
    t1 = eta * eta - k * k - s2
    a2b2 = safe_sqrt(t1 * t1 + 4.0 * k * k * eta * eta)
    a = safe_sqrt(0.5 * (a2b2 + t1))
    term1 = a2b2 + c2
    term2 = 2.0 * cos_i * a
    r_s = safe_div(term1 - term2, term1 + term2)
    term3 = a2b2 * c2 + s4
    term4 = term2 * s2
    r_p = r_s * safe_div(term3 - term4, term3 + term4)
    return 0.5 * (r_s + r_p)


def fresnel_dielectric(cos_i: ArrayLike, eta: ArrayLike) -> Array:
    """Unpolarised Fresnel reflectance at a dielectric interface of relative
    index `eta` (inside over outside), for `cos_i` in [-1, 1] (negative: the
    ray arrives from inside). Total internal reflection gives 1.
    """
    cos_i, eta = jnp.asarray(cos_i), jnp.asarray(eta)
    outside = cos_i >= 0
    eta_it = jnp.where(outside, eta, 1.0 / eta)
    eta_ti = 1.0 / eta_it
    ci = jnp.abs(cos_i)
    ct2 = 1.0 - (1.0 - ci * ci) * eta_ti * eta_ti
    ct = safe_sqrt(ct2)
    a_s = safe_div(ci - eta_it * ct, ci + eta_it * ct)
    a_p = safe_div(ct - eta_it * ci, ct + eta_it * ci)
    r = 0.5 * (a_s * a_s + a_p * a_p)
    return jnp.where(ct2 <= 0, 1.0, r)


# -- the rough dielectric interface of roughplastic -------------------------------


@functools.cache
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights on [0, 1] of the tensor Gauss-Legendre rule, `n x n`."""
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    u1, u2 = np.meshgrid(x, x, indexing="ij")
    w1, w2 = np.meshgrid(w, w, indexing="ij")
    return np.stack([u1.ravel(), u2.ravel()]), (w1 * w2).ravel()


def _concentric_disk(u1: Array, u2: Array) -> tuple[Array, Array]:
    """Shirley and Chiu's concentric map of the unit square onto the disk
    (the map Mitsuba's visible-normal sampler starts from)."""
    x, y = 2.0 * u1 - 1.0, 2.0 * u2 - 1.0
    steep = jnp.abs(x) < jnp.abs(y)
    r = jnp.where(steep, y, x)
    rp = jnp.where(steep, x, y)
    phi = 0.25 * np.pi * safe_div(rp, r)
    phi = jnp.where(steep, 0.5 * np.pi - phi, phi)
    return r * jnp.cos(phi), r * jnp.sin(phi)


def _visible_normals(mu: Array, alpha: Array, u1: Array, u2: Array) -> Vec3:
    """Microfacet normals `m` of the GGX visible-normal distribution for the
    view `(sqrt(1 - mu^2), 0, mu)` in the local frame `n = z`, at the points
    `(u1, u2)` of the unit square (`mu` broadcasts against them).

    The same map of the square as Mitsuba's sampler (a concentric disk,
    projected on the stretched hemisphere, as slopes): the quadrature of the
    interface integrals then has Mitsuba's nodes, and so its values. (A
    Gauss-Legendre rule over a map with the disk's diagonal kinks is ~2% off
    the converged integral; matching Mitsuba means matching that.)
    """
    sin = safe_sqrt(1.0 - mu * mu)
    vx, vz = alpha * sin, mu  # the stretched view (phi = 0)
    vlen = jnp.sqrt(vx * vx + vz * vz)
    cos_i, sin_i = vz / vlen, vx / vlen
    px, py = _concentric_disk(u1, u2)
    s = 0.5 * (1.0 + cos_i)
    py = (1.0 - s) * safe_sqrt(1.0 - px * px) + s * py
    pz = safe_sqrt(1.0 - px * px - py * py)
    norm = safe_div(1.0, sin_i * py + cos_i * pz)
    slope_x = (cos_i * py - sin_i * pz) * norm * alpha
    slope_y = px * norm * alpha
    mlen = jnp.sqrt(slope_x * slope_x + slope_y * slope_y + 1.0)
    return -slope_x / mlen, -slope_y / mlen, 1.0 / mlen


def _interface_integrals(
    mu: Array, alpha: Array, eta: Array, n: int, *, transmit: bool
) -> Array:
    """`E[G1(o, m) (1 - F)]` (transmit) or `E[G1(o, m) F]` (reflect) over the
    visible normals `m` of the view `mu`, with `o` the refracted or reflected
    direction: an `n x n` Gauss-Legendre rule on the unit square."""
    nodes, weights = _gauss_legendre(n)
    dtype = jnp.result_type(mu, alpha, eta)
    u1 = jnp.asarray(nodes[0], dtype)
    u2 = jnp.asarray(nodes[1], dtype)
    w = jnp.asarray(weights, dtype)
    mu_ = mu[:, None]
    wi = (safe_sqrt(1.0 - mu_ * mu_), jnp.zeros_like(mu_), mu_)
    m = _visible_normals(mu_, alpha, u1[None], u2[None])
    cos_im = dot(wi, m)
    f = fresnel_dielectric(cos_im, eta)
    if transmit:
        # Refraction of wi at m into the medium of relative index eta.
        inv = 1.0 / eta
        ct2 = 1.0 - (1.0 - cos_im * cos_im) * inv * inv
        ct = safe_sqrt(ct2)
        o = tuple(-inv * wi[i] + (inv * cos_im - ct) * m[i] for i in range(3))
        weight = 1.0 - f
        ok = (o[2] * wi[2] < 0) & (ct2 > 0)
    else:
        o = tuple(2.0 * cos_im * m[i] - wi[i] for i in range(3))
        weight = f
        ok = (o[2] > 0) & (wi[2] > 0)
    cos_o = o[2]
    cos_om = dot(o, m)
    g1 = smith_g1(cos_o, cos_om, alpha)
    return jnp.sum(jnp.where(ok, g1 * weight, 0.0) * w, axis=-1)


@functools.cache
def _polar_rule(radial: int, angular: int) -> tuple[np.ndarray, ...]:
    """Nodes `(t1, t2)` and weights of the unit disk (area measure / pi):
    Gauss-Legendre in the radius, the midpoint rule in the angle (exact for
    trigonometric polynomials: the integrand is periodic there)."""
    x, w = np.polynomial.legendre.leggauss(radial)
    r, wr = 0.5 * (x + 1.0), 0.5 * w
    phi = (np.arange(angular) + 0.5) * (2.0 * np.pi / angular)
    rr, pp = np.meshgrid(r, phi, indexing="ij")
    weight = (2.0 / angular) * wr[:, None] * rr * np.ones_like(pp)
    return (rr * np.cos(pp)).ravel(), (rr * np.sin(pp)).ravel(), weight.ravel()


#: Nodes of `specular_albedo`'s rule (radius x angle): within 0.15% of
#: Mitsuba's `roughconductor` (the mean of its sampling weights) at
#: `(mu, alpha)` = (0.9, 0.1), (0.5, 0.3), (0.2, 0.6); 12 x 24 nodes were
#: 1.1% off at the first (the low-alpha lobe's masking edge is narrow).
ALBEDO_NODES = (24, 24)


def specular_albedo(mu: ArrayLike, alpha: ArrayLike, fresnel) -> Array:
    """Directional albedo of a GGX specular lobe: the fraction of a uniform
    environment it reflects toward a viewer at incidence cosine `mu`.

    `E(mu) = int F(v.m) D G / (4 cos_v cos_l) cos_l dl = E_m[F(v.m) G1(l)]`
    over the visible normals `m` of the view (Heitz 2018; Smith, separable),
    `l = reflect(v, m)`. The expectation is a quadrature over the disk that
    Heitz's sampler maps onto the visible normals (`ALBEDO_NODES`, polar:
    the map is smooth there). `fresnel` maps the cosine `v.m` to the Fresnel
    reflectance (a conductor's channel, a dielectric's
    `fresnel_dielectric(., eta)`); it may add a trailing channel axis (RGB:
    the geometry is then shared by the channels). `mu` and `alpha` broadcast
    against each other; the result has their shape (and the channel axis),
    0 where `mu <= 0`. The split-sum
    approximation of image-based lighting multiplies it by the
    lobe-normalised incoming radiance.
    """
    dtype = jnp.result_type(mu, alpha, jnp.float32)
    mu = jnp.clip(jnp.asarray(mu, dtype), 0.0, 1.0)
    alpha = jnp.maximum(jnp.asarray(alpha, dtype), MIN_ALPHA)
    shape = jnp.broadcast_shapes(mu.shape, alpha.shape)
    t1, t2, w = (jnp.asarray(a, dtype) for a in _polar_rule(*ALBEDO_NODES))
    c = jnp.broadcast_to(jnp.maximum(mu, 1e-6), shape)[..., None]
    a = jnp.broadcast_to(alpha, shape)[..., None]
    s = safe_sqrt(1.0 - c * c)
    # The stretched view (phi = 0) and Heitz's frame around it: T1 = y.
    vx, vz = a * s, c
    norm = jnp.sqrt(vx * vx + vz * vz)
    hx, hz = vx / norm, vz / norm
    blend = 0.5 * (1.0 + hz)
    t2 = (1.0 - blend) * safe_sqrt(1.0 - t1 * t1) + blend * t2
    tz = safe_sqrt(1.0 - t1 * t1 - t2 * t2)
    nx, ny, nz = tz * hx - t2 * hz, t1, t2 * hx + tz * hz
    m = unit((a * nx, a * ny, jnp.maximum(nz, 0.0)), (0.0, 0.0, 1.0))
    cos_vm = jnp.clip(s * m[0] + c * m[2], 0.0, 1.0)
    lz = 2.0 * cos_vm * m[2] - c
    g1 = jnp.where(lz > 0, smith_g1(lz, cos_vm, a), 0.0) * w
    f = fresnel(cos_vm)
    if f.ndim > g1.ndim:  # a channel axis
        out = jnp.sum(f * g1[..., None], axis=-2)
        return jnp.where(jnp.broadcast_to(mu, shape)[..., None] > 0, out, 0.0)
    return jnp.where(jnp.broadcast_to(mu, shape) > 0, jnp.sum(f * g1, axis=-1), 0.0)


@jax.jit
def _tabulate(alpha: Array, eta: Array) -> tuple[Array, Array]:
    mu = jnp.maximum(jnp.linspace(0.0, 1.0, TRANSMITTANCE_RES, dtype=alpha.dtype), 1e-6)
    table = _interface_integrals(mu, alpha, eta, 32, transmit=True)
    inner = _interface_integrals(mu, alpha, 1.0 / eta, 128, transmit=False)
    return table, 2.0 * jnp.mean(inner * mu)


def rough_transmittance(
    alpha: Float[ArrayLike, ""], eta: Float[ArrayLike, ""]
) -> tuple[Float[Array, " res"], Float[Array, ""]]:
    """The transmittance table and internal reflectance of a rough interface.

    **Arguments:** `alpha` (GGX roughness), `eta` (relative index of
    refraction, inside over outside, `> 1`).

    **Returns:** `(table, fdr_int)`: `table[j] = T(mu_j)`, the fraction of
    light arriving at incidence cosine `mu_j = max(j / (res - 1), 1e-6)` that
    enters the layer (`TRANSMITTANCE_RES` entries, 32x32 nodes, as Mitsuba's
    `eval_transmittance`), and `fdr_int = 2 * mean_j(R_int(mu_j) mu_j)`, the
    internal diffuse reflectance (`R_int` the reflectance seen from inside,
    relative index `1 / eta`, 128x128 nodes). Differentiable in both.
    """
    dtype = jnp.result_type(alpha, eta, jnp.float32)
    alpha = jnp.maximum(jnp.asarray(alpha, dtype), MIN_ALPHA)
    return _tabulate(alpha, jnp.asarray(eta, dtype))


__all__ = [
    "ALBEDO_NODES",
    "MIN_ALPHA",
    "TRANSMITTANCE_RES",
    "fresnel_conductor",
    "fresnel_dielectric",
    "ggx_d",
    "rough_transmittance",
    "smith_g1",
    "specular_albedo",
]
