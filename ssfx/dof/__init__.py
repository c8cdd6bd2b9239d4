"""Depth of field: the thin-lens circle of confusion and a depth-aware gather.

`dof(gbuffer, camera, color, params, *, config=DoFConfig())` blurs a pinhole
render as Mitsuba's `thinlens` sensor with the same aperture radius and focus
distance would see it, with the exact dense gather (the default) or a spiral
of `DoFConfig(taps=...)` taps per pixel (see `ssfx/dof/_dof.py` for the estimator).
"""

from ._dof import (
    CENTRE_RADIUS_PX as CENTRE_RADIUS_PX,
    DOWNSAMPLE_FACTORS as DOWNSAMPLE_FACTORS,
    MIN_TAPS as MIN_TAPS,
    SPIRAL_TAPS as SPIRAL_TAPS,
    DoFConfig as DoFConfig,
    DoFParams as DoFParams,
    circle_of_confusion as circle_of_confusion,
    dof as dof,
)
