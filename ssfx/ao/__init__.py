"""Screen-space ambient occlusion: SSAO, HBAO, GTAO and SAO.

Every effect estimates the same ambient visibility as the ray-traced reference
(`data_gen/ao.py`), with the conventions documented in `ssfx/ao/_common.py`:
`effect(gbuffer, camera, params, *, radius, config, key)`, output `(h, w)` in
[0, 1] with 1 unoccluded, sky pixels exactly 1, `radius` an input in world
units (the fitted `radius_multiplier` scales it), off-screen samples dropped
and the rest renormalised, sky samples unoccluded, `key=None` meaning
`jax.random.key(0)`.
"""

from ._common import (
    FALLOFFS as FALLOFFS,
    falloff as falloff,
    tiled_noise as tiled_noise,
)
from ._denoise import gtao_accumulate as gtao_accumulate
from ._gtao import GTAOConfig as GTAOConfig, GTAOParams as GTAOParams, gtao as gtao
from ._hbao import HBAOConfig as HBAOConfig, HBAOParams as HBAOParams, hbao as hbao
from ._sao import SAOConfig as SAOConfig, SAOParams as SAOParams, sao as sao
from ._ssao import SSAOConfig as SSAOConfig, SSAOParams as SSAOParams, ssao as ssao
