"""The gather floor that the AO benchmarks compare against, and shared helpers."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import _scenes
from ._registry import Case, Context, benchmark


def cotangent(shape, seed=1):
    """A fixed random cotangent for gradient benchmarks."""
    return jnp.asarray(np.random.default_rng(seed).standard_normal(shape), jnp.float32)


def _gather(flat, offsets, width, height):
    rows = jnp.arange(height, dtype=jnp.int32)[:, None, None]
    cols = jnp.arange(width, dtype=jnp.int32)[None, :, None]
    y = jnp.clip(rows + offsets[:, 1], 0, height - 1)
    x = jnp.clip(cols + offsets[:, 0], 0, width - 1)
    return jnp.sum(jnp.take(flat, y * width + x, mode="clip"), axis=-1)


def register_gather(prefix: str, taps: int) -> None:
    """Register `<prefix>.baseline.gather_<taps>`: a bare `jnp.take` of `taps`."""

    @benchmark(
        f"{prefix}.baseline.gather_{taps}",
        config={"taps": taps, "layout": "(h, w, taps), tap axis last"},
        description=f"bare `jnp.take` of {taps} taps per pixel on the depth map",
    )
    def _setup(ctx: Context) -> Case:
        _, gb = _scenes.scene(ctx.width, ctx.height)
        rng = np.random.default_rng(0)
        # Offsets within ~20 px, the projected radius of the scene's contact
        # regions at 512 px (passed as an argument: no closed-over constant).
        offsets = jnp.asarray(rng.integers(-20, 21, (taps, 2)), jnp.int32)
        flat = gb.finite_view_z().reshape(-1)
        return Case(
            lambda f, o: _gather(f, o, ctx.width, ctx.height),
            (flat, offsets),
        )
