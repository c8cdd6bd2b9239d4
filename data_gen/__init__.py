"""data_gen: G-buffers and path-traced references from Mitsuba 3.

The project's only Mitsuba client (`ssfx` never imports Mitsuba). Mitsuba is
imported lazily, after `choose_variant()` has picked a variant that works here.

Main entry points:

- `list_scenes()`: the built-in procedural scenes and what each stresses;
  `list_families()`: the seeded scene families (`data_gen.families`), whose
  scenes `FAMILY-NNNNN` render like built-ins; `export_family`/`export_xml`
  write a scene as Mitsuba 3 XML.
- `render_scene(scene, out_dir, ...)`: frame folders with `gbuffer.exr`,
  `ref_beauty.exr`, `meta.json` and PNG previews (resumable); with
  `refs=("beauty", "ao")` also `ref_ao.exr`, the ray-traced ambient visibility.
- `render_ao(mi_scene, gbuffer, camera, radii=...)`: that ambient visibility
  and its standard error at a G-buffer's points (no files); `read_ao(path)`
  reads `ref_ao.exr` back without Mitsuba.
- `render_ssr(mi_scene, gbuffer, camera, spp=...)`: ray-traced reflections
  along the G-buffer's GGX lobes (`refs=("beauty", "ssr")` writes
  `ref_ssr.exr`); `read_ssr(path)` reads it back without Mitsuba.
- `render_direct(mi_scene, sensor)` and `render_shadow_maps(mi_scene, size)`:
  the delta lights' direct illumination at the G-buffer's points and their
  depth maps (`refs=("beauty", "direct")` writes `ref_direct.exr` and
  `shadow_maps.exr`); `read_direct` and `read_shadow_maps` read them back
  without Mitsuba; `emitter_table(mi_scene)` is `meta.json`'s `emitters`.
- `render_gbuffer(scene, sensor)`: an `ssfx.GBuffer` and `ssfx.Camera` from a
  loaded Mitsuba scene and sensor (no files).
- `load_frame(scene, index, resolution)`: a loaded scene, sensor and frame
  spec, for tests and notebooks.

The frame folders' files, layers and `meta.json` are those of `ssfx.frames`
(the one schema that readers use too: `ssfx.frames.read_frame(folder)`).
"""

from __future__ import annotations

from .ao import (
    read_ao as read_ao,
    read_ao_settings as read_ao_settings,
    render_ao as render_ao,
    write_ao as write_ao,
)
from .beauty import render_reference as render_reference
from .camera import (
    camera_from_sensor as camera_from_sensor,
    camera_from_spec as camera_from_spec,
    make_sensor as make_sensor,
    sensor_dict as sensor_dict,
)
from .direct import (
    emitter_table as emitter_table,
    read_direct as read_direct,
    read_shadow_maps as read_shadow_maps,
    render_direct as render_direct,
    render_shadow_maps as render_shadow_maps,
)
from .gbuffer import (
    material_table as material_table,
    mitsuba_aovs as mitsuba_aovs,
    render_gbuffer as render_gbuffer,
)
from .render import (
    DEFAULT_RESOLUTION as DEFAULT_RESOLUTION,
    DEFAULT_SPP as DEFAULT_SPP,
    REFS as REFS,
    FrameConflictError as FrameConflictError,
    render_frame as render_frame,
    render_scene as render_scene,
)
from .scenes import (
    BUILTIN_SCENES as BUILTIN_SCENES,
    CameraSpec as CameraSpec,
    Frame as Frame,
    SceneError as SceneError,
    XmlScene as XmlScene,
    get_scene as get_scene,
    list_families as list_families,
    list_scenes as list_scenes,
)
from .ssr import read_ssr as read_ssr, render_ssr as render_ssr
from .variant import choose_variant as choose_variant, set_variant as set_variant
from .xml_export import export_family as export_family, export_xml as export_xml


def load_frame(
    scene,
    index: int = 0,
    resolution: tuple[int, int] = DEFAULT_RESOLUTION,
    *,
    variant: str | None = None,
    jitter_px: tuple[float, float] | None = None,
    camera: CameraSpec | None = None,
):
    """Load frame `index` of a scene and make its sensor.

    **Arguments:**

    - `scene`: a built-in name, an XML path, or a scene source.
    - `index`: the frame (its jitter unless `jitter_px` is given).
    - `resolution`: `(width, height)`.
    - `variant`: Mitsuba variant (default `choose_variant()`).
    - `jitter_px`, `camera`: override the frame's jitter and camera (tests use
      these to vary the fov and the principal point).

    **Returns:** `(mi_scene, sensor, frame)`.
    """
    set_variant(variant)
    source = get_scene(scene)
    frame = source.frame(index)
    spec = camera or frame.camera
    jitter = frame.jitter_px if jitter_px is None else jitter_px
    sensor = make_sensor(spec, tuple(resolution), jitter_px=tuple(jitter))
    return source.load(frame), sensor, frame


def render_all(out_dir, **kwargs) -> dict[str, list]:
    """`render_scene` for every built-in scene; returns name -> frame folders."""
    return {name: render_scene(name, out_dir, **kwargs) for name in BUILTIN_SCENES}
