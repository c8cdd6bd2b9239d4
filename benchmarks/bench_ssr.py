"""SSR: forward and gradient of the linear DDA march, mirror and glossy.

The scene is `ssfx.ssr.mirror_wall_scene` (a mirror floor facing a textured
wall; most floor rays hit the wall on screen, some leave it) at the run's
size. The baseline of every forward case is the floor of any march with the
same number of depth reads: a bare `jnp.take` of `steps` taps per pixel
(`ssr.baseline.gather_<steps>`); the march reads three tables per step (depth
and the two plane slopes), refines, and reads colour and normal at the hit.
The Hi-Z case's baseline is the linear march of equal quality
(`_EQUAL_QUALITY`).
Gradients are reverse mode, of `sum(ct * radiance) + sum(ct * confidence)`,
with respect to every Params field, the depth map and the colour buffer, in
both of `SSRConfig.gradient`'s modes: `ssr.<case>.grad_unrolled` (autodiff
through the march, a `lax.scan` with a checkpointed body: XLA's temp size
grows with the per-step carry) against the case's forward pass, and
`ssr.<case>.grad` (the implicit gradient, the default: nothing of the march
is differentiated) against `grad_unrolled`, so its ratio is after / before.
Compare 16, 64 and 256 steps.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from ssfx.ssr import SSRConfig, SSRParams, mirror_wall_scene, ssr

from ._gather import cotangent, register_gather
from ._registry import Case, Context, benchmark

_PARAMS = SSRParams()
#: (name, config): the mirror march at 16, 64 and 256 steps, and 4 glossy rays.
_CASES = (
    ("linear.s16", SSRConfig(steps=16, refine_steps=4, rays=1)),
    ("linear.s64", SSRConfig(steps=64, refine_steps=4, rays=1)),
    ("linear.s256", SSRConfig(steps=256, refine_steps=4, rays=1)),
    ("glossy4.s64", SSRConfig(steps=64, refine_steps=4, rays=4)),
    ("hiz.s48", SSRConfig(steps=48, refine_steps=4, rays=1, traversal="hiz")),
    ("linear.s512", SSRConfig(steps=512, refine_steps=4, rays=1)),
)
#: Forward only (a 512-step gradient adds a minute to a quick run).
_NO_GRAD = ("linear.s512",)
#: Hi-Z against the linear march at equal quality: on this scene at 512x512,
#: 48 Hi-Z iterations and 512 linear steps give the same mean error against
#: the exact reflection on the floor (0.076 and 0.075; 256 linear steps:
#: 0.354, rays run out of steps), so `ssr.hiz.s48` is compared with
#: `ssr.linear.s512`.
_EQUAL_QUALITY = {"hiz.s48": "ssr.linear.s512"}


@functools.cache
def _scene(width: int, height: int, roughness: float):
    return mirror_wall_scene(width, height, roughness=roughness)


for _steps in sorted({c.steps for _, c in _CASES if c.traversal == "linear"}):
    register_gather("ssr", _steps)


def _register(name: str, config: SSRConfig) -> None:
    roughness = 0.2 if config.rays > 1 else 0.0
    info = {
        "steps": config.steps,
        "refine_steps": config.refine_steps,
        "rays": config.rays,
        "floor_roughness": roughness,
        "traversal": config.traversal,
        "loop": "lax.scan over steps (jax.checkpoint on the body when unrolled)",
    }

    @benchmark(
        f"ssr.{name}",
        baseline=_EQUAL_QUALITY.get(name, f"ssr.baseline.gather_{config.steps}"),
        config=info,
        description=f"`ssr` forward, {config.steps} steps x {config.rays} ray(s)",
    )
    def _forward(ctx: Context) -> Case:
        s = _scene(ctx.width, ctx.height, roughness)
        return Case(
            lambda g, c, col, p: ssr(g, c, col, p, config=config),
            (s.gbuffer, s.camera, s.color, _PARAMS),
        )

    if name in _NO_GRAD:
        return

    for mode, suffix, baseline in (
        ("unrolled", "grad_unrolled", f"ssr.{name}"),
        ("implicit", "grad", f"ssr.{name}.grad_unrolled"),
    ):
        _register_grad(name, config, roughness, info, mode, suffix, baseline)


def _register_grad(name, config, roughness, info, mode, suffix, baseline):
    config = dataclasses.replace(config, gradient=mode)

    @benchmark(
        f"ssr.{name}.{suffix}",
        baseline=baseline,
        config={**info, "gradient": mode, "wrt": "every Params field, view_z, color"},
        description=f"`ssr` reverse-mode gradient, `gradient={mode!r}` "
        f"(ratio: over {baseline})",
    )
    def _grad(ctx: Context) -> Case:
        s = _scene(ctx.width, ctx.height, roughness)

        def loss(p, view_z, color, g, c, ct):
            g = eqx.tree_at(lambda b: b.view_z, g, view_z)
            out = ssr(g, c, color, p, config=config)
            return jnp.sum(ct[..., None] * out.radiance) + jnp.sum(ct * out.confidence)

        return Case(
            jax.grad(loss, argnums=(0, 1, 2)),
            (
                _PARAMS,
                s.gbuffer.finite_view_z(),
                s.color,
                s.gbuffer,
                s.camera,
                cotangent(ctx.shape),
            ),
        )


for _name, _config in _CASES:
    _register(_name, _config)
