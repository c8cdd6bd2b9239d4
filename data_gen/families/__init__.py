"""Procedural scene families: seeded generators of informative views.

Each family (`FAMILIES`, in the order interiors, thin, clutter, architecture,
terrain, reflective, textured, motion) draws Mitsuba scenes from a seed and
documents the screen-space failure it is there to exercise (`Family.doc`;
`docs/datasets.md` shows a contact sheet of each). Scene `seed` of family
`F` is named `f"{F}-{seed:05d}"` (`interiors-00017`), and its lit variant
`f"{F}-{seed:05d}-lit"` (`interiors-00017-lit`: the same draw with point and
spot lights and a constant environment in place of its emitters, and BSDFs
that `ssfx.shade` shades; `_lit`); `data_gen.scenes.get_scene` resolves
such names to a `FamilyScene`, which renders through `data_gen.render` like
a built-in scene.

How a scene is made:

1. Draw `k = 0, 1, ...` builds a plain-data description (shapes, BSDFs,
   emitters, `Transform`s, `Image`s and `TriangleMesh`es: numpy only) and a
   camera path from `numpy.random.Generator(PCG64(...))` seeded by
   `sha256(family, seed, k)` (`family_rng`). The same seed always gives the
   same description and the same `Frame.content_hash`.
2. The placement check (the only step that runs Mitsuba) renders a 32x24
   G-buffer of every checked frame and measures coverage, depth ratio and
   silhouette density (`_placement`), against the family's stated ranges
   (`Family.ranges`, with the reason). A draw that misses is drawn again
   from the next `k`, up to `Family.max_attempts` (then `PlacementError`).
3. The accepted draw's numbers, its attempt and the rejected draws go to
   each frame's `info` (and so to `meta.json`).

`export_family` (in `data_gen.xml_export`) writes any family scene as a
Mitsuba 3 XML file.
"""

from __future__ import annotations

import re

from . import (
    _architecture,
    _clutter,
    _interiors,
    _lit,
    _motion,
    _reflective,
    _terrain,
    _textured,
    _thin,
)
from ._core import (
    FAMILIES_VERSION as FAMILIES_VERSION,
    CameraPath as CameraPath,
    Draw as Draw,
    Family as Family,
    FamilyScene as FamilyScene,
    Mover as Mover,
    PlacementError as PlacementError,
    family_rng as family_rng,
    load_description as load_description,
)
from ._mesh import TriangleMesh as TriangleMesh
from ._placement import (
    CHECK_RESOLUTION as CHECK_RESOLUTION,
    PlacementRanges as PlacementRanges,
    view_stats as view_stats,
)

FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        _interiors.FAMILY,
        _thin.FAMILY,
        _clutter.FAMILY,
        _architecture.FAMILY,
        _terrain.FAMILY,
        _reflective.FAMILY,
        _textured.FAMILY,
        _motion.FAMILY,
    )
}

# FAMILY-digits, then optionally -suffix (a word: paths such as
# `x-00001-v2.xml` are no family names).
_NAME = re.compile(r"^([a-z][a-z_]*)-(\d+)(?:-([A-Za-z0-9_]*))?$")


def list_families() -> dict[str, str]:
    """Family names and their one-line summaries, in `FAMILIES` order."""
    return {name: f.summary for name, f in FAMILIES.items()}


def get_family(name: str) -> Family:
    """The family called `name` (`ValueError` naming the known ones)."""
    from ..scenes import SceneError

    if isinstance(name, Family):
        return name
    if name not in FAMILIES:
        raise SceneError(f"unknown family {name!r}; families: {', '.join(FAMILIES)}")
    return FAMILIES[name]


def scene_name(family: str, seed: int) -> str:
    """`f"{family}-{seed:05d}"`, checked."""
    return get_family(family).scene_name(seed)


def parse_scene_name(name: str) -> tuple[str, int] | tuple[str, int, bool] | None:
    """`(family, seed)` of a family scene name, `(family, seed, True)` of a
    lit variant's (`FAMILY-NNNNN-lit`); None when `name` is not one.

    `family_scene(*parse_scene_name(name))` is the scene either way. A name
    of the form `word-digits[-suffix]` whose word is no family is None; one
    whose seed is not written with (at least) five digits, or whose suffix
    is not `lit`, is an error naming what is expected.
    """
    from ..scenes import SceneError

    m = _NAME.match(name) if isinstance(name, str) else None
    if m is None:
        return None
    family, digits, suffix = m.group(1), m.group(2), m.group(3)
    if family not in FAMILIES:
        return None
    seed = int(digits)
    tail = "" if suffix is None else f"-{_lit.LIT_SUFFIX}"
    if suffix is not None and suffix != _lit.LIT_SUFFIX:
        raise SceneError(
            f"family scene {name!r}: unknown suffix {'-' + suffix!r}; a family "
            f"scene is FAMILY-NNNNN or FAMILY-NNNNN-{_lit.LIT_SUFFIX} (its lit "
            f"variant), e.g. {family}-{seed:05d} or "
            f"{family}-{seed:05d}-{_lit.LIT_SUFFIX}"
        )
    if digits != f"{seed:05d}":
        raise SceneError(
            f"family scene {name!r}: write the seed with five digits, "
            f"{family}-{seed:05d}{tail}"
        )
    return (family, seed) if suffix is None else (family, seed, True)


def family_scene(name: str, seed: int | None = None, lit: bool = False) -> FamilyScene:
    """`family_scene("interiors-00017")` or `family_scene("interiors", 17)`;
    the lit variant: `family_scene("interiors-00017-lit")` or
    `family_scene("interiors", 17, lit=True)`."""
    from ..scenes import SceneError

    if seed is None:
        parsed = parse_scene_name(name)
        if parsed is None:
            raise SceneError(
                f"{name!r} is not a family scene name (FAMILY-NNNNN or "
                f"FAMILY-NNNNN-{_lit.LIT_SUFFIX} with FAMILY one of "
                f"{', '.join(FAMILIES)})"
            )
        if lit and len(parsed) == 2:
            parsed = (*parsed, True)
        return family_scene(*parsed)
    if not isinstance(lit, bool):
        raise SceneError(f"family_scene: `lit` must be True or False, got {lit!r}")
    return get_family(name).scene(seed, lit=lit)
