"""Antialiasing: morphological (MLAA) and temporal (TAA), and a flicker metric.

Both effects take linear RGB `(h, w, 3)` images of point samples (one shading
sample per pixel, as a deferred renderer makes them) and are deterministic.
`taa_seq_task` is TAA's objective over whole sequences (error after a warm-up
plus a weighted flicker term), for `ssfx.fit.fit`.
"""

from ._color import (
    perceptual_luma as perceptual_luma,
    rgb_to_ycocg as rgb_to_ycocg,
    ycocg_to_rgb as ycocg_to_rgb,
)
from ._metrics import (
    flicker as flicker,
    flicker_map as flicker_map,
    static_mask as static_mask,
)
from ._mlaa import (
    MLAAConfig as MLAAConfig,
    MLAAParams as MLAAParams,
    detect_edges as detect_edges,
    mlaa as mlaa,
)
from ._taa import (
    TAAConfig as TAAConfig,
    TAAFrame as TAAFrame,
    TAAParams as TAAParams,
    TAAState as TAAState,
    taa_init as taa_init,
    taa_sequence as taa_sequence,
    taa_update as taa_update,
)
from ._task import (
    taa_seq_loss as taa_seq_loss,
    taa_seq_sample as taa_seq_sample,
    taa_seq_scores as taa_seq_scores,
    taa_seq_task as taa_seq_task,
)
