"""Temporal antialiasing (TAA): reprojected history, neighbourhood clipping, EMA.

The lecture's pragmatic TAA (Karis 2014, with Salvi 2016's variance clipping).
Each frame is rendered with a different sub-pixel jitter; the output is an
exponential moving average over frames,

    P_n = alpha * C_n + (1 - alpha) * clip(P_{n-1}(p + motion)),

so that a pixel accumulates point samples from all over its area, the box
filter of the unjittered pixel grid. Per frame (`taa_update`):

1. **Reprojection.** The history is read where the pixel's surface was in
   the previous frame, `pixel + motion` (backward motion in pixels, jitter
   removed: the history lives in the unjittered grid; `TAAFrame.from_gbuffer`
   derives it from depth and the two cameras), resampled bilinearly or with
   the 4x4 Catmull-Rom kernel (`TAAConfig.resample`; Catmull-Rom keeps the
   history sharp under motion, bilinear blurs it a little every frame).
2. **Disocclusion rejection.** The history is trusted only where the previous
   frame saw the same surface: the previous frame's depth at the reprojected
   position must match the depth the current point had in the previous camera
   (relative difference below `depth_threshold`), and the normals must agree
   (`1 - dot` below `normal_threshold`); a history read off-screen is
   rejected. Rejection sets the blend to the current frame (alpha = 1).
3. **Neighbourhood clipping.** What survives is still constrained to the
   colours of the current 3x3 neighbourhood in YCoCg: the min-max box (Karis)
   or the variance box `mean +- gamma * sigma` (Salvi), by a per-component
   clamp or by clipping the segment from the box centre toward the history
   colour (Karis's "clip toward the centre", which keeps the hue).
4. **Blend** with `alpha`; the first frame (empty history) is the frame itself.

All tests are relaxed for gradients: rejections are logistic steps in the
relative depth and normal differences (width `rejection_softness` times the
threshold); clamps and the clip are piecewise smooth. A sequence is a
`lax.scan` (`taa_sequence`) whose body is checkpointed, so reverse mode stores
one history colour per frame, not every intermediate; each frame is computed
in bands of rows (`TAAConfig.tile_rows`), so it holds one band's
intermediates at a time.

Scene motion is not in the motion vectors (they come from depth and the two
cameras): moving objects are handled by the rejection and the clipping, as in
engines without per-object velocity.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._bands import row_bands
from .._camera import Camera
from .._checks import (
    check_bool,
    check_choice,
    check_finite,
    check_floating,
    check_int,
    check_shape,
    check_type,
)
from .._gbuffer import GBuffer
from .._params import Params, param
from .._safe import safe_div, safe_normalize, safe_sqrt
from .._screen import check_same_size
from ._color import rgb_to_ycocg, ycocg_to_rgb

Resample = Literal["bilinear", "catmull_rom"]
Box = Literal["minmax", "variance"]
Clip = Literal["clip", "clamp", "none"]

#: Added to the box's half-extent before dividing by it in the clip: a flat
#: neighbourhood (zero extent) clips to its centre instead of dividing by 0.
_EXTENT_EPS = 1e-6


class TAAConfig(eqx.Module):
    """Static settings of `taa_update` (changing one recompiles).

    **Arguments:**

    - `resample`: history filter, `"catmull_rom"` (4x4 taps; default, as
      Karis 2014 and the field) or `"bilinear"`.
    - `box`: neighbourhood box, `"variance"` (`mean +- gamma sigma` of the 3x3
      neighbourhood in YCoCg, Salvi 2016; default) or `"minmax"` (its min-max
      box, Karis 2014; `gamma` unused).
    - `clip`: `"clip"` (toward the box centre; default), `"clamp"` (per
      component) or `"none"` (no neighbourhood constraint: ghosting).
    - `reject`: disocclusion rejection from depth and normals (default True).
    - `checkpoint`: checkpoint the body of `taa_sequence`'s scan (default
      True: reverse mode stores one history colour per frame, not every
      intermediate).
    - `tile_rows`: compute each frame's output in bands of this many rows
      (default 128; `None`: the whole frame at once), one band after the
      other and each checkpointed, so that reverse mode holds one band's
      intermediates at a time (the history is read from the whole previous
      frame). The output is the same bit for bit; frames of at most
      `tile_rows + 2` rows are processed whole.
    """

    resample: Resample = eqx.field(static=True, default="catmull_rom")
    box: Box = eqx.field(static=True, default="variance")
    clip: Clip = eqx.field(static=True, default="clip")
    reject: bool = eqx.field(static=True, default=True)
    checkpoint: bool = eqx.field(static=True, default=True)
    tile_rows: int | None = eqx.field(static=True, default=128)

    def __check_init__(self):
        check_choice("resample", self.resample, ("bilinear", "catmull_rom"))
        check_choice("box", self.box, ("minmax", "variance"))
        check_choice("clip", self.clip, ("clip", "clamp", "none"))
        check_bool("reject", self.reject)
        check_bool("checkpoint", self.checkpoint)
        if self.tile_rows is not None:
            check_int("tile_rows", self.tile_rows, minimum=1)


class TAAParams(Params):
    """Continuous parameters of `taa_update` (new values never recompile).

    Every field is a dimensionless scalar.

    **Arguments:**

    - `alpha`: weight of the current frame in the moving average, in (0, 1]
      (default 0.1: Karis 2014 and Salvi 2016, "10% current, 90% history");
      1 returns the current frame (allowed, but not inside the open interval
      a fit moves in).
    - `gamma`: half-width of the variance box in standard deviations, > 0
      (default 1.0, Salvi 2016).
    - `depth_threshold`: relative depth mismatch at which the history is
      rejected, > 0 (default 0.05; half the MLAA silhouette test, since a
      reprojected depth is compared with itself up to interpolation).
    - `normal_threshold`: `1 - dot(n_history, n)` at which the history is
      rejected, in (0, 2) (default 0.2, about 37 degrees).
    - `rejection_softness`: width of both rejection steps relative to their
      thresholds, > 0 (default 0.25).
    """

    alpha: Float[Array, ""] = param(0.1, unit="dimensionless", gt=0, le=1)
    gamma: Float[Array, ""] = param(1.0, unit="dimensionless", gt=0)
    depth_threshold: Float[Array, ""] = param(0.05, unit="dimensionless", gt=0)
    normal_threshold: Float[Array, ""] = param(0.2, unit="dimensionless", gt=0, lt=2)
    rejection_softness: Float[Array, ""] = param(0.25, unit="dimensionless", gt=0)


class TAAFrame(eqx.Module):
    """One frame's inputs to `taa_update`, all of the image size `(h, w)`.

    **Arguments:**

    - `color`: `(h, w, 3)` the aliased (jittered) frame, linear RGB.
    - `motion`: `(h, w, 2)` backward motion in pixels, jitter removed:
      `pixel + motion` is where the pixel's surface was in the previous
      frame's unjittered grid.
    - `view_z`: `(h, w)` finite view depth of this frame (sky filled with a
      finite value; `sky` marks it).
    - `prev_view_z`: `(h, w)` the depth this pixel's surface point had in the
      previous camera (`Camera.reproject`): compared with the history depth.
    - `normal`: `(h, w, 3)` world-space unit normals (zero at sky).
    - `sky`: `(h, w)` 1.0 where the pixel sees no surface, else 0.0
      (`GBuffer.sky` for frames made by `from_gbuffer`).
    """

    color: Float[Array, "h w 3"] = eqx.field(converter=jnp.asarray)
    motion: Float[Array, "h w 2"] = eqx.field(converter=jnp.asarray)
    view_z: Float[Array, "h w"] = eqx.field(converter=jnp.asarray)
    prev_view_z: Float[Array, "h w"] = eqx.field(converter=jnp.asarray)
    normal: Float[Array, "h w 3"] = eqx.field(converter=jnp.asarray)
    sky: Float[Array, "h w"] = eqx.field(converter=jnp.asarray)

    def __check_init__(self):
        for name in ("color", "motion", "view_z", "prev_view_z", "normal", "sky"):
            check_floating(name, getattr(self, name))
        lead = self.color.shape[:-3]  # a stacked sequence has a leading axis
        check_shape("color", self.color, (*lead, None, None, 3), "(height, width, 3)")
        hw = self.color.shape[-3:-1]
        expected = {
            "motion": (*lead, *hw, 2),
            "view_z": (*lead, *hw),
            "prev_view_z": (*lead, *hw),
            "normal": (*lead, *hw, 3),
            "sky": (*lead, *hw),
        }
        for name, shape in expected.items():
            check_shape(name, getattr(self, name), shape, "the size of `color`")

    @classmethod
    def from_gbuffer(
        cls,
        color: Float[ArrayLike, "h w 3"],
        gbuffer: GBuffer,
        camera: Camera,
        previous: Camera | None,
    ) -> TAAFrame:
        """The frame of a G-buffer and its camera; `previous=None` for the first.

        Motion comes from `Camera.motion_vectors` (depth and the two cameras),
        minus the jitter difference so that it maps unjittered grid to
        unjittered grid. Sky is `GBuffer.sky` (no coverage, or a depth that is
        not finite and positive, such as NaN); its depth is filled by
        `GBuffer.finite_view_z`, so no NaN or infinity reaches the motion, the
        history or a gradient.
        """
        check_type("gbuffer", gbuffer, GBuffer)
        check_type("camera", camera, Camera)
        check_same_size(gbuffer, camera)
        color = jnp.asarray(color)
        if color.shape[:2] != camera.shape:
            raise ValueError(
                f"`color` {color.shape[:2]}, `gbuffer` {gbuffer.shape} and `camera` "
                f"{camera.shape} must have the same (height, width)"
            )
        color = check_finite("color", color)  # never spread by the history
        previous = camera if previous is None else previous
        if previous.shape != camera.shape:
            raise ValueError(
                f"`previous` is {previous.shape} (height, width) but `camera` is "
                f"{camera.shape}: a sequence must keep its image size"
            )
        sky = gbuffer.sky_for(camera)
        z = gbuffer.finite_view_z(camera=camera)
        position = camera.position_from_view_z(z)
        prev_xy, prev_z = camera.reproject(position, previous)
        motion = prev_xy - camera.pixel_centers()
        motion = motion - (camera.jitter_px - previous.jitter_px)
        normal = jnp.where(sky[..., None], 0.0, safe_normalize(gbuffer.normal))
        return cls(
            color=color,
            motion=motion,
            view_z=z,
            prev_view_z=prev_z,
            normal=normal,
            sky=sky.astype(z.dtype),
        )


class TAAState(eqx.Module):
    """The history `taa_update` carries from frame to frame.

    - `color`: `(h, w, 3)` the previous output (linear RGB).
    - `view_z`, `normal`, `sky`: the previous frame's geometry, for rejection.
    - `valid`: scalar, 0 before the first frame (the history is empty), else 1.
    """

    color: Float[Array, "h w 3"]
    view_z: Float[Array, "h w"]
    normal: Float[Array, "h w 3"]
    sky: Float[Array, "h w"]
    valid: Float[Array, ""]


def taa_init(frame: TAAFrame) -> TAAState:
    """The empty history for frames of `frame`'s size (optax's `init`)."""
    check_type("frame", frame, TAAFrame)
    dtype = frame.color.dtype
    return TAAState(
        color=jnp.zeros_like(frame.color),
        view_z=jnp.ones_like(frame.view_z),
        normal=jnp.zeros_like(frame.normal),
        sky=jnp.zeros_like(frame.sky),
        valid=jnp.zeros((), dtype),
    )


# -- resampling ---------------------------------------------------------------------


def _gather(flat, w, h, ix, iy):
    ix = jnp.clip(ix, 0, w - 1)
    iy = jnp.clip(iy, 0, h - 1)
    return jnp.take(flat, iy * w + ix, axis=0, mode="clip")


def _catmull_rom_weights(t):
    t2, t3 = t * t, t * t * t
    return (
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    )


def resample(
    image: Float[Array, "h w c"], pixel_xy: Float[Array, "*p 2"], kind: Resample
) -> Float[Array, "*p c"]:
    """`image` read at `pixel_xy` (bilinear or Catmull-Rom, edge-clamped taps).

    The output has `pixel_xy`'s leading shape (any number of points).
    """
    h, w, c = image.shape
    flat = image.reshape(h * w, c)
    out_shape = pixel_xy.shape[:-1] + (c,)
    sx, sy = pixel_xy[..., 0] - 0.5, pixel_xy[..., 1] - 0.5
    x0, y0 = jnp.floor(sx), jnp.floor(sy)
    fx, fy = sx - x0, sy - y0
    ix, iy = x0.astype(jnp.int32), y0.astype(jnp.int32)
    if kind == "bilinear":
        wx, wy, offsets = (1 - fx, fx), (1 - fy, fy), (0, 1)
    else:
        wx, wy, offsets = (
            _catmull_rom_weights(fx),
            _catmull_rom_weights(fy),
            (-1, 0, 1, 2),
        )
    out = jnp.zeros(out_shape, image.dtype)
    for oy, wyk in zip(offsets, wy, strict=True):
        row = jnp.zeros(out_shape, image.dtype)
        for ox, wxk in zip(offsets, wx, strict=True):
            row = row + wxk[..., None] * _gather(flat, w, h, ix + ox, iy + oy)
        out = out + wyk[..., None] * row
    return out


def _nearest(image, pixel_xy):
    h, w = image.shape[:2]
    flat = image.reshape(h * w, -1)
    ix = jnp.floor(pixel_xy[..., 0]).astype(jnp.int32)
    iy = jnp.floor(pixel_xy[..., 1]).astype(jnp.int32)
    return _gather(flat, w, h, ix, iy).reshape(pixel_xy.shape[:-1] + (flat.shape[1],))


# -- the neighbourhood box ------------------------------------------------------------


def _neighbourhood(ycocg):
    """The 9 images of the 3x3 neighbourhood (edge-clamped static slices)."""
    h, w = ycocg.shape[:2]
    pad = jnp.pad(ycocg, ((1, 1), (1, 1), (0, 0)), mode="edge")
    return [
        pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        for dy in (-1, 0, 1)
        for dx in (-1, 0, 1)
    ]


def _box(ycocg, gamma, kind):
    taps = _neighbourhood(ycocg)
    if kind == "minmax":
        lo, hi = taps[0], taps[0]
        for t in taps[1:]:
            lo, hi = jnp.minimum(lo, t), jnp.maximum(hi, t)
        return 0.5 * (lo + hi), 0.5 * (hi - lo)
    mean = sum(taps) / 9.0
    second = sum(t * t for t in taps) / 9.0
    sigma = safe_sqrt(second - mean * mean)
    return mean, gamma * sigma


def _constrain(history, centre, extent, kind):
    if kind == "none":
        return history
    if kind == "clamp":
        return jnp.clip(history, centre - extent, centre + extent)
    offset = history - centre
    ratio = jnp.max(jnp.abs(offset) / (extent + _EXTENT_EPS), axis=-1, keepdims=True)
    # Inside the box (ratio <= 1) the history stays; outside it is pulled along
    # the segment toward the centre onto the box surface.
    return centre + offset / jnp.maximum(ratio, 1.0)


def _rejection(frame, state, prev_xy, params):
    h, w = state.sky.shape  # the whole image (`frame` may be a band of it)
    inside = (
        (prev_xy[..., 0] >= 0)
        & (prev_xy[..., 0] <= w)
        & (prev_xy[..., 1] >= 0)
        & (prev_xy[..., 1] <= h)
    )
    geometry = jnp.concatenate(
        [state.view_z[..., None], state.normal, state.sky[..., None]], axis=-1
    )
    hist = _nearest(jax.lax.stop_gradient(geometry), prev_xy)
    hist_z, hist_n, hist_sky = hist[..., 0], hist[..., 1:4], hist[..., 4]
    soft = params.rejection_softness
    rel = safe_div(jnp.abs(hist_z - frame.prev_view_z), jnp.abs(frame.prev_view_z))
    keep_z = jax.nn.sigmoid(
        (params.depth_threshold - rel) / (soft * params.depth_threshold)
    )
    crease = 1.0 - jnp.sum(hist_n * frame.normal, axis=-1)
    keep_n = jax.nn.sigmoid(
        (params.normal_threshold - crease) / (soft * params.normal_threshold)
    )
    surface = (frame.sky < 0.5) & (hist_sky < 0.5)
    same_kind = (frame.sky > 0.5) == (hist_sky > 0.5)
    keep = jnp.where(surface, keep_z * keep_n, jnp.where(same_kind, 1.0, 0.0))
    return jnp.where(inside, keep, 0.0)


def _check_frame_state(frame, state):
    check_type("frame", frame, TAAFrame)
    check_type("state", state, TAAState)
    if frame.color.ndim != 3:
        raise ValueError(
            f"`frame` must be one frame ((h, w, 3) colour), got colour of shape "
            f"{frame.color.shape}; use `taa_sequence` for a stacked sequence"
        )
    if state.color.shape != frame.color.shape:
        raise ValueError(
            f"`frame` is {frame.color.shape[:2]} (height, width) but `state` holds "
            f"{state.color.shape[:2]}: every frame of a sequence must have one size"
        )


def _update(frame, state, params, config):
    h = frame.sky.shape[0]
    halo = 1  # the 3x3 neighbourhood box; history is read from all of `state`
    tile = config.tile_rows
    if tile is None or h <= tile + 2 * halo:
        out = _output(frame, state, params, config, 0)
    else:
        out = row_bands(
            lambda f, row0: _output(f, state, params, config, row0),
            frame,
            h,
            tile,
            halo,
        )
    new = TAAState(
        color=out,
        view_z=frame.view_z,
        normal=frame.normal,
        sky=frame.sky,
        valid=jnp.ones_like(state.valid),
    )
    return out, new


def _output(frame, state, params, config, row0):
    """The output rows of `frame`, whose first row is image row `row0`."""
    h, w = frame.sky.shape
    rows = (jnp.arange(h) + row0).astype(frame.color.dtype)[:, None] + 0.5
    cols = jnp.arange(w, dtype=frame.color.dtype)[None, :] + 0.5
    centres = jnp.stack(jnp.broadcast_arrays(cols, rows), axis=-1)
    prev_xy = centres + frame.motion
    history = resample(state.color, prev_xy, config.resample)
    if config.reject:
        keep = _rejection(frame, state, prev_xy, params)
    else:
        keep = jnp.ones((h, w), frame.color.dtype)
    centre, extent = _box(rgb_to_ycocg(frame.color), params.gamma, config.box)
    if config.clip != "none":
        history = ycocg_to_rgb(
            _constrain(rgb_to_ycocg(history), centre, extent, config.clip)
        )
    alpha = (1.0 - (1.0 - params.alpha) * keep * state.valid)[..., None]
    # Blend in RGB (YCoCg is linear, so the same average), so that alpha = 1
    # returns the current frame bit for bit.
    return alpha * frame.color + (1.0 - alpha) * history


def taa_update(
    frame: TAAFrame,
    state: TAAState,
    params: TAAParams,
    *,
    config: TAAConfig = TAAConfig(),  # noqa: B008 (immutable, static)
) -> tuple[Float[Array, "h w 3"], TAAState]:
    """One frame of temporal antialiasing (optax's `update`).

    Deterministic (no random sampling, so no `key`).

    **Arguments:**

    - `frame`: this frame's `TAAFrame` (colour, motion, depths, normals).
    - `state`: the history, from `taa_init` or the previous `taa_update`.
    - `params`: `TAAParams` (alpha, gamma, rejection thresholds).
    - `config`: `TAAConfig` (static: resampling, box, clip, rejection).

    **Returns:** `(output, state)`: the antialiased `(h, w, 3)` frame (linear
    RGB, in the unjittered pixel grid) and the new history.

    ??? cite

        [Karis 2014, "High-quality temporal supersampling", SIGGRAPH Advances
        in Real-Time Rendering](https://advances.realtimerendering.com/s2014/)

        ```bibtex
        @inproceedings{Karis2014TAA,
          title = {High-Quality Temporal Supersampling},
          author = {Karis, Brian},
          booktitle = {SIGGRAPH Advances in Real-Time Rendering in Games},
          year = {2014},
        }
        ```

        [Salvi 2016, "An excursion in temporal supersampling", GDC](
        https://developer.download.nvidia.com/gameworks/events/GDC2016/msalvi_temporal_supersampling.pdf)

        ```bibtex
        @inproceedings{Salvi2016TAA,
          title = {An Excursion in Temporal Supersampling},
          author = {Salvi, Marco},
          booktitle = {Game Developers Conference},
          year = {2016},
        }
        ```
    """
    _check_frame_state(frame, state)
    check_type("params", params, TAAParams)
    check_type("config", config, TAAConfig)
    return _update(frame, state, params.checked(), config)


def taa_sequence(
    frames: TAAFrame,
    params: TAAParams,
    *,
    config: TAAConfig = TAAConfig(),  # noqa: B008 (immutable, static)
    state: TAAState | None = None,
) -> tuple[Float[Array, "n h w 3"], TAAState]:
    """`taa_update` over a stacked sequence, as one `lax.scan`.

    **Arguments:**

    - `frames`: a `TAAFrame` whose leaves have a leading frame axis `n`
      (`jax.tree.map(lambda *x: jnp.stack(x), *frames)`).
    - `params`, `config`: as `taa_update`; with `config.checkpoint` the scan
      body is rematerialised in reverse mode (memory: one history colour per
      frame).
    - `state`: the history to start from (default: empty).

    **Returns:** `(outputs, state)`: `(n, h, w, 3)` outputs and the final state.
    """
    check_type("frames", frames, TAAFrame)
    if frames.color.ndim != 4 or frames.color.shape[0] < 1:
        raise ValueError(
            "`frames` must be a stacked sequence ((n, h, w, 3) colour, n >= 1), got "
            f"colour of shape {frames.color.shape}"
        )
    check_type("params", params, TAAParams)
    check_type("config", config, TAAConfig)
    first = jax.tree.map(lambda x: x[0], frames)
    state = taa_init(first) if state is None else state
    _check_frame_state(first, state)
    params = params.checked()

    # The scan carries the history colour alone: the history geometry of
    # frame t is frame t-1's own (the initial state's at t = 0), read from
    # `frames`, so reverse mode stores 3 floats per pixel and frame, not 8.
    def body(carry, t):
        color, valid = carry
        frame = jax.tree.map(lambda x: x[t], frames)
        prev = jax.tree.map(lambda x: x[jnp.maximum(t - 1, 0)], frames)

        def geometry(name):
            return jnp.where(t == 0, getattr(state, name), getattr(prev, name))

        history = TAAState(
            color=color,
            view_z=geometry("view_z"),
            normal=geometry("normal"),
            sky=geometry("sky"),
            valid=valid,
        )
        out, new = _update(frame, history, params, config)
        return (new.color, new.valid), out

    if config.checkpoint:
        body = jax.checkpoint(body)
    n = frames.color.shape[0]
    (color, valid), outputs = jax.lax.scan(
        body, (state.color, state.valid), jnp.arange(n)
    )
    last = jax.tree.map(lambda x: x[-1], frames)
    final = TAAState(
        color=color, view_z=last.view_z, normal=last.normal, sky=last.sky, valid=valid
    )
    return outputs, final
