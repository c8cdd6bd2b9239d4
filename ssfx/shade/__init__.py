"""Deferred shading: a differentiable lighting pass over the G-buffer.

`shade(gbuffer, camera, lights, materials, *, visibility, config)` sums the
direct light of point, spot and directional lights (and a constant
environment term) reflected toward the camera, with Mitsuba's `diffuse`,
`roughconductor` and `roughplastic` BRDFs (GGX) from a material-id table;
brute force or with tiled or clustered light culling (`ShadeConfig`).
`shadow_visibility` filters a shadow map (PCF) into a light's shadow term;
`shadow_terms` does it for every light of a frame. `specular_albedo` is a
GGX lobe's directional albedo (the reflections of `ssfx.frame`).
`shade_inputs` reads a frame folder's lights, materials and shadow maps
(the `shade` task's inputs).
"""

from ._brdf import (
    TRANSMITTANCE_RES as TRANSMITTANCE_RES,
    fresnel_conductor as fresnel_conductor,
    fresnel_dielectric as fresnel_dielectric,
    ggx_d as ggx_d,
    rough_transmittance as rough_transmittance,
    smith_g1 as smith_g1,
    specular_albedo as specular_albedo,
)
from ._scene import (
    EMITTER_TYPES as EMITTER_TYPES,
    MODELS as MODELS,
    POINT_CONE as POINT_CONE,
    WINDOW_ERROR as WINDOW_ERROR,
    Lights as Lights,
    Materials as Materials,
    bounded_radius as bounded_radius,
    light_index as light_index,
)
from ._shade import (
    CULLING as CULLING,
    LightLists as LightLists,
    ShadeConfig as ShadeConfig,
    light_lists as light_lists,
    shade as shade,
)
from ._shadow import (
    PROJECTIONS as PROJECTIONS,
    ShadowConfig as ShadowConfig,
    ShadowMap as ShadowMap,
    ShadowParams as ShadowParams,
    group_shadow_maps as group_shadow_maps,
    shadow_terms as shadow_terms,
    shadow_visibility as shadow_visibility,
)
from ._task import (
    DELTA_TYPES as DELTA_TYPES,
    ShadeInputs as ShadeInputs,
    ShadeTaskConfig as ShadeTaskConfig,
    ShadeTaskParams as ShadeTaskParams,
    scaled_lights as scaled_lights,
    shade_inputs as shade_inputs,
)
