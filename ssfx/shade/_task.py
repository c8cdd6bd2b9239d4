"""Deferred shading as a task: a frame's own lights over its G-buffer.

The effect's inputs are read from a frame folder rendered with `ssfx render
SCENE --refs beauty,direct`: the G-buffer and camera, the lights of
`meta.json`'s `emitters`, the material table of its `materials`, and the
delta lights' depth maps of `shadow_maps.exr` (when the folder has one).
`ssfx apply shade` needs no reference; `ssfx fit shade` fits against
`ref_direct.exr`, Mitsuba's shadowed direct light at the G-buffer's points.

**What is shaded.** The frame's delta lights (point, spot, directional):
exactly the light `ref_direct.exr` holds. Its constant environment and any
area or environment-map emitters are left out (the reference holds none of
them); materials the pass cannot shade are left unlit (`Materials.from_records`
with `unsupported="skip"`) and weigh 0 in a fit.

**Shadows.** With `ShadeTaskConfig(shadows="maps")` (the default) each light
with a shadow map gets `shadow_visibility`'s PCF term, with the bias,
softness and kernel radius of `ShadeTaskParams`; a light without one (or a
frame without `shadow_maps.exr`) is unshadowed. `shadows="none"` shades
every light unshadowed. `ssfx apply shade` writes each light's shadow term as
a layer `visible_<k>` (`k` the emitter's index, as `ref_direct.exr` names
its ray-traced visibility).

**Stacking.** A fit stacks its frames' inputs, so every frame of one fit
must have the same lights (number and kinds, shadow maps of the same size)
and the same material table: the table's model names are static (they
choose the code the pass runs). `ShadeInputs.layout` spells both out, and a
fit of frames that differ fails naming it (frames of one scene share them).
"""

from __future__ import annotations

import collections
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._camera import Camera
from .._checks import check_choice
from .._gbuffer import GBuffer
from .._params import Params, param, param_like
from .._task import Sample, Task
from ..frames import SHADOW_MAPS, Frame, FrameError
from ._scene import MODELS, Lights, Materials, light_index
from ._shade import ShadeConfig, shade
from ._shadow import ShadowConfig, ShadowMap, ShadowParams, shadow_terms

#: The emitter types the task shades: the delta lights `ref_direct.exr` holds.
DELTA_TYPES = ("point", "spot", "directional")

#: `ShadeTaskConfig.shadows`: shadow terms from the frame's maps, or none.
SHADOWS = ("maps", "none")


class ShadeTaskParams(Params):
    """Continuous (fittable) values of the shade task.

    - `light_scale`: multiplies every local light's intensity and every
      directional light's irradiance (dimensionless, > 0; 1 shades the lights
      as rendered).
    - `shadow_bias`: `ShadowParams.bias`, the depth bias of the shadow-map
      test against self-shadowing acne (>= 0; texels of the map, pixels,
      slope-scaled).
    - `shadow_softness`: `ShadowParams.softness`, the width of the soft
      depth test (> 0; texels of the map, pixels).
    - `pcf_radius`: `ShadowParams.pcf_radius`, the PCF kernel radius in
      texels of the shadow map (pixels, >= 0); values beyond
      `ShadeTaskConfig.max_radius + 1/2` act as that.

    The three shadow fields are declared as `ShadowParams` declares them
    (default, unit, interval), and passed on to `shadow_visibility` as they
    are.
    """

    light_scale: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    shadow_bias: Float[Array, ""] = param_like(ShadowParams, "bias")
    shadow_softness: Float[Array, ""] = param_like(ShadowParams, "softness")
    pcf_radius: Float[Array, ""] = param_like(ShadowParams, "pcf_radius")


class ShadeTaskConfig(eqx.Module):
    """Static settings of the shade task (changing one recompiles).

    The fields of a `ShadeConfig` and a `ShadowConfig`, flat (a params file
    records the Config as a JSON object of plain values); `shade` and
    `shadow` build the two.

    **Arguments:**

    - `shadows`: `"maps"` (shadow terms from the frame's `shadow_maps.exr`
      where it has one) or `"none"` (every light unshadowed).
    - `culling`, `tile_px`, `depth_slices`, `max_lights`: `ShadeConfig`'s.
      Culling (`"tiled"`, `"clustered"`) needs `light_threshold`.
    - `light_threshold`: `None` (unbounded lights, default) or the
      irradiance (W/m^2) at which each local light's volume ends
      (`ssfx.shade.bounded_radius` of its scaled intensity).
    - `max_radius`: `ShadowConfig.max_radius`, the largest PCF kernel
      (texels; default 1, the 3x3 offsets: `pcf_radius` up to 1.5 texels,
      the default 1 included, gives the same image as with more; the PCF's
      compile time grows with the square of the kernel).
    """

    shadows: str = eqx.field(static=True, default="maps")
    culling: str = eqx.field(static=True, default="none")
    tile_px: int = eqx.field(static=True, default=16)
    depth_slices: int = eqx.field(static=True, default=16)
    max_lights: int = eqx.field(static=True, default=64)
    light_threshold: float | None = eqx.field(static=True, default=None)
    max_radius: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        check_choice("shadows", self.shadows, SHADOWS)
        self.shade  # noqa: B018 (the ShadeConfig checks its fields)
        self.shadow  # noqa: B018
        t = self.light_threshold
        if t is not None and not (
            isinstance(t, (int, float)) and not isinstance(t, bool)
            and math.isfinite(t) and t > 0
        ):  # fmt: skip
            raise ValueError(
                f"`light_threshold` must be None or a finite positive irradiance "
                f"(W/m^2), got {t!r}"
            )
        if self.culling != "none" and t is None:
            raise ValueError(
                f"`culling={self.culling!r}` needs bounded lights: give "
                "`light_threshold` (W/m^2), or use culling='none'"
            )

    @property
    def shade(self) -> ShadeConfig:
        """The `ShadeConfig` of these fields."""
        return ShadeConfig(
            culling=self.culling,
            tile_px=self.tile_px,
            depth_slices=self.depth_slices,
            max_lights=self.max_lights,
        )

    @property
    def shadow(self) -> ShadowConfig:
        """The `ShadowConfig` of these fields."""
        return ShadowConfig(max_radius=self.max_radius)


class ShadeInputs(eqx.Module):
    """What the shade task reads of a frame.

    - `layout`: static description of the lights and the material table
      (what must agree between the frames of one fit).
    - `gbuffer`, `camera`: the frame.
    - `lights`: the delta lights of `meta.json` (no environment term).
    - `materials`: the material table.
    - `shadow_maps`: one entry per light number (local lights first, then
      directional ones): a tuple of the light's `ShadowMap`s (six cube faces
      for a point light), or `None` for a light without one.
    - `emitters`: static: the emitter index of each light number.
    """

    layout: str = eqx.field(static=True)
    gbuffer: GBuffer
    camera: Camera
    lights: Lights
    materials: Materials
    shadow_maps: tuple
    emitters: tuple[int, ...] = eqx.field(static=True)


def _layout(lights: Lights, materials: Materials, maps: tuple) -> str:
    shadowed = [
        f"{i}: {len(m)} x {m[0].depth.shape[0]}x{m[0].depth.shape[1]}"
        for i, m in enumerate(maps)
        if m is not None
    ]
    return (
        f"shade inputs: {lights.count} local and {lights.sun_count} directional "
        f"lights; shadow maps of lights {{{', '.join(shadowed)}}}; material table "
        f"({', '.join(materials.model)}) -- frames fitted together must have the "
        "same lights and material table"
    )


def shade_inputs(frame: Frame) -> ShadeInputs:
    """The `ShadeInputs` of a frame folder (never a reference).

    **Raises:** `ssfx.frames.FrameError` for a frame without emitters or
    materials in `meta.json` (naming the `ssfx render` that writes them).
    """
    emitters = frame.emitters()
    records = frame.materials()
    gbuffer, camera = frame.gbuffer, frame.camera
    index = light_index(emitters)
    lights = Lights.from_emitters([e for e in emitters if e.get("type") in DELTA_TYPES])
    materials = Materials.from_records(records, unsupported="skip")
    by_light: dict[int, list] = collections.defaultdict(list)
    if (frame.path / SHADOW_MAPS).is_file():
        for rec in frame.shadow_maps():
            k = rec["light"]
            if k not in index:
                raise FrameError(
                    f"{frame.path / SHADOW_MAPS}: map {rec['layer']!r} is of emitter "
                    f"{k}, which is not a delta light of {frame.path}'s meta.json"
                )
            by_light[index[k]].append(ShadowMap.from_record(rec))
    count = lights.count + lights.sun_count
    maps = tuple(tuple(by_light[i]) if i in by_light else None for i in range(count))
    emitter_of = {i: k for k, i in index.items()}
    return ShadeInputs(
        layout=_layout(lights, materials, maps),
        gbuffer=gbuffer,
        camera=camera,
        lights=lights,
        materials=materials,
        shadow_maps=maps,
        emitters=tuple(emitter_of[i] for i in range(count)),
    )


def unshaded_ids(records) -> tuple[int, ...]:
    """Material ids the pass leaves unlit although Mitsuba may light them:
    records whose shading model it cannot evaluate (smooth conductors are
    not among them: a delta BSDF reflects no light from a delta light)."""
    return tuple(
        int(m["id"])
        for m in records
        if m.get("shading", {}).get("model") not in (*MODELS[1:], "conductor")
    )


def shade_samples(frame: Frame) -> dict[str, Sample]:
    """The frame's one `Sample` (label `""`): target the top-level RGB of
    `ref_direct.exr` (Mitsuba's shadowed direct light), weight 1 on covered
    pixels of materials the pass shades, 0 at sky and elsewhere."""
    inputs = shade_inputs(frame)
    gbuffer = inputs.gbuffer
    target = frame.direct()[""]
    if target.ndim != 3 or target.shape[-1] < 3 or target.shape[:2] != gbuffer.shape:
        raise FrameError(
            f"{frame.reference_path('direct')}: the direct light is "
            f"{target.shape} but the G-buffer is {tuple(gbuffer.shape)}: expected "
            "an RGB image of its size"
        )
    covered = ~np.asarray(gbuffer.sky)
    unshaded = unshaded_ids(frame.materials())
    if unshaded:
        mid = np.asarray(gbuffer.material_id)
        covered &= ~np.isin(mid, unshaded)
    weight = jnp.asarray(covered, jnp.float32)
    return {"": Sample(inputs, jnp.asarray(target[..., :3], jnp.float32), weight)}


def scaled_lights(lights: Lights, scale, threshold: float | None = None) -> Lights:
    """The delta lights of `lights` with every intensity and irradiance times
    `scale`, and no environment term; with `threshold` (W/m^2) each local
    light's radius is `bounded_radius` of its scaled intensity."""
    intensity = lights.intensity * scale
    radius = lights.radius
    if threshold is not None:  # bounded_radius of the scaled intensity
        peak = jnp.max(intensity, axis=-1)
        radius = jnp.where(
            peak > 0, jnp.sqrt(jnp.maximum(peak, 0.0) / threshold), 1e-6
        ).astype(radius.dtype)
    return eqx.tree_at(
        lambda lt: (lt.intensity, lt.sun_irradiance, lt.radius, lt.environment),
        lights,
        (
            intensity,
            lights.sun_irradiance * scale,
            radius,
            jnp.zeros_like(lights.environment),
        ),
    )


def shade_run(params: ShadeTaskParams, inputs: ShadeInputs, config, key):
    """`(image, {"visible_<k>": shadow term})` of `shade` on the inputs."""
    params = params.checked()
    gbuffer = inputs.gbuffer
    lights = scaled_lights(inputs.lights, params.light_scale, config.light_threshold)
    visibility = {}
    if config.shadows == "maps":
        sp = ShadowParams(
            bias=params.shadow_bias,
            softness=params.shadow_softness,
            pcf_radius=params.pcf_radius,
        )
        visibility = shadow_terms(gbuffer, inputs.shadow_maps, sp, config=config.shadow)
    image = shade(
        gbuffer,
        inputs.camera,
        lights,
        inputs.materials,
        visibility=visibility,
        config=config.shade,
    )
    layers = {f"visible_{inputs.emitters[i]}": v for i, v in visibility.items()}
    return image, layers


SHADE_TASK = Task(
    name="shade",
    summary="deferred shading of a frame's lights vs Mitsuba's direct light",
    params=ShadeTaskParams,
    config=ShadeTaskConfig(),
    run=shade_run,
    inputs=shade_inputs,
    samples=shade_samples,
    fit_fields=("shadow_bias", "shadow_softness", "pcf_radius", "light_scale"),
    refs=("beauty", "direct"),
    tonemap="reinhard",
)

TASKS = (SHADE_TASK,)
