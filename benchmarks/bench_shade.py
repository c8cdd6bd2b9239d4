"""Deferred shading with many lights: brute force vs tiled vs clustered culling.

The scene is the benchmark G-buffer (`benchmarks/_scenes.py`: a ground plane
to the horizon and two spheres) with its three materials shaded as diffuse
(ground), rough plastic and rough conductor (the spheres). `n` point lights
(16, 256, 4096) are scattered uniformly in the box `[-3, 3] x [0.05, 1.5] x
[-4, 2]` around the spheres, each bounded (`Lights.radius`) so that about 16
light volumes overlap at a point of the box whatever `n` (radius `(16 V /
(4/3 pi n))^(1/3)`, `V` the box's volume): the many-lights regime, where
culling pays. One directional light is shaded at every pixel in all three.

The baseline of the tiled and clustered cases is the brute-force sum of the
same lights at the same size (every light at every pixel, one light per
step), timed in the same run, so the ratio is culling's speed-up (below 1 is
faster). The list capacity (`max_lights`) is the largest count any tile or
cluster holds for that light set, rounded up to a multiple of 8, as a
renderer would size its light lists; the capacities are in the case's
`config`. Forward passes only.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from ssfx import shade as S

from . import _scenes
from ._registry import Case, Context, benchmark

COUNTS = (16, 256, 4096)
_BOX_LO = np.array([-3.0, 0.05, -4.0])
_BOX_HI = np.array([3.0, 1.5, 2.0])
#: Light volumes overlapping at a point of the box.
_OVERLAP = 16
_TILE = 16
_SLICES = 16


@functools.cache
def _materials() -> S.Materials:
    return S.Materials.create(
        [
            {"model": "none"},
            {"model": "diffuse"},
            {"model": "roughplastic", "alpha": 0.3, "eta": 1.49},
            {
                "model": "roughconductor",
                "eta": [0.2, 0.92, 1.1],
                "k": [3.9, 2.45, 2.14],
            },
        ]
    )


@functools.cache
def _lights(n: int) -> S.Lights:
    rng = np.random.default_rng(n)
    volume = float(np.prod(_BOX_HI - _BOX_LO))
    radius = (_OVERLAP * volume / (4.0 / 3.0 * np.pi * n)) ** (1.0 / 3.0)
    points = [
        {
            "position": rng.uniform(_BOX_LO, _BOX_HI),
            "intensity": rng.uniform(0.2, 1.0, 3) * radius**2,
            "radius": radius,
        }
        for _ in range(n)
    ]
    sun = [{"direction": [0.3, -1.0, 0.2], "irradiance": [0.3, 0.3, 0.3]}]
    return S.Lights.create(points=points, suns=sun)


def _capacity(ctx: Context, n: int, culling: str) -> int:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    probe = S.ShadeConfig(
        culling=culling, tile_px=_TILE, depth_slices=_SLICES, max_lights=n
    )
    counts = np.asarray(S.light_lists(gb, cam, _lights(n), probe).count)
    return max(8, int(-(-counts.max() // 8) * 8))


def _case(ctx: Context, n: int, culling: str) -> Case:
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    lights, mats = _lights(n), _materials()
    capacity = 1 if culling == "none" else _capacity(ctx, n, culling)
    config = S.ShadeConfig(
        culling=culling, tile_px=_TILE, depth_slices=_SLICES, max_lights=capacity
    )

    def run(g, lt):
        return S.shade(g, cam, lt, mats, config=config)

    def info():
        if culling == "none":
            return {"lights": n, "radius": float(lights.radius[0])}
        counts = np.asarray(S.light_lists(gb, cam, lights, config).count)
        return {
            "lights": n,
            "radius": float(lights.radius[0]),
            "max_lights": capacity,
            "mean_list_length": float(jnp.mean(jnp.asarray(counts))),
        }

    return Case(run, (gb, lights), info=info)


for _n in COUNTS:
    benchmark(
        f"shade.brute.{_n}",
        config={"lights": _n, "culling": "none"},
        description=f"{_n} bounded point lights, every light at every pixel (baseline)",
    )(functools.partial(_case, n=_n, culling="none"))
    for _culling in ("tiled", "clustered"):
        benchmark(
            f"shade.{_culling}.{_n}",
            config={
                "lights": _n,
                "culling": _culling,
                "tile_px": _TILE,
                "depth_slices": _SLICES if _culling == "clustered" else None,
            },
            baseline=f"shade.brute.{_n}",
            description=f"{_n} bounded point lights, {_culling} culling",
        )(functools.partial(_case, n=_n, culling=_culling))
