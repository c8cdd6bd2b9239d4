"""The `mlaa` and `taa` fitting tasks: `data_gen` frame folders as Samples.

Frame folders come from `ssfx render SCENE --refs beauty,aa` (MLAA) or
`--refs beauty,taa` (TAA; `camera_path` renders its 8 frames by default):

- `ref_aa.exr`: top-level `R, G, B` the aliased point samples of the frame's
  (jittered) camera, layer `supersampled` its box-filtered image;
- `ref_taa.exr`: the box-filtered image of the same pose without jitter.

`mlaa`: one Sample per frame, input the aliased image and the G-buffer,
target the supersampled image of the same camera.

`taa`: a Sample is a window of `TAA_WINDOW` consecutive frames ending at the
folder's frame (frames `k - 7 .. k` of the same scene folder), run from an
empty history; the prediction is the last frame's output, the target its
unjittered supersampled image. Frames with fewer than `TAA_WINDOW - 1`
predecessors give no Sample. The motion vectors come from the G-buffers'
depths and cameras (`TAAFrame.from_gbuffer`).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from ..fit._task import Sample, Task
from ._metrics import flicker, static_mask
from ._mlaa import MLAAConfig, MLAAParams, mlaa
from ._taa import TAAConfig, TAAFrame, TAAParams, taa_sequence

#: Frames per TAA Sample: the 8 frames of the built-in `camera_path` (with
#: alpha = 0.1 the first frame still weighs 0.9^7 = 48% of the history after 8,
#: so longer windows say more about the steady state; 8 is what one render gives).
TAA_WINDOW = 8

#: The `ref_aa.exr` layer with the box-filtered image (`data_gen.aa`).
SUPERSAMPLED_LAYER = "supersampled"

MLAA_CONFIG = MLAAConfig()
TAA_CONFIG = TAAConfig()


def _need(folder: Path, name: str, refs: str) -> Path:
    path = folder / name
    if not path.exists():
        raise ValueError(
            f"{folder}: no {name} (render it with `ssfx render SCENE --refs {refs}`)"
        )
    return path


def load_mlaa(folder: str | Path) -> list[Sample]:
    """One MLAA Sample from a frame folder with `ref_aa.exr`."""
    from ..io import read_gbuffer, read_image

    folder = Path(folder)
    path = _need(folder, "ref_aa.exr", "beauty,aa")
    gbuffer, _ = read_gbuffer(_need(folder, "gbuffer.exr", "beauty,aa"))
    aliased = jnp.asarray(read_image(path))
    target = jnp.asarray(read_image(path, layer=SUPERSAMPLED_LAYER))
    inputs = {"image": aliased, "gbuffer": gbuffer}
    return [Sample(inputs, target, jnp.ones(target.shape[:2], jnp.float32))]


def apply_mlaa(params: MLAAParams, inputs, key=None):
    """`mlaa` at the task's config (deterministic: `key` is unused)."""
    del key
    return mlaa(inputs["image"], params, gbuffer=inputs["gbuffer"], config=MLAA_CONFIG)


def _frame_index(folder: Path) -> int:
    meta = folder / "meta.json"
    if meta.exists():
        try:
            return int(json.loads(meta.read_text())["frame"])
        except (ValueError, KeyError, TypeError):
            pass
    try:
        return int(folder.name.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        raise ValueError(
            f"{folder}: not a frame folder (expected frame_NNNN with meta.json)"
        ) from None


def load_taa_sequence(folders: list[str | Path]) -> tuple[TAAFrame, jax.Array]:
    """Consecutive frame folders as a stacked `TAAFrame` and their targets.

    **Returns:** `(frames, targets)`: frames with a leading axis `n`, targets
    `(n, h, w, 3)`, the unjittered supersampled images (`ref_taa.exr`).

    **Raises:** `ValueError` naming a folder with a missing file or a size
    different from the first.
    """
    from ..io import read_gbuffer, read_image

    frames, targets, previous, shape = [], [], None, None
    for folder in map(Path, folders):
        gbuffer, camera = read_gbuffer(_need(folder, "gbuffer.exr", "beauty,taa"))
        if shape is not None and camera.shape != shape:
            raise ValueError(
                f"{folder}: frame is {camera.shape} (height, width) but the sequence "
                f"started at {shape}: every frame of a sequence must have one size"
            )
        shape = camera.shape
        color = jnp.asarray(read_image(_need(folder, "ref_aa.exr", "beauty,taa")))
        targets.append(
            jnp.asarray(read_image(_need(folder, "ref_taa.exr", "beauty,taa")))
        )
        frames.append(TAAFrame.from_gbuffer(color, gbuffer, camera, previous))
        previous = camera
    if not frames:
        raise ValueError("`folders` must name at least one frame folder")
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *frames)
    return stacked, jnp.stack(targets)


def load_taa(folder: str | Path) -> list[Sample]:
    """The TAA Sample of the window ending at `folder` (none for early frames)."""
    folder = Path(folder)
    index = _frame_index(folder)
    if index < TAA_WINDOW - 1:
        return []
    window = [
        folder.parent / f"frame_{i:04d}"
        for i in range(index - TAA_WINDOW + 1, index + 1)
    ]
    for f in window:
        if not f.is_dir():
            raise ValueError(
                f"{folder}: the TAA window needs {f.name} next to it (render the "
                f"scene with --frames {index + 1} or more)"
            )
    frames, targets = load_taa_sequence(window)
    target = targets[-1]
    # The window's references ride along for the flicker diagnostic (its
    # static mask); the effect itself reads only the frames.
    inputs = (frames, targets)
    return [Sample(inputs, target, jnp.ones(target.shape[:2], jnp.float32))]


def apply_taa(params: TAAParams, inputs, key=None):
    """The last output of `taa_sequence` over the window (`key` is unused)."""
    del key
    frames, _ = inputs
    outputs, _ = taa_sequence(frames, params, config=TAA_CONFIG)
    return outputs[-1]


def taa_flicker(params: TAAParams, inputs, key=None) -> dict:
    """Flicker of the TAA outputs over the window, in the references' static region.

    Reported next to the per-frame error: a TAA fitted to the last frame alone
    can trade ghosting for flicker (see `ssfx.aa.flicker`). `flicker_input` is
    the aliased input's own flicker in the same region, for scale.
    """
    del key
    frames, targets = inputs
    outputs, _ = taa_sequence(frames, params, config=TAA_CONFIG)
    mask = static_mask(targets)
    return {
        "flicker": flicker(outputs, mask=mask),
        "flicker_input": flicker(frames.color, mask=mask),
    }


MLAA_TASK = Task(
    name="mlaa",
    summary="morphological antialiasing vs the supersampled image (ref_aa.exr)",
    params=MLAAParams,
    fit_fields=("color_threshold", "depth_threshold", "normal_threshold", "strength"),
    refs=("beauty", "aa"),
    load=load_mlaa,
    apply=apply_mlaa,
)

TAA_TASK = Task(
    name="taa",
    summary=f"temporal antialiasing over {TAA_WINDOW}-frame windows vs the "
    "unjittered supersampled image (ref_taa.exr)",
    params=TAAParams,
    fit_fields=("alpha", "gamma", "depth_threshold", "normal_threshold"),
    refs=("beauty", "taa"),
    load=load_taa,
    apply=apply_taa,
    diagnostics=taa_flicker,
)
