"""The composed frame as a task: a frame's own lights, shadow maps and
materials through every stage, scored against its path-traced beauty.

The inputs are read from a frame folder rendered with `ssfx render SCENE
--refs beauty,direct` (the emitters, materials and shadow maps come with the
direct reference): the G-buffer and camera, the delta lights and the
constant environment of `meta.json`'s `emitters`, the material table of its
`materials` (shading and reflectance), and `shadow_maps.exr`. `ssfx apply
composite` needs no reference; `ssfx fit composite` fits the chain end to end
against `ref_beauty.exr` (every pixel, sky included: the sky shows the
environment).

Environment maps and area lights are not modelled (`compose`'s docstring
says what else is not): a frame with them is refused, naming them, since its
beauty holds light no stage can produce.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._task import Sample, Task
from ..frames import Frame, FrameError
from ..shade import DELTA_TYPES, Lights, shade_inputs
from ._compose import (
    FrameConfig,
    FrameInputs,
    FrameParams,
    Reflectance,
    compose,
    reflection_weight,
)

_reflection_weight = eqx.filter_jit(reflection_weight)

#: The emitter types the composed frame models.
MODELLED_TYPES = (*DELTA_TYPES, "constant")


def frame_inputs(frame: Frame) -> FrameInputs:
    """The `FrameInputs` of a frame folder (never a reference).

    **Raises:** `ssfx.frames.FrameError` for a frame without emitters or
    materials in `meta.json`, or with emitters the frame does not model
    (environment maps, area lights).
    """
    emitters = frame.emitters()
    other = sorted({e.get("type") for e in emitters} - set(MODELLED_TYPES))
    if other:
        raise FrameError(
            f"{frame.path}: emitters of type {', '.join(map(str, other))} in "
            "meta.json; the composed frame models point, spot and directional "
            "lights and a constant environment only (render a scene lit by "
            "those, such as a family's '-lit' variant)"
        )
    shaded = shade_inputs(frame)
    lights = Lights.from_emitters(emitters)
    reflectance = Reflectance.from_records(frame.materials())
    weight = _reflection_weight(shaded.gbuffer, shaded.camera, reflectance)
    return FrameInputs(
        gbuffer=shaded.gbuffer,
        camera=shaded.camera,
        lights=lights,
        materials=shaded.materials,
        shadow_maps=shaded.shadow_maps,
        reflection_weight=weight,
        layout=shaded.layout.replace("shade inputs", "frame inputs")
        + f"; reflectance ({', '.join(reflectance.kind)})",
    )


def frame_samples(frame: Frame) -> dict[str, Sample]:
    """The frame's one `Sample` (label `""`): target the path-traced beauty,
    weight 1 on every pixel."""
    inputs = frame_inputs(frame)
    target = frame.image("beauty")
    shape = inputs.gbuffer.shape
    if target.ndim != 3 or target.shape[-1] < 3 or target.shape[:2] != shape:
        raise FrameError(
            f"{frame.reference_path('beauty')}: the beauty is {target.shape} but "
            f"the G-buffer is {tuple(shape)}: expected an RGB image of its size"
        )
    weight = jnp.ones(shape, jnp.float32)
    return {"": Sample(inputs, jnp.asarray(target[..., :3], jnp.float32), weight)}


def frame_run(params: FrameParams, inputs: FrameInputs, config: FrameConfig, key):
    """`(image, layers)`: the composed frame and its stages (`lit`,
    `reflected`, `ambient_visibility`, `ssr_confidence`)."""
    r = compose(inputs, params, config=config, key=key)
    layers = {
        "lit": r.lit,
        "reflected": r.reflected,
        "ambient_visibility": r.ambient_visibility,
        "ssr_confidence": r.confidence,
    }
    return r.image, layers


FRAME_TASK = Task(
    name="composite",
    summary="the composed frame (shading, shadows, AO, SSR) vs the path tracer",
    params=FrameParams,
    config=FrameConfig(),
    run=frame_run,
    inputs=frame_inputs,
    samples=frame_samples,
    fit_fields=(
        "environment_scale",
        "ao_radius",
        "ao_final_power",
        "shadow_bias",
        "ssr_thickness",
    ),
    refs=("beauty", "direct"),
    tonemap="reinhard",
)

TASKS = (FRAME_TASK,)

__all__ = ["FRAME_TASK", "MODELLED_TYPES", "frame_inputs", "frame_samples"]
