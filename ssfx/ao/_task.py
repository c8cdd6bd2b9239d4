"""SSAO, HBAO, GTAO and SAO as tasks: inputs from a frame, targets from `ref_ao.exr`.

The effects' inputs are the G-buffer, its camera and the AO `radius` (world
units). `ssfx apply gtao --radius R` runs the effect at `R`; for fitting, a
frame folder rendered with `ssfx render SCENE --refs beauty,ao` holds
ray-traced ambient visibility at one or more radii, and each radius is one
`Sample` whose `radius` input is that reference radius. The radius itself is
never fitted: the dimensionless `radius_multiplier` (as XeGTAO fits it)
scales it, so a fitted params file means the same at any radius and in every
command; the other fitted fields are the effect's shape parameters, in the
units their Params declare.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._task import Sample, Task
from ..frames import Frame
from ._gtao import GTAOConfig, GTAOParams, gtao
from ._hbao import HBAOConfig, HBAOParams, hbao
from ._sao import SAOConfig, SAOParams, sao
from ._ssao import SSAOConfig, SSAOParams, ssao

#: `radius` when `ssfx apply` is not given one: the effects' default.
DEFAULT_RADIUS = 0.5


def ao_inputs(frame: Frame, *, radius: float | None = None):
    """`(gbuffer, camera, radius)` of a frame: what every AO effect reads."""
    radius = DEFAULT_RADIUS if radius is None else float(radius)
    return frame.gbuffer, frame.camera, jnp.asarray(radius, jnp.float32)


def ao_samples(frame: Frame) -> dict[str, Sample]:
    """One `Sample` per reference radius of `ref_ao.exr`, labelled `r0.5`; the
    weight is 1 on covered pixels (the reference is not defined at sky)."""
    out = {}
    for r in frame.ao_radii():
        av, _ = frame.ao(r)
        inputs = ao_inputs(frame, radius=r)
        weight = jnp.asarray(~inputs[0].sky, jnp.float32)
        out[f"r{r:g}"] = Sample(inputs, jnp.asarray(av), weight)
    return out


def _run(effect):
    def run(params, inputs, config, key):
        gbuffer, camera, radius = inputs
        out = effect(gbuffer, camera, params, radius=radius, config=config, key=key)
        if isinstance(out, tuple):  # GTAO with bent normals
            return out[0], {"bent_normal": out[1]}
        return out, {}

    run.__name__ = effect.__name__
    return run


def _task(name, effect, params, config, fit_fields, summary) -> Task:
    return Task(
        name=name,
        summary=summary,
        params=params,
        config=config,
        run=_run(effect),
        inputs=ao_inputs,
        samples=ao_samples,
        fit_fields=fit_fields,
        refs=("beauty", "ao"),
        options=("radius",),
        tonemap=None,
        label_name="radius (world units)",
    )


TASKS = (
    _task(
        "ssao",
        ssao,
        SSAOParams,
        SSAOConfig(),
        ("radius_multiplier", "bias", "intensity"),
        "SSAO vs ray-traced ambient visibility",
    ),
    _task(
        "hbao",
        hbao,
        HBAOParams,
        HBAOConfig(),
        ("radius_multiplier", "angle_bias", "power"),
        "HBAO vs ray-traced ambient visibility",
    ),
    _task(
        "gtao",
        gtao,
        GTAOParams,
        GTAOConfig(),
        (
            "radius_multiplier",
            "falloff_range",
            "sample_distribution_power",
            "final_power",
            "denoise_blur_beta",
            "denoise_depth_tolerance",
        ),
        "GTAO vs ray-traced ambient visibility (XeGTAO's tuned parameters)",
    ),
    _task(
        "sao",
        sao,
        SAOParams,
        SAOConfig(),
        ("radius_multiplier", "intensity", "bias", "power"),
        "SAO vs ray-traced ambient visibility",
    ),
)
