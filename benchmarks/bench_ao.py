"""Ambient occlusion: SSAO, HBAO and SAO, forward and gradient, two quality levels.

The baseline of every forward case is the floor of any screen-space AO with the
same tap count: a bare `jnp.take` of that many taps per pixel on the flattened
depth map (indices from the pixel position plus fixed per-tap offsets within
the projected radius, clipped at the border), summed over the tap axis, which
is the last axis (on XLA:CPU a reduction over a leading tap axis is ~100x
slower: docs/benchmarks.md). Everything an effect does beyond that
(placing samples, projecting them, the depth test, the falloff, the blur) shows
as the ratio. The baseline of every gradient case is the effect's own forward
pass, so that ratio is the cost of the gradient over the forward pass.

Gradients are reverse mode, of `sum(ct * AV)` with a fixed random cotangent,
with respect to every Params field and the depth map.

HBAO's march has a hand-written backward pass
(`HBAOConfig(gradient="hand-written")`); `ao.hbao.steps<N>.grad` time it at
several step counts (4 directions, blur on) and
`ao.hbao.steps<N>.grad_autodiff` time JAX's own gradient of the same forward
pass (the default) in the same run, with the `steps<N>` forward pass as the
baseline of both.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ssfx.ao import (
    HBAOConfig,
    HBAOParams,
    SAOConfig,
    SAOParams,
    SSAOConfig,
    SSAOParams,
    hbao,
    sao,
    ssao,
)

from . import _scenes
from ._gather import cotangent, register_gather
from ._registry import Case, Context, benchmark

#: Quality levels: (name, config, taps per pixel).
#: SSAO: 8 and 16 samples, Crysis's range ("8 to 16", Mittring 2007).
#: HBAO: 4 x 4 and 8 x 4 (directions x steps); 8 x 4 is the HBAOConfig default.
_SSAO_LEVELS = (
    ("low", SSAOConfig(samples=8), 8),
    ("high", SSAOConfig(samples=16), 16),
)
_HBAO_LEVELS = (
    ("low", HBAOConfig(directions=4, steps=4), 16),
    ("high", HBAOConfig(directions=8, steps=4), 32),
)
#: HBAO step counts of the gradient-vs-steps cases (4 directions each).
_HBAO_STEPS = (2, 4, 8, 16)
#: SAO: 8 and 11 spiral taps (11 is the SAOConfig default, the reference
#: shader's `NUM_SAMPLES`), and 11 taps without the depth pyramid
#: (`mip_levels=0`): what reading coarse levels costs or saves here.
_SAO_LEVELS = (
    ("low", SAOConfig(samples=8), 8),
    ("high", SAOConfig(), 11),
    ("high_mip0", SAOConfig(mip_levels=0), 11),
)
_TAPS = sorted(
    {t for _, _, t in _SSAO_LEVELS + _HBAO_LEVELS + _SAO_LEVELS}
    | {4 * s for s in _HBAO_STEPS}
)


# -- baseline: a bare gather ------------------------------------------------------


for _taps in _TAPS:
    register_gather("ao", _taps)


# -- effects ----------------------------------------------------------------------


def _register(effect, name, params, level, config, taps) -> None:
    info = {"level": level, "taps": taps, **_config_dict(config)}

    @benchmark(
        f"ao.{name}.{level}",
        baseline=f"ao.baseline.gather_{taps}",
        config=info,
        description=f"`{name}` forward, {taps} taps per pixel",
    )
    def _forward(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)
        return Case(lambda g, c, p: effect(g, c, p, config=config), (gb, cam, params))

    @benchmark(
        f"ao.{name}.{level}.grad",
        baseline=f"ao.{name}.{level}",
        config={**info, "wrt": "every Params field and view_z"},
        description=f"`{name}` reverse-mode gradient (ratio: over its forward)",
    )
    def _grad(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)

        def loss(p, view_z, g, c, ct):
            g = eqx.tree_at(lambda b: b.view_z, g, view_z)
            return jnp.sum(ct * effect(g, c, p, config=config))

        return Case(
            jax.grad(loss, argnums=(0, 1)),
            (params, gb.view_z, gb, cam, cotangent(ctx.shape)),
        )


def _config_dict(config) -> dict:
    return {
        f: getattr(config, f)
        for f in (
            "samples",
            "variant",
            "directions",
            "steps",
            "falloff",
            "turns",
            "mip_levels",
        )
        if hasattr(config, f)
    } | {"blur_passes": config.blur_passes}


for _level, _config, _taps in _SSAO_LEVELS:
    _register(ssao, "ssao", SSAOParams(), _level, _config, _taps)
for _level, _config, _taps in _HBAO_LEVELS:
    _register(hbao, "hbao", HBAOParams(), _level, _config, _taps)
for _level, _config, _taps in _SAO_LEVELS:
    _register(sao, "sao", SAOParams(), _level, _config, _taps)


# -- HBAO's gradient against its step count ---------------------------------------


def _register_hbao_steps(steps: int) -> None:
    config = HBAOConfig(directions=4, steps=steps)
    info = {"taps": 4 * steps, **_config_dict(config)}
    configs = {
        "grad": HBAOConfig(directions=4, steps=steps, gradient="hand-written"),
        "grad_autodiff": config,
    }
    forward = f"ao.hbao.steps{steps}"

    @benchmark(
        forward,
        baseline=f"ao.baseline.gather_{4 * steps}",
        config=info,
        description=f"`hbao` forward, 4 directions x {steps} steps",
    )
    def _forward(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)
        params = HBAOParams()
        return Case(lambda g, c, p: hbao(g, c, p, config=config), (gb, cam, params))

    for suffix, what in (
        ("grad", "hand-written backward pass"),
        ("grad_autodiff", "JAX's gradient of the checkpointed loop"),
    ):

        @benchmark(
            f"{forward}.{suffix}",
            baseline=forward,
            config={**info, "wrt": "every Params field and view_z", "vjp": what},
            description=f"`hbao` gradient, {what} (ratio: over its forward)",
        )
        def _grad(ctx: Context, config=configs[suffix]) -> Case:
            cam, gb = _scenes.scene(ctx.width, ctx.height)

            def loss(p, view_z, g, c, ct):
                g = eqx.tree_at(lambda b: b.view_z, g, view_z)
                return jnp.sum(ct * hbao(g, c, p, config=config))

            return Case(
                jax.grad(loss, argnums=(0, 1)),
                (HBAOParams(), gb.view_z, gb, cam, cotangent(ctx.shape)),
            )


for _steps in _HBAO_STEPS:
    _register_hbao_steps(_steps)
