"""The composed frame: every stage at once, against its direct-light stage.

The benchmark G-buffer (`benchmarks/_scenes.py`: a ground plane and two
spheres) with the materials of `bench_shade` (diffuse ground, rough plastic
and rough copper spheres), four point lights, a directional light and a
constant environment, no shadow maps (the synthetic scene has none).
`frame.compose` runs the direct light, GTAO (3 slices x 3 steps, two
denoiser passes), the ambient term and SSR (64 linear steps, one ray) over
the lit buffer; its baseline `frame.direct` is the direct light of the same
lights alone (`ssfx.frame.direct_light`), timed in the same run, so the ratio
is what the screen-space stages cost on top of shading. The reflection
weight (`reflection_weight`: once per frame, depends on the G-buffer only)
is `frame.reflection_weight`'s, against the same baseline. Forward passes.
"""

from __future__ import annotations

import functools

from ssfx import frame as F, shade as S

from . import _scenes
from ._registry import Case, Context, benchmark
from .bench_shade import _materials

_RECORDS = (
    {"id": 1, "shading": {"model": "diffuse"}},
    {"id": 2, "shading": {"model": "roughplastic", "alpha": 0.3, "eta": 1.49}},
    {"id": 3, "shading": {"model": "roughconductor", "alpha": 0.05,
                          "eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14]}},
)  # fmt: skip


@functools.cache
def _lights() -> S.Lights:
    points = [
        {"position": p, "intensity": [2.0, 1.8, 1.6]}
        for p in ((-1.5, 1.2, 1.0), (1.8, 0.9, 1.5), (0.5, 2.0, -1.5), (-0.5, 0.4, 2))
    ]
    sun = [{"direction": [0.3, -1.0, 0.2], "irradiance": [0.6, 0.6, 0.6]}]
    return S.Lights.create(points=points, suns=sun, environment=[0.3, 0.35, 0.4])


def _inputs(ctx: Context) -> F.FrameInputs:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    table = F.Reflectance.from_records(list(_RECORDS))
    return F.FrameInputs(
        gbuffer=gb,
        camera=cam,
        lights=_lights(),
        materials=_materials(),
        shadow_maps=(None,) * 5,
        reflection_weight=F.reflection_weight(gb, cam, table),
    )


@benchmark("frame.direct", description="direct light of 5 lights (baseline)")
def _direct(ctx: Context) -> Case:
    inputs = _inputs(ctx)
    return Case(lambda x: F.direct_light(x, F.FrameParams()), (inputs,))


@benchmark(
    "frame.compose",
    baseline="frame.direct",
    config={"gtao": "3x3, 2 denoise passes", "ssr": "64 linear steps, 1 ray"},
    description="direct light + GTAO ambient + SSR reflections",
)
def _compose(ctx: Context) -> Case:
    inputs = _inputs(ctx)
    return Case(lambda x: F.compose(x, F.FrameParams()).image, (inputs,))


@benchmark(
    "frame.reflection_weight",
    baseline="frame.direct",
    description="the specular lobes' directional albedo (24x24 nodes a pixel)",
)
def _weight(ctx: Context) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    table = F.Reflectance.from_records(list(_RECORDS))
    return Case(lambda g: F.reflection_weight(g, cam, table), (gb,))
