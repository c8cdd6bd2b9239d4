"""SSAO, HBAO and GTAO as fitting tasks against ray-traced ambient visibility.

A frame folder rendered with `ssfx render SCENE --refs beauty,ao` holds the
G-buffer and `ref_ao.exr`, the ray-traced AV at one or more radii
(`data_gen/ao.py`). Each radius is one `Sample`: the effect runs with the
reference's radius and is compared with its AV on every non-sky pixel.

Because one fit spans several reference radii, the tasks read `radius` as a
*ratio* to the reference radius (default 1: the effect searches exactly the
reference's radius; a fitted 1.3 means "search 1.3 R"). That makes a fitted
value meaningful for any radius, the way XeGTAO's `radius_multiplier` is
(for GTAO, which has that multiplier, the ratio stays 1 and the multiplier
is fitted, as XeGTAO did).
"""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..fit._task import Sample, Task
from ._gtao import GTAOParams, gtao
from ._hbao import HBAOParams, hbao
from ._ssao import SSAOParams, ssao


def _radius_label(radius: float) -> str:
    return f"r{radius:g}"


def _layer(radius: float, kind: str) -> str:
    """`data_gen.ao.layer_names`' channel-layer name, e.g. `av_r0p25`."""
    text = f"{radius:.6g}".replace(".", "p")
    if "p" not in text:
        text += "p0"
    return f"{kind}_r{text}"


def load_ao_frame(folder: Path) -> dict[str, Sample]:
    """One `Sample` per reference radius of a frame folder, labelled `r0.5`."""
    from ..io import exr_info, read_gbuffer, read_layers

    folder = Path(folder)
    ref = folder / "ref_ao.exr"
    if not ref.is_file():
        raise ValueError(
            f"{folder}: no ref_ao.exr (render the frame with `ssfx render SCENE "
            "--refs beauty,ao`)"
        )
    gbuffer, camera = read_gbuffer(folder / "gbuffer.exr")
    attrs = exr_info(ref)["attributes"]
    if "data_gen.aoRadii" not in attrs:
        raise ValueError(f"{ref}: not an AO reference (no data_gen.aoRadii)")
    radii = [float(r) for r in str(attrs["data_gen.aoRadii"]).split(",")]
    layers = read_layers(ref)
    weight = jnp.asarray(~np.asarray(gbuffer.sky), jnp.float32)
    out = {}
    for r in radii:
        name = _layer(r, "av")
        if name not in layers:
            raise ValueError(f"{ref}: layer {name!r} of radius {r} is missing")
        target = jnp.asarray(layers[name], jnp.float32)
        inputs = (gbuffer, camera, jnp.asarray(r, jnp.float32))
        out[_radius_label(r)] = Sample(inputs, target, weight)
    return out


def _scaled(params, radius_ref):
    return eqx.tree_at(lambda p: p.radius, params, params.radius * radius_ref)


def _apply(effect):
    def apply(params, inputs, key):
        gbuffer, camera, radius_ref = inputs
        return effect(gbuffer, camera, _scaled(params, radius_ref), key=key)

    apply.__name__ = effect.__name__
    return apply


SSAO_TASK = Task(
    name="ssao",
    summary="SSAO vs ray-traced ambient visibility (radius as a ratio to R)",
    params=lambda: SSAOParams(radius=1.0),
    fit_fields=("radius", "bias", "intensity"),
    refs=("beauty", "ao"),
    load=load_ao_frame,
    apply=_apply(ssao),
    tonemap=None,
)

HBAO_TASK = Task(
    name="hbao",
    summary="HBAO vs ray-traced ambient visibility (radius as a ratio to R)",
    params=lambda: HBAOParams(radius=1.0),
    fit_fields=("radius", "angle_bias", "power"),
    refs=("beauty", "ao"),
    load=load_ao_frame,
    apply=_apply(hbao),
    tonemap=None,
)

GTAO_TASK = Task(
    name="gtao",
    summary="GTAO vs ray-traced ambient visibility (XeGTAO's tuned parameters)",
    params=lambda: GTAOParams(radius=1.0),
    fit_fields=(
        "radius_multiplier",
        "falloff_range",
        "sample_distribution_power",
        "final_power",
    ),
    refs=("beauty", "ao"),
    load=load_ao_frame,
    apply=_apply(gtao),
    tonemap=None,
)
