"""Fitting losses: MSE, relative MSE and a differentiable SSIM.

Every loss compares a batch of predictions with their references under
per-pixel weights (`(n, h, w)`, 0 for pixels the reference does not define)
and returns a scalar. MSE and relative MSE are sums of squares, so they also
give the residual vector that the least-squares solvers (Gauss-Newton,
Levenberg-Marquardt) work on; SSIM is minimised as `1 - SSIM`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


def safe_div(num: Array, den: Array) -> Array:
    """`num / den`, 0 where `den` is 0 (a frame of weight 0: padding), any shapes."""
    ok = den > 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _expand(weight: Float[Array, "n h w"], like: Array) -> Array:
    """Broadcast `(n, h, w)` weights over the channels of `like`."""
    return weight.reshape(weight.shape + (1,) * (like.ndim - weight.ndim))


def _channels(x: Array) -> int:
    return 1 if x.ndim == 3 else x.shape[-1]


@dataclasses.dataclass(frozen=True)
class MSE:
    """Weighted mean squared error, `sum w (p - r)^2 / sum w` (per channel value)."""

    name = "mse"
    least_squares = True

    def residuals(self, pred: Array, ref: Array, weight: Array) -> Array:
        w = _expand(weight, pred)
        total = weight.sum() * _channels(pred)
        return jnp.sqrt(safe_div(w, total)) * (pred - ref)

    def __call__(self, pred: Array, ref: Array, weight: Array) -> Array:
        return jnp.sum(self.residuals(pred, ref, weight) ** 2)

    def parts(self, pred: Array, ref: Array, weight: Array) -> tuple[Array, Array]:
        """Per frame `(sum w (p - r)^2, sum w x channels)`: the loss of any set
        of frames is `from_parts` of their sums (streamed, chunked losses)."""
        w = _expand(weight, pred)
        axes = tuple(range(1, pred.ndim))
        sq = jnp.sum(w * (pred - ref) ** 2, axis=axes)
        return sq, weight.sum(axis=(1, 2)) * _channels(pred)

    def from_parts(self, num, den):
        """The loss of frames whose `parts` sum to `num`, `den`."""
        return safe_div(jnp.asarray(num), jnp.asarray(den))

    def per_frame(self, pred: Array, ref: Array, weight: Array) -> Array:
        return safe_div(*self.parts(pred, ref, weight))


@dataclasses.dataclass(frozen=True)
class RelMSE:
    """Relative MSE `sum w (p - r)^2 / (r^2 + eps) / sum w` [Rousselle et al. 2011].

    `eps` (default 0.01) keeps dark pixels from dominating; the measure most
    denoising and rendering papers report for HDR images.
    """

    eps: float = 1e-2
    name = "relmse"
    least_squares = True

    def residuals(self, pred: Array, ref: Array, weight: Array) -> Array:
        w = _expand(weight, pred)
        total = weight.sum() * _channels(pred)
        return jnp.sqrt(safe_div(w, total)) * (pred - ref) / jnp.sqrt(ref**2 + self.eps)

    def __call__(self, pred: Array, ref: Array, weight: Array) -> Array:
        return jnp.sum(self.residuals(pred, ref, weight) ** 2)

    def parts(self, pred: Array, ref: Array, weight: Array) -> tuple[Array, Array]:
        """Per frame `(sum w (p - r)^2 / (r^2 + eps), sum w x channels)`."""
        w = _expand(weight, pred)
        axes = tuple(range(1, pred.ndim))
        sq = jnp.sum(w * (pred - ref) ** 2 / (ref**2 + self.eps), axis=axes)
        return sq, weight.sum(axis=(1, 2)) * _channels(pred)

    def from_parts(self, num, den):
        """The loss of frames whose `parts` sum to `num`, `den`."""
        return safe_div(jnp.asarray(num), jnp.asarray(den))

    def per_frame(self, pred: Array, ref: Array, weight: Array) -> Array:
        return safe_div(*self.parts(pred, ref, weight))


# -- SSIM -------------------------------------------------------------------------


def reinhard_srgb(x: Array) -> Array:
    """`x / (1 + x)` then sRGB encoding: `ssfx.testing.tonemap("reinhard")` in JAX."""
    x = jnp.maximum(x, 0.0)
    t = x / (1.0 + x)
    # sRGB OETF; the power branch is evaluated at a safe argument (double where).
    safe = jnp.where(t > 0.0031308, t, 1.0)
    return jnp.where(t > 0.0031308, 1.055 * safe ** (1 / 2.4) - 0.055, 12.92 * t)


def _box_mean(x: Float[Array, "*b h w"], win: int) -> Float[Array, "*b h2 w2"]:
    """Mean over every `win x win` window fully inside the image ('valid').

    Separable sums of static slices over the last two axes, all maps of a
    batch at once (measured on XLA:CPU, SSIM gradient at 512^2: 53 ms stacked
    vs 125 ms map by map; summed-area tables 60 ms and less accurate).
    """
    h, w = x.shape[-2:]
    rows = sum(x[..., i : h - win + 1 + i, :] for i in range(win))
    box = sum(rows[..., j : w - win + 1 + j] for j in range(win))
    return box / (win * win)


def ssim_map(
    a: Float[Array, "*b h w"],
    b: Float[Array, "*b h w"],
    *,
    data_range: float = 1.0,
    win_size: int = 7,
) -> Float[Array, "*b h2 w2"]:
    """The SSIM map of single-channel images (leading axes batched), inside the border.

    scikit-image's `structural_similarity` defaults [Wang et al. 2004]: a
    uniform `win_size` window, sample covariance (`N / (N - 1)`),
    `K1 = 0.01`, `K2 = 0.03`. Returns the `(h - win + 1, w - win + 1)` values
    that scikit-image averages (it crops `(win - 1) / 2` pixels per side).
    (Sums of squares minus squared sums lose digits in float32 on nearly
    constant windows: this runs in the dtype it is given.)
    """
    n = win_size * win_size
    cov = n / (n - 1.0)
    ux, uy, uxx, uyy, uxy = _box_mean(jnp.stack([a, b, a * a, b * b, a * b]), win_size)
    vx = cov * (uxx - ux * ux)
    vy = cov * (uyy - uy * uy)
    vxy = cov * (uxy - ux * uy)
    c1 = (0.01 * data_range) ** 2
    c2 = (0.03 * data_range) ** 2
    num = (2 * ux * uy + c1) * (2 * vxy + c2)
    den = (ux * ux + uy * uy + c1) * (vx + vy + c2)
    return num / den


@dataclasses.dataclass(frozen=True)
class SSIM:
    """`1 - SSIM` of the tonemapped images, averaged over frames and channels.

    The same SSIM as `ssfx.testing` reports (scikit-image's defaults, data
    range 1), differentiable: `tonemap="reinhard"` for radiance (the default),
    `None` for maps already in [0, 1] such as ambient visibility. The SSIM map
    is averaged with the weights of the window centres, inside the border.
    """

    tonemap: str | None = "reinhard"
    win_size: int = 7
    name = "ssim"
    least_squares = False

    def __post_init__(self):
        if self.tonemap not in ("reinhard", None):
            raise ValueError(
                f"SSIM tonemap must be 'reinhard' or None, got {self.tonemap!r}"
            )
        if not (isinstance(self.win_size, int) and self.win_size >= 3):
            raise ValueError(f"SSIM win_size must be an int >= 3, got {self.win_size}")
        if self.win_size % 2 == 0:
            raise ValueError(f"SSIM win_size must be odd, got {self.win_size}")

    def _map(self, x: Array) -> Array:
        return reinhard_srgb(x) if self.tonemap == "reinhard" else jnp.clip(x, 0, 1)

    def _frame(self, p: Array, r: Array, w: Array) -> tuple[Array, Array]:
        """`(sum of weighted SSIM over channels, sum of weights)` of one frame."""
        if p.shape[0] < self.win_size or p.shape[1] < self.win_size:
            raise ValueError(
                f"SSIM needs images of at least {self.win_size}x{self.win_size} "
                f"pixels, got {p.shape[0]}x{p.shape[1]}"
            )
        pad = (self.win_size - 1) // 2
        wc = w[pad : w.shape[0] - pad, pad : w.shape[1] - pad]
        p, r = self._map(p), self._map(r)
        if p.ndim == 2:
            p, r = p[..., None], r[..., None]
        # Channels first: one batched SSIM map for all of them.
        s = ssim_map(
            jnp.moveaxis(p, -1, 0), jnp.moveaxis(r, -1, 0), win_size=self.win_size
        )
        total = jnp.sum(wc * s)
        return total, wc.sum() * p.shape[-1]

    def parts(self, pred: Array, ref: Array, weight: Array) -> tuple[Array, Array]:
        """Per frame `(sum of weighted SSIM, sum of weights)`."""
        return jax.vmap(self._frame)(pred, ref, weight)

    def from_parts(self, num, den):
        """The loss of frames whose `parts` sum to `num`, `den`."""
        return 1.0 - safe_div(jnp.asarray(num), jnp.asarray(den))

    def per_frame(self, pred: Array, ref: Array, weight: Array) -> Array:
        return self.from_parts(*self.parts(pred, ref, weight))

    def __call__(self, pred: Array, ref: Array, weight: Array) -> Array:
        num, den = jax.vmap(self._frame)(pred, ref, weight)
        return 1.0 - safe_div(num.sum(), den.sum())


LOSSES = {"mse": MSE, "relmse": RelMSE, "ssim": SSIM}


def get_loss(loss) -> MSE | RelMSE | SSIM:
    """A loss object from its name (`"mse"`, `"relmse"`, `"ssim"`) or as given."""
    if isinstance(loss, MSE | RelMSE | SSIM):
        return loss
    if isinstance(loss, str) and loss in LOSSES:
        return LOSSES[loss]()
    raise ValueError(
        f"loss must be one of {', '.join(LOSSES)} or an ssfx.fit loss object, "
        f"got {loss!r}"
    )
