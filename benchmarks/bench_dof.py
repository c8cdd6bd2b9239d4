"""Depth of field: forward, gradient and compile time of `ssfx.dof.dof`.

Two samplings: the exact dense gather (`DoFConfig(taps=None)`, cases `r8` and
`mip2.r8`) and the bounded-tap spiral (`DoFConfig(taps=48)`, the default;
cases `taps48` and `mip2.taps48`). The baseline of the exact gather's forward
cases is a plain box blur of the same radius (`2 R + 1` taps square,
separable, as static slices: the cheapest blur of that reach); that of the
spiral's is a plain gather of the same tap count (`baseline.spiral_48`: the
same 48 bilinear reads per pixel, read the same way, averaged with equal
weights), so the ratio is what the depth-aware near/far weights cost over the
reads. Each is timed in the same run at the same size. The baseline of every
gradient case is the effect's own forward pass.

The scene is the benchmark G-buffer (`benchmarks/_scenes.py`) with its albedo
as the colour; the lens is chosen per size so that the CoC spans the gather's
reach: focus at the median depth, aperture such that the largest CoC is 1.5
`max_radius_px` (clamped beyond, as in a real frame).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ssfx.dof import DoFConfig, DoFParams, dof

from . import _scenes
from ._gather import cotangent
from ._registry import Case, Context, benchmark

_RADIUS = 8
_TAPS = 48
_CONFIGS = (
    ("r8", DoFConfig(max_radius_px=_RADIUS, taps=None)),
    ("mip2.r8", DoFConfig(max_radius_px=_RADIUS, downsample=2, taps=None)),
    ("taps48", DoFConfig(max_radius_px=_RADIUS, taps=_TAPS)),
    ("mip2.taps48", DoFConfig(max_radius_px=_RADIUS, downsample=2, taps=_TAPS)),
)


def _inputs(ctx: Context, config: DoFConfig):
    cam, gb = _scenes.scene(ctx.width, ctx.height)
    color = jnp.asarray(gb.albedo) + 0.1
    z = np.asarray(gb.view_z)
    finite = z[np.isfinite(z)]
    focus = float(np.median(finite))
    spread = float(np.max(np.abs(1.0 / focus - 1.0 / finite)))
    reach = 1.5 * config.max_radius_px * config.downsample
    aperture = reach / (float(cam.focal_px) * spread)
    params = DoFParams(aperture_radius=aperture, focus_distance=focus)
    return cam, gb, color, params


def _box_blur(image, radius: int):
    """Separable box blur of side `2 radius + 1` by static slices (edge-clamped)."""
    h, w = image.shape[:2]
    p = jnp.pad(image, ((radius, radius), (0, 0), (0, 0)), mode="edge")
    rows = sum(p[i : i + h] for i in range(2 * radius + 1))
    p = jnp.pad(rows, ((0, 0), (radius, radius), (0, 0)), mode="edge")
    cols = sum(p[:, i : i + w] for i in range(2 * radius + 1))
    return cols / (2 * radius + 1) ** 2


@benchmark(
    f"dof.baseline.box_{_RADIUS}",
    config={"radius_px": _RADIUS, "taps": f"separable {2 * _RADIUS + 1}+"},
    description=f"plain separable box blur of radius {_RADIUS} (the baseline)",
)
def _baseline(ctx: Context) -> Case:
    _, gb = _scenes.scene(ctx.width, ctx.height)
    color = jnp.asarray(gb.albedo) + 0.1
    return Case(lambda c: _box_blur(c, _RADIUS), (color,))


def _spiral_gather(image, radius_px, taps: int):
    """Mean of `taps` bilinear reads per pixel on a golden-angle spiral of
    radius `radius_px <= _RADIUS + 1` (traced; one offset per tap for the frame, read
    as `dof`'s spiral reads: lerp of full rows in y, then of slices in x)."""
    h, w = image.shape[:2]
    pad = _RADIUS + 3  # radius_px <= _RADIUS + 1, plus the bilinear neighbour
    src = jnp.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    i = np.arange(taps)
    angle = i * np.pi * (3.0 - np.sqrt(5.0))
    xs = tuple(
        jnp.asarray(a, jnp.float32)
        for a in (np.cos(angle), np.sin(angle), np.sqrt((i + 0.5) / taps))
    )

    def tap(acc, x):
        cos_i, sin_i, u_i = x
        r = radius_px * u_i
        dy, dx = r * sin_i, r * cos_i
        fy, fx = jnp.floor(dy), jnp.floor(dx)
        y0, x0 = pad + fy.astype(jnp.int32), pad + fx.astype(jnp.int32)
        r_a = jax.lax.dynamic_slice_in_dim(src, y0, h, axis=0)
        r_b = jax.lax.dynamic_slice_in_dim(src, y0 + 1, h, axis=0)
        rows = r_a + (dy - fy) * (r_b - r_a)
        q_a = jax.lax.dynamic_slice_in_dim(rows, x0, w, axis=1)
        q_b = jax.lax.dynamic_slice_in_dim(rows, x0 + 1, w, axis=1)
        return acc + q_a + (dx - fx) * (q_b - q_a), None

    acc, _ = jax.lax.scan(tap, jnp.zeros_like(image), xs)
    return acc / taps


@benchmark(
    f"dof.baseline.spiral_{_TAPS}",
    config={"taps": _TAPS, "radius_px": _RADIUS + 0.5, "weights": "equal"},
    description=f"plain gather of {_TAPS} bilinear spiral taps (the baseline)",
)
def _spiral_baseline(ctx: Context) -> Case:
    _, gb = _scenes.scene(ctx.width, ctx.height)
    color = jnp.asarray(gb.albedo) + 0.1
    radius = jnp.float32(_RADIUS + 0.5)
    return Case(lambda c, r: _spiral_gather(c, r, _TAPS), (color, radius))


def _register(label: str, config: DoFConfig) -> None:
    half = config.max_radius_px + 1
    exact = config.taps is None
    info = {
        "max_radius_px": config.max_radius_px,
        "downsample": config.downsample,
        "taps": (2 * half + 1) ** 2 if exact else config.taps,
        "sampling": "exact" if exact else "spiral",
        "reach_px": config.max_radius_px * config.downsample,
        "loop": "scan over tap rows (checkpointed), scan along each row"
        if exact
        else "groups of 8 taps (checkpointed), pipelined scan over each group",
    }
    baseline = (
        f"dof.baseline.box_{_RADIUS}" if exact else f"dof.baseline.spiral_{_TAPS}"
    )

    @benchmark(
        f"dof.{label}",
        baseline=baseline,
        config=info,
        description=f"`dof` forward, {label}",
    )
    def _forward(ctx: Context) -> Case:
        cam, gb, color, params = _inputs(ctx, config)
        return Case(
            lambda g, m, c, p: dof(g, m, c, p, config=config),
            (gb, cam, color, params),
        )

    @benchmark(
        f"dof.{label}.grad",
        baseline=f"dof.{label}",
        config={**info, "wrt": "every Params field and the colour"},
        description="`dof` reverse-mode gradient (ratio: over its forward)",
    )
    def _grad(ctx: Context) -> Case:
        cam, gb, color, params = _inputs(ctx, config)
        ct = jnp.repeat(cotangent(ctx.shape)[..., None], 3, axis=-1)

        def loss(p, c, g, m, ct):
            return jnp.sum(ct * dof(g, m, c, p, config=config))

        return Case(jax.grad(loss, argnums=(0, 1)), (params, color, gb, cam, ct))


for _label, _config in _CONFIGS:
    _register(_label, _config)
