"""Morphological antialiasing (MLAA) as a differentiable post-process.

The three passes of Jimenez et al. 2011 (the GPU form of Reshetov 2009), on
an aliased image of point samples:

1. **Edge detection.** An edge separates two neighbouring pixels when their
   perceptual luma differs by more than `color_threshold` (SMAA's luma edges),
   and, as the lecture proposes for deferred shading, when the G-buffer shows
   a depth discontinuity (relative `view_z` difference above
   `depth_threshold`) or a crease (`1 - dot(n, n')` above `normal_threshold`);
   `MLAAConfig.edges` picks the sources. Each edge is stored once: `top[i, j]`
   between pixels `(i-1, j)` and `(i, j)`, `left[i, j]` between `(i, j-1)` and
   `(i, j)`.
2. **Pattern search and classification.** From every pixel on a horizontal
   edge, the edge is followed to the left and right for at most
   `search_steps` pixels (a static setting, SMAA's `MAX_SEARCH_STEPS`); at each
   end, the crossing edge says whether the silhouette steps up (into the row
   above, height `+1/2`), down (`-1/2`) or not at all (0). The two ends give
   the shape: L (one crossing), Z (opposite crossings), U (equal crossings).
   Vertical edges are the same on the transposed image.
3. **Coverage and blending.** The silhouette is re-vectorised as a polyline
   from the left end at its height to the centre of the edge segment at
   height 0 and on to the right end at its height (a Z becomes one straight
   line, an L a line over its half, a U two lines: Jimenez et al.'s area
   texture). The area between this line and the edge within a pixel is the
   fraction of that pixel covered by the colour from across the edge, and the
   pixel is blended toward its neighbour by it.

**Relaxation (so that the thresholds have a gradient).** Edge tests are
logistic steps `sigmoid((d - threshold) / (edge_softness * threshold))`: an
edge *probability* `e` in (0, 1). The search then follows the expected walk:
the left end lies `k` pixels away with probability
`prod_{m<=k} e(j-m) * (1 - e(j-k-1))`, so the expected length is
`sum_k prod_{m<=k} e(j-m)` and the expected end height the crossing heights
weighted by these probabilities. The area is evaluated at the expected
lengths and heights and weighted by the pixel's own edge probability. With
hard edges (`edge_softness -> 0`) every probability is 0 or 1 and this is
exactly the classic algorithm. A constant image is left exactly unchanged
(every blend mixes equal colours).

Off-image neighbours are no edges; pixels on no edge are returned unchanged.
Blending happens in linear colour, where the box-filtered ground truth lives.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .._bands import row_bands
from .._camera import Camera
from .._checks import check_choice, check_int, check_shape
from .._entry import check_effect_args
from .._gbuffer import GBuffer
from .._params import Params, param
from .._safe import safe_div, safe_normalize
from ._color import perceptual_luma

EdgeSource = Literal["color", "geometry", "both"]
_EDGE_SOURCES = ("color", "geometry", "both")

#: SMAA's preset search lengths (low, medium, high, ultra): `SMAA.hlsl`,
#: `SMAA_MAX_SEARCH_STEPS`, with the preset luma thresholds of `THRESHOLDS`.
SEARCH_STEPS = {"low": 4, "medium": 8, "high": 16, "ultra": 32}
#: SMAA's preset luma thresholds (`SMAA_THRESHOLD`) for the same presets.
THRESHOLDS = {"low": 0.15, "medium": 0.1, "high": 0.1, "ultra": 0.05}


class MLAAConfig(eqx.Module):
    """Static settings of `mlaa` (changing one recompiles).

    **Arguments:**

    - `search_steps`: how far (pixels) each side an edge is followed to find
      its ends (default 8, SMAA's medium preset; `SEARCH_STEPS` lists the
      presets). Longer edges are treated as ending there without a crossing.
    - `edges`: `"color"` (luma differences, needs only the image),
      `"geometry"` (depth and normal discontinuities of the G-buffer) or
      `"both"` (an edge where either says so; the default, as the lecture
      proposes: geometry finds silhouettes between similar colours, colour
      finds shadow and texture edges).
    - `tile_rows`: process the image in bands of this many output rows
      (default 128), one after the other (`lax.map`), each from a window of
      `tile_rows + 2 (search_steps + 3)` rows (every row a band's output
      depends on), each checkpointed: reverse mode holds one band's
      intermediates at a time instead of the whole image's. `None` processes
      the whole image at once. The output is the same either way (the same
      arithmetic on the same pixels; the tests check it bit for bit), the
      gradient the same up to float32 summation order; the bands bound the
      gradient's memory (1080p: 190 MiB in bands of 128 rows, 1.1 GiB whole,
      docs/aa.md). Images with at most `tile_rows + 2 (search_steps + 3)`
      rows are processed whole.
    """

    search_steps: int = eqx.field(static=True, default=8)
    edges: EdgeSource = eqx.field(static=True, default="both")
    tile_rows: int | None = eqx.field(static=True, default=128)

    def __check_init__(self):
        check_int("search_steps", self.search_steps, minimum=1)
        check_choice("edges", self.edges, _EDGE_SOURCES)
        if self.tile_rows is not None:
            check_int("tile_rows", self.tile_rows, minimum=1)

    @classmethod
    def preset(
        cls, level: Literal["low", "medium", "high", "ultra"], *, edges="both"
    ) -> MLAAConfig:
        """SMAA's preset `level` search length (its threshold: `THRESHOLDS`)."""
        check_choice("level", level, tuple(SEARCH_STEPS))
        return cls(search_steps=SEARCH_STEPS[level], edges=edges)


class MLAAParams(Params):
    """Continuous parameters of `mlaa` (new values never recompile).

    Every field is a dimensionless scalar.

    **Arguments:**

    - `color_threshold`: perceptual-luma difference above which neighbours are
      separated by an edge, > 0 (default 0.1, SMAA's medium/high preset; the
      presets span 0.05 to 0.15).
    - `depth_threshold`: relative `view_z` difference `|z - z'| / min(z, z')`
      above which neighbours are separated, > 0 (default 0.1: a silhouette of
      an object a tenth nearer than its background; planes seen at grazing
      angles stay below it up to ~84 degrees at 60 degrees of field of view
      and 256 px).
    - `normal_threshold`: `1 - dot(n, n')` above which neighbours are
      separated, in (0, 2) (default 0.1, an angle of about 26 degrees).
    - `strength`: scale of the blend, > 0 (default 1, the algorithm; smaller
      values blend less).
    - `edge_softness`: width of the logistic edge tests relative to each
      threshold, > 0 (default 0.1; smaller is closer to the hard test, 0 is
      not allowed: the thresholds would have no gradient).
    """

    color_threshold: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0)
    depth_threshold: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0)
    normal_threshold: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0, lt=2)
    strength: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    edge_softness: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0)


# -- edges ------------------------------------------------------------------------


def _soft_above(d, threshold, softness):
    """`d > threshold`, relaxed: `sigmoid((d - t) / (softness t))`."""
    return jax.nn.sigmoid((d - threshold) / (softness * threshold))


def _pairs(x):
    """`(x[i-1, j], x[i, j])` for rows 1.. and `(x[i, j-1], x[i, j])` for cols 1.."""
    return (x[:-1], x[1:]), (x[:, :-1], x[:, 1:])


def _pad_top(x):
    return jnp.pad(x, ((1, 0), (0, 0)))


def _pad_left(x):
    return jnp.pad(x, ((0, 0), (1, 0)))


def detect_edges(
    gbuffer: GBuffer | None,
    color: Float[ArrayLike, "h w 3"],
    params: MLAAParams,
    *,
    edges: EdgeSource = "both",
    camera: Camera | None = None,
) -> tuple[Float[Array, "h w"], Float[Array, "h w"]]:
    """Soft edge maps `(top, left)` in [0, 1] (see the module docstring).

    **Arguments:** `gbuffer` (the G-buffer of the same pixels; `None` is
    allowed with `edges="color"`), `color` (`(h, w, 3)` linear RGB), `params`
    and `edges` (the sources, as `MLAAConfig.edges`), `camera` (its camera:
    then sky is `GBuffer.sky_for(camera)`, else `GBuffer.sky`). The geometric
    tests read `view_z`, `normal` and the sky mask.

    `top[i, j]` is the edge between `(i-1, j)` and `(i, j)` (0 in row 0),
    `left[i, j]` the edge between `(i, j-1)` and `(i, j)` (0 in column 0).
    """
    check_choice("edges", edges, _EDGE_SOURCES)
    if edges != "color" and not isinstance(gbuffer, GBuffer):
        raise ValueError(f"`gbuffer` (a GBuffer) is required with edges={edges!r}")
    image = jnp.asarray(color)
    s = params.edge_softness
    keep = []  # per source: (top, left) "no edge" probabilities
    if edges in ("color", "both"):
        lum = perceptual_luma(image)
        (a, b), (c, d) = _pairs(lum)
        keep.append(
            (
                1 - _soft_above(jnp.abs(b - a), params.color_threshold, s),
                1 - _soft_above(jnp.abs(d - c), params.color_threshold, s),
            )
        )
    if edges in ("geometry", "both"):
        sky = gbuffer.sky if camera is None else gbuffer.sky_for(camera)
        z = jnp.where(sky, 1.0, gbuffer.view_z)
        n = safe_normalize(jnp.where(sky[..., None], 0.0, gbuffer.normal))
        out = []
        for (za, zb), (sa, sb), (na, nb) in zip(
            _pairs(z), _pairs(sky), _pairs(n), strict=True
        ):
            rel = safe_div(jnp.abs(zb - za), jnp.minimum(za, zb))
            crease = 1.0 - jnp.sum(na * nb, axis=-1)
            surface = ~(sa | sb)
            e_z = jnp.where(surface, _soft_above(rel, params.depth_threshold, s), 0.0)
            e_n = jnp.where(
                surface, _soft_above(crease, params.normal_threshold, s), 0.0
            )
            # Sky next to a surface is always a silhouette; sky next to sky never.
            out.append(jnp.where(sa != sb, 0.0, (1 - e_z) * (1 - e_n)))
        keep.append(tuple(out))
    top = 1.0 - jnp.prod(jnp.stack([k[0] for k in keep]), axis=0)
    left = 1.0 - jnp.prod(jnp.stack([k[1] for k in keep]), axis=0)
    return _pad_top(top), _pad_left(left)


# -- pattern search and coverage ----------------------------------------------------


def _half_area(h_end, m, a_or_b, left: bool):
    """Area over pixel `[0, 1]` under one half of the re-vectorised silhouette.

    The left half runs from `(a, h_end)` to `(m, 0)`, the right half from
    `(m, 0)` to `(b, h_end)`; both are linear, so the integral over their
    overlap `[lo, hi]` with the pixel is closed form. `|m - a|, |b - m| >= 1/2`.
    """
    if left:
        lo, hi = jnp.maximum(0.0, a_or_b), jnp.minimum(1.0, m)
        span = m - a_or_b
        integral = ((m - lo) ** 2 - (m - hi) ** 2) / (2 * span)
    else:
        lo, hi = jnp.maximum(0.0, m), jnp.minimum(1.0, a_or_b)
        span = a_or_b - m
        integral = ((hi - m) ** 2 - (lo - m) ** 2) / (2 * span)
    return jnp.where(hi > lo, h_end * integral, 0.0)


def edge_blend_weights(
    top: Float[Array, "h w"], left: Float[Array, "h w"], steps: int
) -> tuple[Float[Array, "h w"], Float[Array, "h w"]]:
    """Blend weights across the horizontal edges `top` (crossings from `left`).

    **Returns:** `(up, down)`, both `(h, w)` and indexed like `top`: pixel
    `(i-1, j)` takes `up[i, j]` of the colour of `(i, j)`, pixel `(i, j)` takes
    `down[i, j]` of the colour of `(i-1, j)`. Vertical edges: call with the
    transposed maps.
    """
    h, w = top.shape
    pad = steps + 1
    ph = jnp.pad(top, ((0, 0), (pad, pad)))
    pv = jnp.pad(left, ((1, 0), (pad, pad)))

    def cols(x, rows, dx):  # x[rows, j + dx] for every j (dx may be traced)
        return jax.lax.dynamic_slice(x, (rows, pad + dx), (h, w))

    def walk(sign):
        # The expected walk along the edge, one tap per scan step (a scan keeps
        # the compiled graph, and its compile time, independent of the search
        # length). Tap k: the pixel k + 1 along the edge, and the crossing
        # where the segment ends after k continuing pixels, at the boundary
        # j - k (left) or j + 1 + k (right).
        def step(carry, k):
            cont, length, height = carry
            nxt = cols(ph, 0, sign * (k + 1))
            at = jnp.where(sign < 0, -k, k + 1)
            cross = 0.5 * (cols(pv, 0, at) - cols(pv, 1, at))  # up minus down
            height = height + cont * (1.0 - nxt) * cross
            cont = cont * nxt
            return (cont, length + cont, height), None

        zero = jnp.zeros_like(top)
        (_, length, height), _ = jax.lax.scan(
            jax.checkpoint(step), (jnp.ones_like(top), zero, zero), jnp.arange(steps)
        )
        return length, height

    # Checkpointed walks: reverse mode keeps their inputs, not their steps.
    walk = jax.checkpoint(walk, static_argnums=0)
    (dl, ha), (dr, hb) = walk(-1), walk(1)
    a, b = -dl, 1.0 + dr
    m = 0.5 * (a + b)
    left_half = _half_area(ha, m, a, left=True)
    right_half = _half_area(hb, m, b, left=False)
    up = jax.nn.relu(left_half) + jax.nn.relu(right_half)
    down = jax.nn.relu(-left_half) + jax.nn.relu(-right_half)
    return top * up, top * down


def mlaa(
    gbuffer: GBuffer | None,
    camera: Camera | None,
    color: Float[ArrayLike, "h w 3"],
    params: MLAAParams,
    *,
    config: MLAAConfig = MLAAConfig(),  # noqa: B008 (immutable, static)
    key: PRNGKeyArray | None = None,
) -> Float[Array, "h w 3"]:
    """Morphological antialiasing of an aliased image.

    **Arguments:**

    - `gbuffer`: the G-buffer of the same pixels (reads `view_z`, `normal`
      and `GBuffer.sky`); `camera`: its camera. Both may be `None` when
      `config.edges` is `"color"` (the image alone is read).
    - `color`: `(h, w, 3)` linear RGB, one point sample per pixel.
    - `params`: `MLAAParams` (edge thresholds, blend strength, softness).
    - `config`: `MLAAConfig` (static: search length, edge sources).
    - `key`: accepted for the signature every ssfx effect shares and unused:
      MLAA is deterministic (no random sampling), so every key gives the same
      image.

    **Returns:** the antialiased `(h, w, 3)` image, linear RGB.

    ??? cite

        [Reshetov 2009, "Morphological antialiasing"](
        https://doi.org/10.1145/1572769.1572787)

        ```bibtex
        @inproceedings{Reshetov2009MLAA,
          title = {Morphological Antialiasing},
          author = {Reshetov, Alexander},
          booktitle = {High Performance Graphics},
          pages = {109--116},
          year = {2009},
        }
        ```

        [Jimenez, Masia, Echevarria, Navarro, Gutierrez 2011, "Practical
        morphological antialiasing", GPU Pro 2](http://www.iryoku.com/mlaa/)

        ```bibtex
        @incollection{Jimenez2011MLAA,
          title = {Practical Morphological Antialiasing},
          author = {Jimenez, Jorge and Masia, Belen and Echevarria, Jose I. and
                    Navarro, Fernando and Gutierrez, Diego},
          booktitle = {GPU Pro 2},
          pages = {95--113},
          publisher = {AK Peters},
          year = {2011},
        }
        ```
    """
    geometric = isinstance(config, MLAAConfig) and config.edges != "color"
    if geometric and (gbuffer is None or camera is None):
        raise ValueError(
            f"`gbuffer` and `camera` are required with config.edges={config.edges!r} "
            "(or use MLAAConfig(edges='color'))"
        )
    params, image = check_effect_args(
        gbuffer,
        camera,
        params,
        MLAAParams,
        config,
        MLAAConfig,
        key,
        color=color,
        optional_gbuffer=not geometric,
    )
    check_shape("color", image, (None, None, 3), "(height, width, 3)")
    halo = config.search_steps + 3
    tile = config.tile_rows
    if tile is None or image.shape[0] <= tile + 2 * halo:
        return _mlaa(gbuffer, camera, image, params, config)
    return row_bands(
        lambda t, _: _mlaa(t[0], camera, t[1], params, config),
        (gbuffer, image),
        image.shape[0],
        tile,
        halo,
    )


def _mlaa(gbuffer, camera, image, params, config):
    """The three passes of `mlaa` on checked inputs."""
    top, left = detect_edges(gbuffer, image, params, edges=config.edges, camera=camera)
    up_h, down_h = edge_blend_weights(top, left, config.search_steps)
    up_v, down_v = (x.T for x in edge_blend_weights(left.T, top.T, config.search_steps))
    # Pixel (i, j) takes: down_h[i, j] from above, up_h[i+1, j] from below,
    # down_v[i, j] from the left, up_v[i, j+1] from the right.
    zero_row = jnp.zeros_like(up_h[:1])
    zero_col = jnp.zeros_like(up_v[:, :1])
    from_below = jnp.concatenate([up_h[1:], zero_row], axis=0)
    from_right = jnp.concatenate([up_v[:, 1:], zero_col], axis=1)
    pad = jnp.pad(image, ((1, 1), (1, 1), (0, 0)), mode="edge")
    h, w = image.shape[:2]
    above, below = pad[0:h, 1 : w + 1], pad[2 : h + 2, 1 : w + 1]
    left_c, right_c = pad[1 : h + 1, 0:w], pad[1 : h + 1, 2 : w + 2]
    weights = (down_h, from_below, down_v, from_right)
    total = sum(weights)
    delta = sum(
        wt[..., None] * (c - image)
        for wt, c in zip(weights, (above, below, left_c, right_c), strict=True)
    )
    # Weights of one pixel can sum past 1 at corners: renormalise, never overshoot.
    scale = params.strength / jnp.maximum(total, 1.0)
    return image + scale[..., None] * delta
