"""Depth of field as a fitting task against Mitsuba's thin-lens renders.

A frame folder rendered with `ssfx render depth_range --refs beauty,dof` holds
the G-buffer, the pinhole `ref_beauty.exr` (the effect's input) and the
thin-lens `ref_dof.exr` (the target, same spp). One `Sample` per frame; every
pixel counts (sky included: it is blurred with the far CoC limit).

The fit starts from `DoFParams()` (aperture 0.01, focus 2 m, not the
reference's lens) and fits the lens and the blend parameters: recovering the
aperture and focus that Mitsuba rendered with is the test of the model.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp

from ..fit._task import Sample, Task
from ._dof import DoFParams, dof


def load_dof_frame(folder: Path) -> dict[str, Sample]:
    """The frame's `Sample`, labelled `"dof"`: inputs `(beauty, gbuffer,
    camera)`, target the thin-lens image, weight 1 everywhere."""
    from ..io import read_gbuffer, read_image

    folder = Path(folder)
    ref = folder / "ref_dof.exr"
    if not ref.is_file():
        raise ValueError(
            f"{folder}: no ref_dof.exr (render the frame with `ssfx render "
            "depth_range --refs beauty,dof`; jittered frames have none)"
        )
    beauty_path = folder / "ref_beauty.exr"
    if not beauty_path.is_file():
        raise ValueError(f"{folder}: no ref_beauty.exr (the pinhole input)")
    gbuffer, camera = read_gbuffer(folder / "gbuffer.exr")
    beauty = jnp.asarray(read_image(beauty_path)[..., :3], jnp.float32)
    target = jnp.asarray(read_image(ref)[..., :3], jnp.float32)
    if beauty.shape != target.shape or beauty.shape[:2] != tuple(gbuffer.shape):
        raise ValueError(
            f"{folder}: ref_beauty.exr {beauty.shape}, ref_dof.exr {target.shape} "
            f"and the G-buffer {tuple(gbuffer.shape)} must have one size"
        )
    weight = jnp.ones(gbuffer.shape, jnp.float32)
    return {"dof": Sample((beauty, gbuffer, camera), target, weight)}


def _apply(params, inputs, key):
    beauty, gbuffer, camera = inputs
    return dof(beauty, gbuffer, camera, params, key=key)


DOF_TASK = Task(
    name="dof",
    summary="depth of field vs Mitsuba thinlens (aperture, focus, blend)",
    params=DoFParams,
    fit_fields=(
        "aperture_radius",
        "focus_distance",
        "edge_px",
        "depth_softness",
        "near_transition_px",
    ),
    refs=("beauty", "dof"),
    load=load_dof_frame,
    apply=_apply,
    tonemap="reinhard",
)
