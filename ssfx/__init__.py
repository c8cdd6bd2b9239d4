"""ssfx: differentiable screen-space effects over G-buffer tensors, in JAX.

Public names are re-exported here; modules whose names start with `_` are
private.
"""

from . import aa as aa, ao as ao, dof as dof, fit as fit, io as io, ssr as ssr
from ._camera import Camera as Camera
from ._gbuffer import GBuffer as GBuffer
from ._safe import (
    safe_acos as safe_acos,
    safe_div as safe_div,
    safe_norm as safe_norm,
    safe_normalize as safe_normalize,
    safe_sqrt as safe_sqrt,
)
from ._sampling import (
    fetch_bilinear as fetch_bilinear,
    fetch_nearest as fetch_nearest,
    shift as shift,
)

__version__ = "0.1.0"
