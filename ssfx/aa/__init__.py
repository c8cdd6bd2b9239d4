"""Antialiasing: morphological (MLAA) and temporal (TAA), and a flicker metric.

Both effects take linear RGB `(h, w, 3)` images of point samples (one shading
sample per pixel, as a deferred renderer makes them) and are deterministic.
"""

from ._color import (
    perceptual_luma as perceptual_luma,
    rgb_to_ycocg as rgb_to_ycocg,
    ycocg_to_rgb as ycocg_to_rgb,
)
from ._metrics import flicker as flicker, static_mask as static_mask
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
