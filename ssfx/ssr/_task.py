"""The SSR fitting task: SSR radiance against the ray-traced visible reflection.

A frame folder rendered with `ssfx render SCENE --refs beauty,ssr` gives one
`Sample`: inputs are the G-buffer, the camera and the path-traced beauty (the
lit colour buffer SSR reads); the target is `radiance_visible` of
`ref_ssr.exr` (the part of the ray-traced reflection whose first hit the
camera sees, premultiplied like SSR's radiance, see `data_gen.ssr`), weighted
by the reflective pixels. Off-screen and occluded reflections have target 0
there, so a fit also learns to give them no confidence (thickness, fades).
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp

from ..fit._task import Sample, Task
from ._ssr import SSRConfig, SSRParams, ssr

#: The march the task fits with: the default steps and refinement, 4 rays per
#: pixel (glossy pixels average 4 GGX samples, as in Stachowiak 2015's
#: half-resolution 4-ray setting).
TASK_CONFIG = SSRConfig(steps=64, refine_steps=4, rays=4)


def _load(folder: Path) -> list[Sample]:
    from ssfx.io import read_gbuffer, read_image, read_layers

    folder = Path(folder)
    for name in ("gbuffer.exr", "ref_beauty.exr", "ref_ssr.exr"):
        if not (folder / name).is_file():
            raise ValueError(
                f"{folder}: no {name} (render the frame with "
                f"`ssfx render SCENE --refs beauty,ssr`)"
            )
    gbuffer, camera = read_gbuffer(folder / "gbuffer.exr")
    color = read_image(folder / "ref_beauty.exr")
    layers = read_layers(folder / "ref_ssr.exr")
    for layer in ("radiance_visible", "reflective"):
        if layer not in layers:
            raise ValueError(f"{folder / 'ref_ssr.exr'}: no layer {layer!r}")
    inputs = {"gbuffer": gbuffer, "camera": camera, "color": jnp.asarray(color)}
    return [
        Sample(
            inputs=inputs,
            target=jnp.asarray(layers["radiance_visible"]),
            weight=jnp.asarray(layers["reflective"] > 0, jnp.float32),
        )
    ]


def _apply(params: SSRParams, inputs, key):
    out = ssr(
        inputs["gbuffer"],
        inputs["camera"],
        inputs["color"],
        params,
        config=TASK_CONFIG,
        key=key,
    )
    return out.radiance


SSR_TASK = Task(
    name="ssr",
    summary="screen-space reflections vs ray-traced reflections the camera sees",
    params=SSRParams,
    fit_fields=(
        "thickness",
        "hit_softness",
        "edge_fade",
        "distance_fade",
        "backface_fade",
        "roughness_scale",
    ),
    refs=("beauty", "ssr"),
    load=_load,
    apply=_apply,
)
