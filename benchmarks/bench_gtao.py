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
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ssfx.ao._gtao import GTAOConfig, GTAOParams, gtao

from . import _scenes
from ._registry import Case, Context, benchmark

#: (level, config): XeGTAO's medium (2 slices x 2 steps, 8 taps a pixel) and
#: high (3 x 3, 18 taps; XeGTAO's default).
_LEVELS = tuple((level, GTAOConfig.quality(level)) for level in ("medium", "high"))
_PARAMS = GTAOParams(softness=0.02)


def _taps(config: GTAOConfig) -> int:
    return 2 * config.slices * config.steps


def _cotangent(shape, seed=1):
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape), jnp.float32)


# -- baseline: a bare gather ------------------------------------------------------


def _gather(flat, offsets, width, height):
    rows = jnp.arange(height, dtype=jnp.int32)[:, None, None]
    cols = jnp.arange(width, dtype=jnp.int32)[None, :, None]
    y = jnp.clip(rows + offsets[:, 1], 0, height - 1)
    x = jnp.clip(cols + offsets[:, 0], 0, width - 1)
    return jnp.sum(jnp.take(flat, y * width + x, mode="clip"), axis=-1)


def _register_gather(taps: int) -> None:
    @benchmark(
        f"gtao.baseline.gather_{taps}",
        config={"taps": taps, "layout": "(h, w, taps), tap axis last"},
        description=f"bare `jnp.take` of {taps} taps per pixel on the depth map",
    )
    def _setup(ctx: Context) -> Case:
        _, gb = _scenes.scene(ctx.width, ctx.height)
        rng = np.random.default_rng(0)
        # Offsets within ~20 px, the projected radius of the scene's contact
        # regions at 512 px (an argument: no closed-over constant).
        offsets = jnp.asarray(rng.integers(-20, 21, (taps, 2)), jnp.int32)
        flat = gb.finite_view_z().reshape(-1)
        return Case(
            lambda f, o: _gather(f, o, ctx.width, ctx.height),
            (flat, offsets),
        )


for _taps_count in sorted({_taps(c) for _, c in _LEVELS}):
    _register_gather(_taps_count)


# -- GTAO -------------------------------------------------------------------------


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

    @benchmark(
        f"gtao.{level}",
        baseline=f"gtao.baseline.gather_{taps}",
        config=info,
        description=f"`gtao` forward, {taps} depth reads per pixel",
    )
    def _forward(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)
        return Case(lambda g, c, p: gtao(g, c, p, config=config), (gb, cam, _PARAMS))

    @benchmark(
        f"gtao.{level}.grad",
        baseline=f"gtao.{level}",
        config={**info, "wrt": "every Params field and view_z"},
        description="`gtao` reverse-mode gradient (ratio: over its forward)",
    )
    def _grad(ctx: Context) -> Case:
        cam, gb = _scenes.scene(ctx.width, ctx.height)

        def loss(p, view_z, g, c, ct):
            g = eqx.tree_at(lambda b: b.view_z, g, view_z)
            return jnp.sum(ct * gtao(g, c, p, config=config))

        return Case(
            jax.grad(loss, argnums=(0, 1)),
            (_PARAMS, gb.view_z, gb, cam, _cotangent(ctx.shape)),
        )


for _level, _config in _LEVELS:
    _register(_level, _config)
