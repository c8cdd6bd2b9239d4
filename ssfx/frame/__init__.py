"""The composed frame: direct light, shadows, ambient occlusion and
screen-space reflections of one G-buffer, composed into the image a
deferred renderer shows, with any stage replaceable by its ground truth.

`compose(inputs, params, config=..., truth=...)` returns the frame and its
stages; `frame_inputs(frame)` reads the inputs of a rendered frame folder;
`reflection_weight` and `Reflectance` give the specular lobes' directional
albedo; `StageTruth` holds ground truth for the error budget.
"""

from ._compose import (
    ALBEDO_TABLE as ALBEDO_TABLE,
    KINDS as KINDS,
    FrameConfig as FrameConfig,
    FrameInputs as FrameInputs,
    FrameParams as FrameParams,
    FrameResult as FrameResult,
    Reflectance as Reflectance,
    StageTruth as StageTruth,
    albedo_tables as albedo_tables,
    ambient_visibility as ambient_visibility,
    compose as compose,
    direct_light as direct_light,
    reflection_weight as reflection_weight,
)
from ._task import (
    MODELLED_TYPES as MODELLED_TYPES,
    frame_inputs as frame_inputs,
    frame_samples as frame_samples,
)
