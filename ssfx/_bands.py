"""Row bands: a per-pixel image program evaluated a band of rows at a time.

Reverse mode stores an effect's intermediates for every pixel at once; for a
1080p frame that is gigabytes. Most effects read only a few rows around each
output row, so the image can be processed in bands of `tile` output rows,
each from a window of `tile + 2 halo` rows, with `lax.map` (one band after
the other) and `jax.checkpoint` (each band's intermediates recomputed in the
backward pass): reverse mode then holds one band's intermediates at a time.

A band's output equals the whole image's on every row that lies at least
`halo` rows from a window edge that is not an image edge: the same arithmetic
on the same pixels. Windows are moved inside the image at its top and bottom,
and the last band overlaps the one before it instead of running off the
image, so every kept row satisfies that.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array


def row_bands(
    fn: Callable[[Any, Array], Array], tree: Any, height: int, tile: int, halo: int
) -> Array:
    """`fn(tree, 0)` computed in bands of `tile` output rows.

    **Arguments:**

    - `fn(window, row0)`: the program on a window of rows: `window` is `tree`
      with every leaf sliced to rows `[row0, row0 + tile + 2 halo)` of its
      first axis; `row0` (a traced int32) is the window's first image row.
      Returns an array whose first axis is the window's rows.
    - `tree`: a pytree of per-pixel arrays with `height` rows on axis 0
      (`None` leaves allowed).
    - `tile`, `halo`: output rows per band and the rows each output row
      depends on, above and below.

    **Returns:** the `height`-row result. Callers process small images whole
    (`height <= tile + 2 halo`): this function requires a window that fits.
    """
    win = tile + 2 * halo
    if height < win:
        raise ValueError(f"row_bands: height {height} < the window {win} rows")
    n = -(-height // tile)
    out_start = np.minimum(np.arange(n) * tile, height - tile)
    win_start = np.clip(out_start - halo, 0, height - win)

    @jax.checkpoint
    def band(starts):
        row0, offset = starts
        window = jax.tree.map(
            lambda x: jax.lax.dynamic_slice_in_dim(x, row0, win, axis=0), tree
        )
        out = fn(window, row0)
        return jax.lax.dynamic_slice_in_dim(out, offset, tile, axis=0)

    starts = (
        jnp.asarray(win_start, jnp.int32),
        jnp.asarray(out_start - win_start, jnp.int32),
    )
    bands = jax.lax.map(band, starts)  # (n, tile, ...)
    full = bands[:-1].reshape((-1,) + bands.shape[2:])
    last = bands[-1][(n - 1) * tile - int(out_start[-1]) :]
    return jnp.concatenate([full, last], axis=0)
