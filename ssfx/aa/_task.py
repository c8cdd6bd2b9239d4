"""MLAA and TAA as tasks: inputs from frame folders, targets from their references.

What the effects read (`Task.inputs`, all `ssfx apply` needs) is the
G-buffer, the camera and the aliased colour, `frame.color("aliased")` (the
top-level RGB of `ref_aa.exr`: point samples of the frame's jittered camera);
TAA reads them for every frame of a sequence. Frame folders for fitting come
from `ssfx render SCENE --refs beauty,aa` (MLAA) or `--refs beauty,taa` (TAA;
`camera_path` renders its 8 frames by default), whose references are:

- `ref_aa.exr`, layer `supersampled`: the box-filtered image of the same
  jittered camera (MLAA's target);
- `ref_taa.exr`: the box-filtered image of the same pose without jitter
  (TAA's target: TAA resolves into the unjittered pixel grid).

`mlaa`: one Sample per frame, inputs the G-buffer, camera and aliased image,
target the supersampled image.

`taa`: a Sample is a window of `TAA_WINDOW` consecutive frames ending at the
folder's frame (frames `k - 7 .. k` of the same scene folder), run from an
empty history; the prediction is the last frame's output, the target its
`ref_taa.exr`. Frames with fewer than `TAA_WINDOW - 1` predecessors give no
Sample. The window's references ride along as the Sample's `aux` for the
flicker diagnostic; the effect itself reads only the frames. The motion
vectors come from the G-buffers' depths and cameras
(`TAAFrame.from_gbuffer`).

`taa_seq` (`taa_seq_task`, `TAA_SEQ_TASK`): the objective of TAA over a
whole camera sequence. A Sample is every frame of a scene folder (made at its
last frame); the TAA recursion runs over all of them from an empty history,
and the loss is

    mse(outputs[W:], references[W:]) + flicker_weight * flicker(outputs[W:])

with `W = warmup` frames left out at the start, and the flicker term as
`ssfx.aa.flicker` measures it (perceptual-luma change between consecutive
outputs over the references' static pixels, `static_mask`), smoothed at 0 by
`TAA_SEQ_SMOOTHING` so that it has a gradient everywhere. The fitting engine
scores a prediction against a target with a weighted MSE, so the task states
the objective in those terms (no engine change): the prediction is a tall
image of `2n - 1` blocks of `(h, w, 3)` stacked along the rows, the `n`
outputs and then, for each consecutive pair, the square root of the smoothed
luma change (in the first channel); the target holds the references and
zeros; the weight is `1 / (3 (n - W) h w)` on the scored outputs, 0 on the
warm-up, and `flicker_weight / M` on the static pixels of the scored pairs
(`M` of them, 0 elsewhere). Each sequence's weights sum to
`1/3 + flicker_weight`, so the engine's MSE is the objective divided by
`1 + 3 flicker_weight`, for any number of sequences (their mean).

`taa` keeps its meaning (the error of a window's last frame: an image,
applied and scored as one); `taa_seq` is another objective under another
name. It is not in the command table (`ssfx.tasks.TASKS`): its prediction is
this packed objective, not an image `ssfx apply` can write with the frame's
camera, so it is fitted through `ssfx.fit.fit(taa_seq_task(...), ...)`. Its
values are TAAParams: apply them with `taa` (`save_params(TAA_TASK, ...)`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import Real, check_int, check_type
from .._safe import safe_sqrt
from .._task import Sample, Task, color_inputs, run_on_color
from ..frames import (
    FRAME_PREFIX,
    GBUFFER,
    SUPERSAMPLED_LAYER,
    Frame,
    FrameError,
    frame_name,
)
from ._metrics import flicker, flicker_map, static_mask
from ._mlaa import MLAAConfig, MLAAParams, mlaa
from ._taa import TAAConfig, TAAFrame, TAAParams, taa_sequence

#: Frames per TAA Sample: the 8 frames of the built-in `camera_path` (with
#: alpha = 0.1 the first frame still weighs 0.9^7 = 48% of the history after 8,
#: so longer windows say more about the steady state; 8 is what one render gives).
TAA_WINDOW = 8

#: The colour input MLAA and TAA read (`ssfx.frames.COLOR_INPUTS`).
COLOR_INPUT = "aliased"

MLAA_CONFIG = MLAAConfig()
TAA_CONFIG = TAAConfig()


def _ones(image) -> jax.Array:
    return jnp.ones(np.shape(image)[:2], jnp.float32)


# -- MLAA ----------------------------------------------------------------------


def mlaa_inputs(frame: Frame, *, color=None) -> dict:
    """`{"gbuffer", "camera", "color"}` of a frame: what `mlaa` reads. The
    colour is the frame's aliased image, or the given `(h, w, 3)` image
    (`ssfx apply mlaa --color FILE`)."""
    return color_inputs(frame, source=COLOR_INPUT, color=color)


def mlaa_samples(frame: Frame) -> dict[str, Sample]:
    """The frame's MLAA Sample: target the supersampled image of `ref_aa.exr`."""
    target = jnp.asarray(frame.image("aa", layer=SUPERSAMPLED_LAYER))
    return {"": Sample(mlaa_inputs(frame), target, _ones(target))}


def mlaa_run(params: MLAAParams, inputs: dict, config: MLAAConfig, key):
    """`mlaa` on the task's inputs (deterministic: `key` changes nothing)."""
    return run_on_color(mlaa, params, inputs, config, key), {}


# -- TAA -----------------------------------------------------------------------


def taa_frames(frames: Sequence[Frame]) -> TAAFrame:
    """Consecutive frames (`Frame.sequence`) as one stacked `TAAFrame`.

    Reads each frame's G-buffer, camera and aliased colour, never a
    reference. **Raises:** `ValueError` naming a frame whose size differs
    from the first.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("`frames` must hold at least one frame")
    out, previous = [], None
    for frame in frames:
        camera = frame.camera
        if previous is not None and camera.shape != previous.shape:
            raise FrameError(
                f"{frame.path}: frame is {camera.shape} (height, width) but the "
                f"sequence started at {previous.shape}: every frame of a sequence "
                "must have one size"
            )
        color = jnp.asarray(frame.color(COLOR_INPUT))
        out.append(TAAFrame.from_gbuffer(color, frame.gbuffer, camera, previous))
        previous = camera
    return jax.tree.map(lambda *x: jnp.stack(x), *out)


def taa_references(frames: Sequence[Frame]) -> jax.Array:
    """`(n, h, w, 3)` the `ref_taa.exr` images of consecutive frames.

    The ground truth of a sequence (for fitting, evaluation and notebooks);
    `ssfx apply` never needs it.
    """
    return jnp.stack([jnp.asarray(f.image("taa")) for f in frames])


def taa_inputs(frame: Frame, *, window: int | None = None) -> TAAFrame:
    """The stacked `TAAFrame` of the sequence ending at `frame`.

    `window`: how many frames (the last `window` up to this one); `None` for
    every frame of the scene folder from `frame_0000` up to this one.
    """
    if window is not None:
        check_int("window", window, minimum=1)
    return taa_frames(frame.sequence(window))


def taa_samples(frame: Frame) -> dict[str, Sample]:
    """The Sample of the `TAA_WINDOW`-frame window ending at `frame` (none for
    its first `TAA_WINDOW - 1` frames); `aux` holds the window's references."""
    if frame.index < TAA_WINDOW - 1:
        return {}
    window = frame.sequence(TAA_WINDOW)
    references = taa_references(window)
    target = references[-1]
    return {"": Sample(taa_frames(window), target, _ones(target), references)}


def taa_run(params: TAAParams, inputs: TAAFrame, config: TAAConfig, key):
    """`taa_sequence` from an empty history: the last output, and every
    output as a layer `frame_NNNN` (the `i`-th frame of the sequence)."""
    del key  # deterministic
    outputs, _ = taa_sequence(inputs, params, config=config)
    layers = {f"{FRAME_PREFIX}{i:04d}": outputs[i] for i in range(outputs.shape[0])}
    return outputs[-1], layers


def taa_diagnostics(params: TAAParams, inputs: TAAFrame, references, key) -> dict:
    """Flicker of the outputs over the window, in the references' static region.

    Reported next to the per-frame error: a TAA fitted to the last frame alone
    can trade ghosting for flicker (see `ssfx.aa.flicker`). `flicker_input` is
    the aliased input's own flicker in the same region, for scale.
    """
    del key
    outputs, _ = taa_sequence(inputs, params, config=TAA_CONFIG)
    mask = static_mask(references)
    return {
        "flicker": flicker(outputs, mask=mask),
        "flicker_input": flicker(inputs.color, mask=mask),
    }


MLAA_TASK = Task(
    name="mlaa",
    summary="morphological antialiasing vs the supersampled image (ref_aa.exr)",
    params=MLAAParams,
    config=MLAA_CONFIG,
    run=mlaa_run,
    inputs=mlaa_inputs,
    samples=mlaa_samples,
    fit_fields=("color_threshold", "depth_threshold", "normal_threshold", "strength"),
    refs=("beauty", "aa"),
    options=("color",),
)

TAA_TASK = Task(
    name="taa",
    summary=f"temporal antialiasing over {TAA_WINDOW}-frame windows vs the "
    "unjittered supersampled image (ref_taa.exr)",
    params=TAAParams,
    config=TAA_CONFIG,
    run=taa_run,
    inputs=taa_inputs,
    samples=taa_samples,
    fit_fields=("alpha", "gamma", "depth_threshold", "normal_threshold"),
    refs=("beauty", "taa"),
    options=("window",),
    diagnostics=taa_diagnostics,
    unjittered=True,
)

TASKS = (MLAA_TASK, TAA_TASK)
"""The tasks of the command table (`taa_seq` is fitted through `ssfx.fit`)."""


# -- TAA over whole sequences ------------------------------------------------------

#: Frames at the start of a sequence that the `taa_seq` loss leaves out. Frame
#: 0 is the aliased input whatever the Params (the history is empty) and frame
#: 1 holds one history sample: both measure how TAA starts, not how it runs.
#: 2 leaves 6 scored frames and 5 flicker pairs of an 8-frame render.
TAA_SEQ_WARMUP = 2

#: Default weight of the flicker term in the `taa_seq` loss (MSE in linear
#: RGB plus this times flicker in perceptual-luma units).
TAA_SEQ_FLICKER_WEIGHT = 1.0

#: Smoothing of the flicker term (`flicker_map(smoothing=...)`), perceptual-luma
#: units: a fortieth of an 8-bit step (1/255). The smoothed term has a
#: gradient at a still pixel and lies within 1e-4 below `flicker`; the
#: Jacobian of its square root (the packed residual) is bounded by
#: `1 / sqrt(2e-4)` = 71, where the unsmoothed one is infinite at 0.
TAA_SEQ_SMOOTHING = 1e-4


def _check_weight(name: str, value) -> float:
    ok = isinstance(value, int | float | np.floating) and not isinstance(value, bool)
    if not ok or not math.isfinite(float(value)) or float(value) < 0:
        raise ValueError(f"`{name}` must be a finite number >= 0, got {value!r}")
    return float(value)


def _check_sequence(frames: TAAFrame, references, warmup: int):
    check_type("frames", frames, TAAFrame)
    check_int("warmup", warmup, minimum=0)
    if frames.color.ndim != 4:
        raise ValueError(
            "`frames` must be a stacked sequence ((n, h, w, 3) colour), got colour "
            f"of shape {frames.color.shape}"
        )
    n = frames.color.shape[0]
    references = jnp.asarray(references)
    if references.shape != frames.color.shape:
        raise ValueError(
            f"`references` must have the frames' shape {frames.color.shape} (one "
            f"reference per frame), got {references.shape}"
        )
    if n < warmup + 2:
        raise ValueError(
            f"`warmup` = {warmup} leaves {n - warmup} of the {n} frames: the loss "
            "needs at least 2 scored frames (one flicker pair)"
        )
    return references


def _pack(outputs, change):
    """`(n, h, w, 3)` images and `(n - 1, h, w)` values as one `(h (2n - 1), w,
    3)` image: the images, then the values in the first channel, as row blocks."""
    n, h, w, c = outputs.shape
    zero = jnp.zeros_like(change)
    values = jnp.stack([change, zero, zero], axis=-1).astype(outputs.dtype)
    return jnp.concatenate([outputs, values]).reshape((2 * n - 1) * h, w, c)


def _unpack(packed, n: int):
    """`(outputs, values)` of a `_pack`ed image of `n` frames."""
    h = packed.shape[0] // (2 * n - 1)
    blocks = packed.reshape(2 * n - 1, h, *packed.shape[1:])
    return blocks[:n], blocks[n:, ..., 0]


def _scores(outputs, references, warmup: int, smoothing: float) -> dict:
    scored, truth = outputs[warmup:], references[warmup:]
    mask = static_mask(truth)  # the pairs of scored frames
    return {
        "mse": jnp.mean((scored - truth) ** 2),
        "flicker": flicker(scored, mask=mask),
        "flicker_smooth": flicker(scored, mask=mask, smoothing=smoothing),
    }


def taa_seq_scores(
    params: TAAParams,
    frames: TAAFrame,
    references: Float[ArrayLike, "n h w 3"],
    *,
    warmup: int = TAA_SEQ_WARMUP,
    config: TAAConfig = TAA_CONFIG,
) -> dict[str, Float[Array, ""]]:
    """The two terms of the `taa_seq` loss on one sequence (pure, jittable).

    **Arguments:**

    - `params`, `config`: TAA's, as in `taa_sequence` (run from an empty
      history over every frame).
    - `frames`: the stacked `TAAFrame` of the `n` frames (`taa_frames`).
    - `references`: `(n, h, w, 3)` their ground truth (`taa_references`).
    - `warmup`: frames left out at the start (an int >= 0, `n - warmup >= 2`).

    **Returns:** `{"mse", "flicker", "flicker_smooth"}`: the MSE of the
    outputs after the warm-up against their references (linear RGB, every
    pixel and channel), `ssfx.aa.flicker` of the same outputs over the
    references' static pixels, and the same smoothed by `TAA_SEQ_SMOOTHING`
    (the term the loss holds; within 1e-4 below `flicker`).
    """
    references = _check_sequence(frames, references, warmup)
    outputs, _ = taa_sequence(frames, params, config=config)
    return _scores(outputs, references, warmup, TAA_SEQ_SMOOTHING)


def taa_seq_loss(
    params: TAAParams,
    frames: TAAFrame,
    references: Float[ArrayLike, "n h w 3"],
    *,
    warmup: int = TAA_SEQ_WARMUP,
    flicker_weight: Real = TAA_SEQ_FLICKER_WEIGHT,
    config: TAAConfig = TAA_CONFIG,
) -> Float[Array, ""]:
    """The `taa_seq` loss of one sequence: `mse + flicker_weight * flicker`.

    The terms of `taa_seq_scores` (the flicker term smoothed); pure, jittable
    and differentiable in `params`. `flicker_weight` is a number >= 0 (MSE in
    linear RGB against flicker in perceptual-luma units). The fitting engine
    minimises the mean of this over the training sequences, divided by
    `1 + 3 flicker_weight` (see the module docstring).
    """
    flicker_weight = _check_weight("flicker_weight", flicker_weight)
    scores = taa_seq_scores(params, frames, references, warmup=warmup, config=config)
    return scores["mse"] + flicker_weight * scores["flicker_smooth"]


def taa_seq_sample(
    frames: TAAFrame,
    references: Float[ArrayLike, "n h w 3"],
    *,
    warmup: int = TAA_SEQ_WARMUP,
    flicker_weight: Real = TAA_SEQ_FLICKER_WEIGHT,
) -> Sample:
    """The `taa_seq` Sample of one sequence (see the module docstring).

    **Arguments:** as `taa_seq_loss`.

    **Returns:** `Sample(frames, target, weight, aux)`: the target and weight
    are `(h (2n - 1), w, 3)` and `(h (2n - 1), w)`, the packed layout of
    `taa_seq_run`; `aux` is `{"references": references}` (for the
    diagnostics). A sequence without a static pixel in its scored pairs has
    no flicker term (weight 0).
    """
    flicker_weight = _check_weight("flicker_weight", flicker_weight)
    references = _check_sequence(frames, references, warmup)
    n, h, w, _ = references.shape
    dtype = jnp.float32
    scored = (jnp.arange(n) >= warmup).astype(dtype)
    pairs = (jnp.arange(n - 1) >= warmup).astype(dtype)
    mask = static_mask(references).astype(dtype) * pairs[:, None, None]
    static = float(jnp.sum(mask))
    per_value = 1.0 / (3.0 * (n - warmup) * h * w)
    per_static = flicker_weight / static if static > 0 else 0.0
    weight = jnp.concatenate(
        [
            jnp.broadcast_to(per_value * scored[:, None, None], (n, h, w)),
            per_static * mask,
        ]
    ).reshape((2 * n - 1) * h, w)
    target = _pack(references.astype(dtype), jnp.zeros((n - 1, h, w), dtype))
    return Sample(frames, target, weight.astype(dtype), {"references": references})


def taa_seq_samples(
    frame: Frame,
    *,
    warmup: int = TAA_SEQ_WARMUP,
    flicker_weight: Real = TAA_SEQ_FLICKER_WEIGHT,
) -> dict[str, Sample]:
    """The Sample of every frame of `frame`'s scene folder, made at its last.

    The folder's other frames give none, and so does a folder of fewer than
    `warmup + 2` frames (nothing to score). Reads `ref_taa.exr` of each frame.
    """
    check_int("warmup", warmup, minimum=0)
    flicker_weight = _check_weight("flicker_weight", flicker_weight)
    following = frame.path.parent / frame_name(frame.index + 1) / GBUFFER
    if following.is_file() or frame.index + 1 < warmup + 2:
        return {}
    sequence = frame.sequence()
    sample = taa_seq_sample(
        taa_frames(sequence),
        taa_references(sequence),
        warmup=warmup,
        flicker_weight=flicker_weight,
    )
    return {"": sample}


def taa_seq_run(params: TAAParams, inputs: TAAFrame, config: TAAConfig, key):
    """`taa_sequence` from an empty history, packed as the `taa_seq` target:
    every output, then the square root of each pair's smoothed luma change
    (`flicker_map`); every output is also a layer `frame_NNNN`."""
    del key  # deterministic
    outputs, _ = taa_sequence(inputs, params, config=config)
    change = safe_sqrt(flicker_map(outputs, smoothing=TAA_SEQ_SMOOTHING))
    layers = {f"{FRAME_PREFIX}{i:04d}": outputs[i] for i in range(outputs.shape[0])}
    return _pack(outputs, change), layers


def _seq_diagnostics(params, inputs, aux, key, *, warmup, config) -> dict:
    del key
    outputs, _ = taa_sequence(inputs, params, config=config)
    scores = _scores(outputs, aux["references"], warmup, TAA_SEQ_SMOOTHING)
    mask = static_mask(aux["references"][warmup:])
    scores["flicker_input"] = flicker(inputs.color[warmup:], mask=mask)
    return scores


def taa_seq_task(
    *,
    warmup: int = TAA_SEQ_WARMUP,
    flicker_weight: Real = TAA_SEQ_FLICKER_WEIGHT,
    config: TAAConfig = TAA_CONFIG,
) -> Task:
    """The `taa_seq` task: TAA fitted over whole sequences (module docstring).

    **Arguments:**

    - `warmup`: frames left out of the loss at the start of each sequence
      (default `TAA_SEQ_WARMUP`).
    - `flicker_weight`: weight of the flicker term, a number >= 0 (default
      `TAA_SEQ_FLICKER_WEIGHT`).
    - `config`: the `TAAConfig` it runs with. Fitted fields: `alpha` and
      `gamma` jointly; `alpha` alone for the min-max box, which has no width.

    **Returns:** a `Task` for `ssfx.fit.fit` and `ssfx.fit.load_frames`
    (diagnostics: the two terms and the input's flicker, `taa_seq_scores`).
    """
    check_int("warmup", warmup, minimum=0)
    flicker_weight = _check_weight("flicker_weight", flicker_weight)
    check_type("config", config, TAAConfig)
    fields = ("alpha",) if config.box == "minmax" else ("alpha", "gamma")
    return Task(
        name="taa_seq",
        summary=f"temporal antialiasing over whole sequences: MSE of the frames "
        f"after {warmup} + {flicker_weight:g} x flicker (static pixels) vs "
        "ref_taa.exr",
        params=TAAParams,
        config=config,
        run=taa_seq_run,
        inputs=taa_inputs,
        samples=functools.partial(
            taa_seq_samples, warmup=warmup, flicker_weight=flicker_weight
        ),
        fit_fields=fields,
        refs=("beauty", "taa"),
        diagnostics=functools.partial(_seq_diagnostics, warmup=warmup, config=config),
        unjittered=True,
    )


TAA_SEQ_TASK = taa_seq_task()
"""`taa_seq_task()` at its defaults."""
