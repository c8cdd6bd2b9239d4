"""The composed frame: every screen-space stage of a deferred renderer at once.

For a covered pixel (surface point `x`, view direction `v`, the G-buffer's
albedo `rho` and GGX alpha, the material table's constants) the composed
frame is

    L = D + L_env rho A + E_spec(v) L_r

- `D`, *direct light*: `ssfx.shade` of the frame's point, spot and
  directional lights, each shadowed by its shadow map (`shadow_visibility`,
  PCF), intensities times `light_scale`;
- `L_env rho A`, *ambient light*: the constant environment `L_env` (times
  `environment_scale`) seen by a Lambertian surface under the ambient
  visibility `A` of GTAO (radius `ao_radius`);
- `E_spec L_r`, *reflections*: the split-sum approximation of the specular
  lobe under the incoming light. `E_spec` is the lobe's directional albedo
  (`specular_albedo`: Fresnel, GGX and masking of the pixel's material;
  0 for diffuse materials) and `L_r` the lobe-normalised reflected radiance
  (`data_gen.ssr`'s definition), from SSR over the lit colour buffer
  `D + L_env rho A`: `L_r = radiance + (1 - confidence) L_env A`, the
  environment (under the pixel's own ambient visibility) where the screen
  has no answer.

Sky pixels show `L_env` (times `environment_scale`). Optional post passes:
depth of field (`FrameConfig(dof=True)`, `ssfx.dof`) and MLAA
(`FrameConfig(aa="mlaa")`).

**What it leaves out** (and so what its error against a path tracer holds
besides the stages' own errors): interreflected light (indirect diffuse
light, reflections of reflections: the colour buffer SSR reads holds no
reflections), the environment's glossy light on rough plastic's diffuse
layer (the ambient term treats the layer as Lambertian with albedo `rho`),
materials `ssfx.shade` cannot shade, and aliasing (one sample per pixel).

**The error budget.** Each stage can be replaced by its ground truth
(`StageTruth`): the ray-traced visibility of each light instead of its
shadow map, the ray-traced ambient visibility instead of GTAO's, and the
ray-traced reflected radiance instead of SSR's. The difference each
replacement makes to the error against the path-traced image is the stage's
share (`experiments/frame_budget.py`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._camera import Camera
from .._checks import check_choice, check_int, resolve_key
from .._gbuffer import GBuffer
from .._params import Params, param, param_like
from .._safe import safe_sqrt
from .._screen import dot, unit
from ..aa import MLAAConfig, MLAAParams, mlaa
from ..ao import GTAOConfig, GTAOParams, gtao
from ..dof import DoFParams, dof
from ..shade import (
    Lights,
    Materials,
    ShadeTaskParams,
    ShadowConfig,
    ShadowParams,
    fresnel_conductor,
    fresnel_dielectric,
    scaled_lights,
    shade,
    shadow_terms,
    specular_albedo,
)
from ..ssr import SSRConfig, SSRParams, ssr

#: `Reflectance.kind` values: no specular lobe, a conductor's, a dielectric's.
KINDS = ("none", "conductor", "dielectric")


def _float(x) -> Array:
    return jnp.asarray(x, jnp.result_type(x, jnp.float32))


class Reflectance(eqx.Module):
    """Per-material constants of the specular reflection term, indexed by the
    G-buffer's `material_id` (row 0: the sky).

    - `kind`: static tuple of `KINDS`, one per row: `"conductor"` (Mitsuba's
      `conductor` and `roughconductor`), `"dielectric"` (the coating of
      `roughplastic`), `"none"` (diffuse and everything else).
    - `eta`, `k`: `(k, 3)` complex index of refraction of conductors.
    - `ior`: `(k,)` relative index of dielectric coatings.
    - `specular_reflectance`: `(k, 3)` scale of the specular lobe.
    """

    kind: tuple[str, ...] = eqx.field(static=True)
    eta: Float[Array, "k 3"] = eqx.field(converter=_float)
    k: Float[Array, "k 3"] = eqx.field(converter=_float)
    ior: Float[Array, " k"] = eqx.field(converter=_float)
    specular_reflectance: Float[Array, "k 3"] = eqx.field(converter=_float)

    def __check_init__(self):
        n = len(self.kind)
        for kind in self.kind:
            check_choice("kind", kind, KINDS)
        for name, shape in (
            ("eta", (n, 3)),
            ("k", (n, 3)),
            ("specular_reflectance", (n, 3)),
            ("ior", (n,)),
        ):
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"`{name}` must have shape {shape} (one row per material), "
                    f"got {tuple(getattr(self, name).shape)}"
                )  # fmt: skip

    @classmethod
    def from_records(cls, materials: Sequence[Mapping]) -> Reflectance:
        """The table of a frame's material records (`Frame.materials()`, each
        with `"id"` and `"shading"`). A smooth conductor without `eta`/`k`
        (recorded before they were) is a perfect mirror (`eta = 0, k = 1`,
        Mitsuba's `material="none"`)."""
        n = 1 + max((int(m["id"]) for m in materials), default=0)
        kind = ["none"] * n
        eta, kk = np.zeros((n, 3)), np.ones((n, 3))
        ior, spec = np.full(n, 1.5), np.ones((n, 3))
        for m in materials:
            i, shading = int(m["id"]), m.get("shading", {})
            model = shading.get("model")
            if model in ("conductor", "roughconductor"):
                kind[i] = "conductor"
                eta[i] = np.broadcast_to(shading.get("eta", 0.0), 3)
                kk[i] = np.broadcast_to(shading.get("k", 1.0), 3)
            elif model == "roughplastic":
                kind[i] = "dielectric"
                ior[i] = float(shading.get("eta", 1.49 / 1.000277))
            else:
                continue
            spec[i] = np.broadcast_to(shading.get("specular_reflectance", 1.0), 3)
        return cls(kind=tuple(kind), eta=eta, k=kk, ior=ior, specular_reflectance=spec)


#: Size of each material's directional-albedo table (alpha x mu, both in
#: square-root spacing over [0, 1]): bilinear lookups are within 0.4% of the
#: direct quadrature (`specular_albedo`) over random `(mu, alpha)` (mean
#: 0.02%); 32 x 32 was 0.8%.
ALBEDO_TABLE = 64


def albedo_tables(reflectance: Reflectance, dtype=jnp.float32) -> Array:
    """`(k, n, n, 3)`: each material's `E_spec` at `alpha = (i / (n - 1))^2`
    and `mu = (j / (n - 1))^2` (`n = ALBEDO_TABLE`), times its
    `specular_reflectance`; 0 for materials of kind `"none"`."""
    t = jnp.linspace(0.0, 1.0, ALBEDO_TABLE, dtype=dtype)
    alpha = (t * t)[:, None]
    mu = jnp.maximum(t * t, 1e-4)[None, :]  # the limit at grazing views
    eta = reflectance.eta.astype(dtype)[:, None, None, None, :]
    k = reflectance.k.astype(dtype)[:, None, None, None, :]
    ior = reflectance.ior.astype(dtype)[:, None, None, None, None]
    kinds = np.array(reflectance.kind)
    conductor = specular_albedo(
        mu, alpha, lambda c: fresnel_conductor(c[..., None], eta, k)
    )
    dielectric = specular_albedo(
        mu, alpha, lambda c: fresnel_dielectric(c[..., None], ior)
    )
    table = jnp.where(
        jnp.asarray(kinds == "conductor")[:, None, None, None],
        conductor,
        jnp.where(jnp.asarray(kinds == "dielectric")[:, None, None, None],
                  dielectric, 0.0),
    )  # fmt: skip
    spec = reflectance.specular_reflectance.astype(dtype)[:, None, None, :]
    return table * spec


#: Compiled once per table shape: the quadrature is large for eager dispatch.
_albedo_tables = eqx.filter_jit(albedo_tables)


def reflection_weight(
    gbuffer: GBuffer, camera: Camera, reflectance: Reflectance
) -> Float[Array, "h w 3"]:
    """`E_spec(v)`: the directional albedo of every pixel's specular lobe (the
    material's Fresnel, GGX at the G-buffer's alpha clipped to [0, 1], the
    view's cosine), times its `specular_reflectance`: a bilinear lookup in
    `albedo_tables`. 0 at sky, at materials of kind `"none"` and where the
    normal faces away.

    Depends on the G-buffer and the table only: compute it once per frame.
    """
    dtype = gbuffer.position.dtype
    sky = gbuffer.sky_for(camera)
    good = jnp.all(jnp.isfinite(gbuffer.position), -1) & jnp.all(
        jnp.isfinite(gbuffer.normal), -1
    )
    sky = sky | ~good | ~jnp.isfinite(gbuffer.roughness)
    count = len(reflectance.kind)
    mid = jnp.clip(jnp.where(sky, 0, gbuffer.material_id), 0, count - 1)
    x = jnp.where(sky[..., None], 0.0, gbuffer.position)
    n = jnp.where(sky[..., None], 0.0, gbuffer.normal)
    o = camera.origin.astype(dtype)
    v = unit(tuple(o[i] - x[..., i] for i in range(3)), (0.0, 0.0, 1.0))
    mu = jnp.where(sky, 0.0, dot(tuple(n[..., i] for i in range(3)), v))
    alpha = jnp.where(sky, 1.0, gbuffer.roughness)
    size = ALBEDO_TABLE
    table = _albedo_tables(reflectance, dtype).reshape(count * size * size, 3)
    xa = safe_sqrt(jnp.clip(alpha, 0.0, 1.0)) * (size - 1)
    xm = safe_sqrt(jnp.clip(mu, 0.0, 1.0)) * (size - 1)
    ia = jnp.clip(jnp.floor(xa), 0, size - 2).astype(jnp.int32)
    im = jnp.clip(jnp.floor(xm), 0, size - 2).astype(jnp.int32)
    fa, fm = (xa - ia)[..., None], (xm - im)[..., None]
    base = (mid * size + ia) * size + im

    def at(di, dj):
        return jnp.take(table, base + di * size + dj, axis=0)

    e = (at(0, 0) * (1 - fa) + at(1, 0) * fa) * (1 - fm) + (
        at(0, 1) * (1 - fa) + at(1, 1) * fa
    ) * fm
    return jnp.where((sky | (mu <= 0))[..., None], 0.0, e)


class FrameParams(Params):
    """Continuous parameters of the composed frame.

    Each field passed on to a stage is declared as that stage declares it
    (same default, unit and interval):

    - `light_scale`: `ShadeTaskParams.light_scale`: multiplies every delta
      light's intensity or irradiance (dimensionless).
    - `shadow_bias`, `shadow_softness`, `pcf_radius`: `ShadowParams.bias`,
      `.softness`, `.pcf_radius` (texels of the shadow map, pixels).
    - `environment_scale`: multiplies the constant environment radiance in
      the ambient term, the reflections' fallback and the sky
      (dimensionless, > 0; 1 as rendered). A renderer's ambient boost: above
      1 it stands in for the interreflected light the frame leaves out.
    - `ao_radius`: the radius of the ambient visibility GTAO estimates (its
      `radius` input), world units, > 0 (default 1: a room's scale).
    - `ao_radius_multiplier`, `ao_final_power`: `GTAOParams.radius_multiplier`
      and `.final_power` (dimensionless).
    - `ssr_thickness`, `ssr_max_distance`: `SSRParams.thickness` and
      `.max_distance` (world units).
    - `dof_aperture_radius`, `dof_focus_distance`: `DoFParams.aperture_radius`
      and `.focus_distance` (world units), used with `FrameConfig(dof=True)`.
    """

    light_scale: Float[Array, ""] = param_like(ShadeTaskParams, "light_scale")
    shadow_bias: Float[Array, ""] = param_like(ShadowParams, "bias")
    shadow_softness: Float[Array, ""] = param_like(ShadowParams, "softness")
    pcf_radius: Float[Array, ""] = param_like(ShadowParams, "pcf_radius")
    environment_scale: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    ao_radius: Float[Array, ""] = param(1.0, unit="world units", gt=0)
    ao_radius_multiplier: Float[Array, ""] = param_like(GTAOParams, "radius_multiplier")
    ao_final_power: Float[Array, ""] = param_like(GTAOParams, "final_power")
    ssr_thickness: Float[Array, ""] = param_like(SSRParams, "thickness")
    ssr_max_distance: Float[Array, ""] = param_like(SSRParams, "max_distance")
    dof_aperture_radius: Float[Array, ""] = param_like(DoFParams, "aperture_radius")
    dof_focus_distance: Float[Array, ""] = param_like(DoFParams, "focus_distance")


class FrameConfig(eqx.Module):
    """Static settings of the composed frame (changing one recompiles).

    Flat plain values (a params file records them):

    - `shadows`: `"maps"` (each light with shadow maps is shadowed by them)
      or `"none"`.
    - `ao`: `"gtao"` or `"none"` (ambient visibility 1).
    - `reflections`: `"ssr"` or `"none"` (the environment fallback only).
    - `dof`: apply `ssfx.dof` (the thin lens of `dof_aperture_radius` and
      `dof_focus_distance`, `DoFConfig()`'s gather) to the composed image.
    - `aa`: `"none"` or `"mlaa"` (an MLAA pass over the result, after DoF;
      edges from the G-buffer and the colour). Temporal antialiasing needs a
      sequence: `ssfx.aa.taa_sequence` of the composed frames.
    - `pcf_max_radius`: `ShadowConfig.max_radius` (texels).
    - `gtao_slices`, `gtao_steps`: `GTAOConfig.slices`, `.steps`.
    - `ssr_steps`, `ssr_rays`: `SSRConfig.steps`, `.rays`.
    """

    shadows: str = eqx.field(static=True, default="maps")
    ao: str = eqx.field(static=True, default="gtao")
    reflections: str = eqx.field(static=True, default="ssr")
    dof: bool = eqx.field(static=True, default=False)
    aa: str = eqx.field(static=True, default="none")
    pcf_max_radius: int = eqx.field(static=True, default=1)
    gtao_slices: int = eqx.field(static=True, default=3)
    gtao_steps: int = eqx.field(static=True, default=3)
    ssr_steps: int = eqx.field(static=True, default=64)
    ssr_rays: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        check_choice("shadows", self.shadows, ("maps", "none"))
        check_choice("ao", self.ao, ("gtao", "none"))
        check_choice("reflections", self.reflections, ("ssr", "none"))
        check_choice("aa", self.aa, ("none", "mlaa"))
        if not isinstance(self.dof, bool):
            raise ValueError(f"`dof` must be a bool, got {self.dof!r}")
        check_int("pcf_max_radius", self.pcf_max_radius, minimum=0)
        self.gtao, self.ssr  # noqa: B018 (their own checks)

    @property
    def gtao(self) -> GTAOConfig:
        return GTAOConfig(slices=self.gtao_slices, steps=self.gtao_steps)

    @property
    def ssr(self) -> SSRConfig:
        return SSRConfig(steps=self.ssr_steps, rays=self.ssr_rays)

    @property
    def shadow(self) -> ShadowConfig:
        return ShadowConfig(max_radius=self.pcf_max_radius)


class FrameInputs(eqx.Module):
    """Everything the composed frame reads, no reference among it.

    - `gbuffer`, `camera`: the frame.
    - `lights`: its delta lights and its constant environment (`Lights`).
    - `materials`: the material table of `ssfx.shade`.
    - `shadow_maps`: per light number (local lights first, then directional
      ones) a tuple of its `ShadowMap`s, or `None` (unshadowed).
    - `reflection_weight`: `(h, w, 3)` `E_spec` of `reflection_weight`.
    - `layout`: static description of the lights and tables (what the frames
      of one fit must share).
    """

    gbuffer: GBuffer
    camera: Camera
    lights: Lights
    materials: Materials
    shadow_maps: tuple
    reflection_weight: Float[Array, "h w 3"]
    layout: str = eqx.field(static=True, default="")


class StageTruth(NamedTuple):
    """Ground truth put in place of a stage (`None`: the stage runs).

    - `visibility`: `{light number: (h, w) visibility}` replacing every
      light's shadow-map term (lights not in it are unshadowed).
    - `direct`: `(h, w, 3)` direct light of the delta lights replacing
      `ssfx.shade`'s (shadows included: `visibility` is then unused).
    - `ambient_visibility`: `(h, w)` replacing GTAO's.
    - `reflected`: `(h, w, 3)` lobe-normalised reflected radiance replacing
      SSR and its fallback.
    """

    visibility: Mapping[int, Array] | None = None
    direct: Float[Array, "h w 3"] | None = None
    ambient_visibility: Float[Array, "h w"] | None = None
    reflected: Float[Array, "h w 3"] | None = None


class FrameResult(NamedTuple):
    """What `compose` returns (every image `(h, w, 3)`, linear radiance).

    - `image`: the composed frame (after DoF and MLAA when configured).
    - `lit`: direct + ambient light (the colour buffer SSR reads).
    - `reflected`: `L_r`, the lobe-normalised reflected radiance used.
    - `ambient_visibility`: `(h, w)` the ambient visibility used.
    - `confidence`: `(h, w)` SSR's confidence (0 without SSR).
    """

    image: Float[Array, "h w 3"]
    lit: Float[Array, "h w 3"]
    reflected: Float[Array, "h w 3"]
    ambient_visibility: Float[Array, "h w"]
    confidence: Float[Array, "h w"]


def direct_light(
    inputs: FrameInputs,
    params: FrameParams,
    *,
    config: FrameConfig = FrameConfig(),  # noqa: B008 (immutable, static)
    visibility: Mapping[int, Array] | None = None,
) -> Float[Array, "h w 3"]:
    """The direct light of the frame's delta lights (`ssfx.shade`, intensities
    times `light_scale`), each shadowed by its shadow maps (`shadow_terms`
    with the params' bias, softness and PCF radius) unless `visibility`
    (`{light number: (h, w)}`) is given or `config.shadows == "none"`. No
    environment term."""
    gb, cam = inputs.gbuffer, inputs.camera
    lights = scaled_lights(inputs.lights, params.light_scale)
    if visibility is not None:
        visibility = dict(visibility)
    elif config.shadows == "maps":
        sp = ShadowParams(
            bias=params.shadow_bias,
            softness=params.shadow_softness,
            pcf_radius=params.pcf_radius,
        )
        visibility = shadow_terms(gb, inputs.shadow_maps, sp, config=config.shadow)
    else:
        visibility = {}
    return shade(gb, cam, lights, inputs.materials, visibility=visibility)


def ambient_visibility(
    inputs: FrameInputs,
    params: FrameParams,
    *,
    config: FrameConfig = FrameConfig(),  # noqa: B008 (immutable, static)
    key: PRNGKeyArray | None = None,
) -> Float[Array, "h w"]:
    """GTAO's ambient visibility of the frame at radius `ao_radius`, with the
    params' radius multiplier and final power and the config's slices and
    steps (`compose` passes the first half of its key)."""
    ao_params = GTAOParams(
        radius_multiplier=params.ao_radius_multiplier,
        final_power=params.ao_final_power,
    )
    return gtao(
        inputs.gbuffer,
        inputs.camera,
        ao_params,
        radius=params.ao_radius,
        config=config.gtao,
        key=key,
    )


def compose(
    inputs: FrameInputs,
    params: FrameParams,
    *,
    config: FrameConfig = FrameConfig(),  # noqa: B008 (immutable, static)
    truth: StageTruth | None = None,
    key: PRNGKeyArray | None = None,
) -> FrameResult:
    """The composed frame of `inputs` (see the module docstring).

    **Arguments:**

    - `inputs`: `FrameInputs` (`frame_inputs(frame)` reads them from a frame
      folder).
    - `params`: `FrameParams`.
    - `config`: `FrameConfig` (which stages run, their static settings).
    - `truth`: `StageTruth`: ground truth in place of stages.
    - `key`: PRNG key of GTAO's noise and SSR's rays (`None`: fixed).

    **Returns:** a `FrameResult`.
    """
    if not isinstance(params, FrameParams):
        raise TypeError(f"`params` must be FrameParams, got {type(params).__name__}")
    if not isinstance(config, FrameConfig):
        raise TypeError(f"`config` must be FrameConfig, got {type(config).__name__}")
    truth = StageTruth() if truth is None else truth
    params = params.checked()
    key_ao, key_ssr = jax.random.split(resolve_key(key))
    gb, cam = inputs.gbuffer, inputs.camera
    dtype = gb.position.dtype
    environment = inputs.lights.environment.astype(dtype) * params.environment_scale
    if truth.direct is not None:
        direct = jnp.asarray(truth.direct, dtype)
    else:
        direct = direct_light(
            inputs, params, config=config, visibility=truth.visibility
        )
    if truth.ambient_visibility is not None:
        av = jnp.asarray(truth.ambient_visibility, dtype)
    elif config.ao == "gtao":
        av = ambient_visibility(inputs, params, config=config, key=key_ao)
    else:
        av = jnp.ones(gb.shape, dtype)
    # The ambient term: `shade` of the environment alone (no delta lights).
    ambient = shade(
        gb,
        cam,
        eqx.tree_at(lambda lt: lt.environment, Lights.create(dtype=dtype), environment),
        inputs.materials,
        ambient_visibility=av,
    )
    lit = direct + ambient
    fallback = environment * av[..., None]
    confidence = jnp.zeros(gb.shape, dtype)
    if truth.reflected is not None:
        reflected = jnp.asarray(truth.reflected, dtype)
    elif config.reflections == "ssr":
        ssr_params = SSRParams(
            thickness=params.ssr_thickness, max_distance=params.ssr_max_distance
        )
        r = ssr(gb, cam, lit, ssr_params, config=config.ssr, key=key_ssr)
        confidence = r.confidence
        reflected = r.radiance + (1.0 - confidence)[..., None] * fallback
    else:
        reflected = fallback
    sky = gb.sky_for(cam)[..., None]
    image = lit + inputs.reflection_weight.astype(dtype) * reflected
    image = jnp.where(sky, environment, image)
    if config.dof:
        lens = DoFParams(
            aperture_radius=params.dof_aperture_radius,
            focus_distance=params.dof_focus_distance,
        )
        image = dof(gb, cam, image, lens)
    if config.aa == "mlaa":
        image = mlaa(gb, cam, image, MLAAParams(), config=MLAAConfig())
    return FrameResult(image, lit, reflected, av, confidence)


__all__ = [
    "ALBEDO_TABLE",
    "KINDS",
    "FrameConfig",
    "FrameInputs",
    "FrameParams",
    "FrameResult",
    "Reflectance",
    "StageTruth",
    "albedo_tables",
    "ambient_visibility",
    "compose",
    "direct_light",
    "reflection_weight",
]
