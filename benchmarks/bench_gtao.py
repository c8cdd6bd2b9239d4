"""GTAO: forward and gradient at two of XeGTAO's quality levels.

The baseline of every forward case is the floor of any screen-space AO with the
same number of depth reads: a bare `jnp.take` of `2 * slices * steps` taps per
pixel on the flattened depth map (indices from the pixel position plus fixed
per-tap offsets within the projected radius, clipped at the border), summed over
the tap axis. Everything GTAO does beyond reading depths (slice frames, sample
placement, the sub-pixel plane, horizons, the arc integral) shows as the ratio.
The baseline of every gradient case is GTAO's own forward pass, so that ratio
is the cost of the gradient over the forward pass.

Gradients are reverse mode, of `sum(ct * AV)` with a fixed random cotangent,
with respect to every Params field and the depth map. Params are XeGTAO's
defaults with `softness = 0.02` (the soft horizon costs the same as the hard
one; it is what a fit would use).

Every case above has GTAO's default denoiser (`GTAOConfig.denoise_passes`, 2
passes). Its cost is the pair `gtao.high.no_denoiser` (the estimator alone,
`denoise_passes=0`, baseline the same gather) and `gtao.high.denoiser` (the
default high config again, baseline `gtao.high.no_denoiser`: its ratio is
denoiser on over off, both timed in the same run); the same pair for the
gradient, `gtao.high.grad.no_denoiser` and `gtao.high.grad.denoiser`.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ssfx.ao import GTAOConfig, GTAOParams, gtao

from . import _scenes
from ._gather import cotangent, register_gather
from ._registry import Case, Context, benchmark

#: (level, config): XeGTAO's medium (2 slices x 2 steps, 8 taps a pixel) and
#: high (3 x 3, 18 taps; XeGTAO's default).
_LEVELS = tuple((level, GTAOConfig.quality(level)) for level in ("medium", "high"))
_PARAMS = GTAOParams(softness=0.02)


def _taps(config: GTAOConfig) -> int:
    return 2 * config.slices * config.steps


# -- baseline: a bare gather ------------------------------------------------------


for _taps_count in sorted({_taps(c) for _, c in _LEVELS}):
    register_gather("gtao", _taps_count)


# -- GTAO -------------------------------------------------------------------------


def _forward_case(config: GTAOConfig):
    """Setup of `gtao`'s forward pass at `config`."""

    def setup(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)
        return Case(lambda g, c, p: gtao(g, c, p, config=config), (gb, cam, _PARAMS))

    return setup


def _grad_case(config: GTAOConfig):
    """Setup of `gtao`'s reverse-mode gradient (every Params field and view_z)."""

    def setup(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)

        def loss(p, view_z, g, c, ct):
            g = eqx.tree_at(lambda b: b.view_z, g, view_z)
            return jnp.sum(ct * gtao(g, c, p, config=config))

        return Case(
            jax.grad(loss, argnums=(0, 1)),
            (_PARAMS, gb.view_z, gb, cam, cotangent(ctx.shape)),
        )

    return setup


def _register(level: str, config: GTAOConfig) -> None:
    taps = _taps(config)
    info = {
        "level": level,
        "slices": config.slices,
        "steps": config.steps,
        "taps": taps,
        "falloff": config.falloff,
        "loop": "fori_loop over steps; lax.map over strips of ~16k px",
    }

    benchmark(
        f"gtao.{level}",
        baseline=f"gtao.baseline.gather_{taps}",
        config=info,
        description=f"`gtao` forward, {taps} depth reads per pixel",
    )(_forward_case(config))
    benchmark(
        f"gtao.{level}.grad",
        baseline=f"gtao.{level}",
        config={**info, "wrt": "every Params field and view_z"},
        description="`gtao` reverse-mode gradient (ratio: over its forward)",
    )(_grad_case(config))


for _level, _config in _LEVELS:
    _register(_level, _config)


# -- the denoiser on and off -----------------------------------------------------


def _register_denoiser(level: str, config: GTAOConfig) -> None:
    taps = _taps(config)
    off = dataclasses.replace(config, denoise_passes=0)
    info = {
        "level": level,
        "slices": config.slices,
        "steps": config.steps,
        "taps": taps,
        "falloff": config.falloff,
    }

    on = {**info, "denoise_passes": config.denoise_passes}
    benchmark(
        f"gtao.{level}.no_denoiser",
        baseline=f"gtao.baseline.gather_{taps}",
        config={**info, "denoise_passes": 0},
        description=f"`gtao` forward without the denoiser, {taps} depth reads",
    )(_forward_case(off))
    benchmark(
        f"gtao.{level}.denoiser",
        baseline=f"gtao.{level}.no_denoiser",
        config=on,
        description="`gtao` forward with its default denoiser (ratio: over off)",
    )(_forward_case(config))
    benchmark(
        f"gtao.{level}.grad.no_denoiser",
        baseline=f"gtao.{level}.no_denoiser",
        config={**info, "denoise_passes": 0, "wrt": "every Params field and view_z"},
        description="`gtao` gradient without the denoiser (ratio: over its forward)",
    )(_grad_case(off))
    benchmark(
        f"gtao.{level}.grad.denoiser",
        baseline=f"gtao.{level}.grad.no_denoiser",
        config={**on, "wrt": "every Params field and view_z"},
        description="`gtao` gradient with the default denoiser (ratio: over off)",
    )(_grad_case(config))


_register_denoiser("high", GTAOConfig.quality("high"))
