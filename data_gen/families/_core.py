"""Families of seeded scenes: the `Family` record, draws, and the scene source.

A family's `draw(rng)` builds one candidate scene from a
`numpy.random.Generator`: a plain-data description (shapes, BSDFs, emitters,
`Transform`s, `Image`s, `TriangleMesh`es), a `CameraPath` and the objects
that move (`Mover`). `FamilyScene` (the `SceneSource` of scene
`f"{family}-{seed:05d}"`) draws attempt 0, 1, ... from generators seeded by
`(family, seed, attempt)` until a draw passes the placement check
(`_placement`), and serves its frames to `data_gen.render` like a built-in
scene. Only that check touches Mitsuba; everything else is numpy.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..description import Transform, content_hash
from ..scenes import CameraSpec, Frame, SceneError, SceneSource, frame_jitter
from . import _mesh, _placement
from ._placement import PlacementRanges

T = Transform

# Bump when a family's generator changes what a seed draws (part of every
# family frame's hash, and of the generator seeds: a new version is a new
# dataset).
FAMILIES_VERSION = 1
MAX_SEED = 2**31


class PlacementError(RuntimeError):
    """No draw of a family scene passed the placement check."""


def family_rng(
    family: str, seed: int, attempt: int, tag: str | None = None
) -> np.random.Generator:
    """The generator of draw `attempt` of scene `seed` of `family`.

    PCG64 seeded with 128 bits of `sha256("ssfx.families:v:family:seed:
    attempt")`: independent streams for neighbouring seeds and attempts,
    the same on every machine. A `tag` (`"lit"`: the lights of a lit
    variant) appends `":tag"`, a stream of its own; without it the stream
    is the draw's.
    """
    text = f"ssfx.families:{FAMILIES_VERSION}:{family}:{int(seed)}:{int(attempt)}"
    if tag is not None:
        text += f":{tag}"
    entropy = int.from_bytes(hashlib.sha256(text.encode()).digest()[:16], "little")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))


# -- draws ---------------------------------------------------------------------------


def _vec(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)  # type: ignore[return-value]


def _rotate_y(v: np.ndarray, angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]])


@dataclass(frozen=True)
class CameraPath:
    """A pinhole camera at frame `i`: still, or moving at constant rates.

    The origin orbits the vertical axis through `orbit_center` by
    `orbit_step_deg` per frame, then moves by `origin_step` (m per frame);
    the target moves by `target_step`. A still camera has all steps zero.
    """

    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_x_deg: float
    near: float = 0.01
    far: float = 10000.0
    origin_step: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_step: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orbit_center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orbit_step_deg: float = 0.0

    def __post_init__(self):
        for name in ("origin", "target", "origin_step", "target_step", "orbit_center"):
            object.__setattr__(self, name, _vec(getattr(self, name)))

    @property
    def moves(self) -> bool:
        return bool(
            self.orbit_step_deg or any(self.origin_step) or any(self.target_step)
        )

    def origin_at(self, index: int) -> np.ndarray:
        o = np.asarray(self.origin, np.float64)
        if self.orbit_step_deg:
            c = np.asarray(self.orbit_center, np.float64)
            o = c + _rotate_y(o - c, self.orbit_step_deg * index)
        return o + index * np.asarray(self.origin_step, np.float64)

    def target_at(self, index: int) -> np.ndarray:
        t = np.asarray(self.target, np.float64)
        return t + index * np.asarray(self.target_step, np.float64)

    def at(self, index: int) -> CameraSpec:
        return CameraSpec(
            T.look_at(self.origin_at(index), self.target_at(index), (0, 1, 0)),
            float(self.fov_x_deg),
            float(self.near),
            float(self.far),
        )


@dataclass(frozen=True)
class Mover:
    """An object that moves: description entry `key` (a shape with `to_world`),
    translated by `velocity` (m per frame) and spun by `spin_deg` per frame
    about the vertical through its centre."""

    key: str
    velocity: tuple[float, float, float]
    spin_deg: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "velocity", _vec(self.velocity))

    def to_world_at(self, base: Transform, index: int) -> Transform:
        centre = base.matrix[:3, 3]
        shift = index * np.asarray(self.velocity, np.float64)
        return (
            T.translate(centre + shift)
            @ T.rotate([0, 1, 0], self.spin_deg * index)
            @ T.translate(-centre)
            @ base
        )


@dataclass
class Draw:
    """One candidate scene of a family.

    `description` is frame 0's scene (plain data); `camera` the camera path;
    `movers` the objects whose `to_world` changes per frame; `hidden` names
    shapes the camera must not see directly (objects seen only in
    reflections); `references` extra references of every frame (`dof`);
    `info` family facts for `meta.json`.
    """

    description: dict
    camera: CameraPath
    movers: tuple[Mover, ...] = ()
    hidden: tuple[str, ...] = ()
    references: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def moves(self) -> bool:
        return bool(self.movers) or self.camera.moves

    def description_at(self, index: int) -> dict:
        if not self.movers or index == 0:
            return self.description
        d = dict(self.description)
        for m in self.movers:
            entry = dict(d[m.key])
            entry["to_world"] = m.to_world_at(
                self.description[m.key]["to_world"], index
            )
            d[m.key] = entry
        return d

    def moving_objects(self, index: int) -> dict:
        return {
            m.key: {
                "to_world": m.to_world_at(
                    self.description[m.key]["to_world"], index
                ).matrix.tolist(),
                "velocity_per_frame": list(m.velocity),
                "spin_deg_per_frame": float(m.spin_deg),
            }
            for m in self.movers
        }


# -- families -------------------------------------------------------------------------


@dataclass(frozen=True)
class Family:
    """A seeded generator of scenes, and what screen-space failure it exercises.

    - `name`: the scene-name prefix (`f"{name}-{seed:05d}"`).
    - `summary`: one line, for listings.
    - `doc`: one paragraph: what the family contains and which screen-space
      estimate it is there to break.
    - `draw`: `draw(rng) -> Draw`, numpy only.
    - `ranges`: the accepted placement numbers, with their reason.
    - `default_frames`: frames a render makes by default (8 for `motion`).
    - `max_attempts`: draws before `PlacementError`.
    """

    name: str
    summary: str
    doc: str
    draw: Callable[[np.random.Generator], Draw]
    ranges: PlacementRanges
    default_frames: int = 1
    max_attempts: int = 24

    def scene_name(self, seed: int) -> str:
        return f"{self.name}-{check_seed(seed):05d}"

    def scene(self, seed: int, *, lit: bool = False) -> FamilyScene:
        """Scene `seed` of this family (its draws resolve on first use);
        `lit`: its lit variant (`_lit`)."""
        return FamilyScene(self, seed, lit=lit)


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"a family seed must be an integer, got {seed!r}")
    if not 0 <= int(seed) < MAX_SEED:
        raise ValueError(f"a family seed must be in [0, 2**31), got {seed}")
    return int(seed)


@dataclass
class Resolved:
    """The accepted draw of a family scene and what its check measured."""

    draw: Draw
    attempt: int
    stats: dict[int, dict]  # frame -> placement numbers
    rejected: list[dict]
    check_s: float
    draw_s: float


_CACHE: OrderedDict[tuple, Resolved] = OrderedDict()
_LIT_CACHE: OrderedDict[tuple, object] = OrderedDict()  # lit variants' lights
_CACHE_SIZE = 64


def _checked_frames(family: Family, draw: Draw) -> list[int]:
    return list(range(family.default_frames)) if draw.moves else [0]


def load_description(description: dict):
    """`mi.load_dict` of a family description (current variant)."""
    import mitsuba as mi

    with _mesh.to_mitsuba(description) as d:
        return mi.load_dict(d)


def measure(family: Family, draw: Draw) -> tuple[dict[int, dict], list[str]]:
    """Placement numbers of every checked frame of `draw`, and its failures."""
    import mitsuba as mi

    from ..camera import make_sensor
    from ..gbuffer import material_table, render_gbuffer
    from ..variant import set_variant

    if mi.variant() is None:
        set_variant()
    stats: dict[int, dict] = {}
    problems: list[str] = []
    scene = table = None
    for i in _checked_frames(family, draw):
        if scene is None or (draw.movers and i > 0):
            scene = load_description(draw.description_at(i))
            table = material_table(scene)
        sensor = make_sensor(draw.camera.at(i), _placement.CHECK_RESOLUTION)
        gbuffer, _, aovs = render_gbuffer(scene, sensor, table=table)
        s = _placement.view_stats(
            gbuffer.view_z,
            np.asarray(gbuffer.coverage) > 0,
            gbuffer.position,
            gbuffer.geo_normal,
        )
        if draw.hidden:
            s.update(_hidden_stats(family, draw, i, scene, table, gbuffer, aovs))
        stats[i] = s
        if not _placement.finite_gbuffer(gbuffer):
            problems.append(f"frame {i}: non-finite G-buffer")
        problems += [f"frame {i}: {p}" for p in _placement.failures(s, family.ranges)]
    return stats, problems


def _hidden_stats(family, draw, index, scene, table, gbuffer, aovs) -> dict:
    """Which hidden shapes a view sees directly, and in its mirror directions.

    The mirror direction of the shading normal at every pixel with G-buffer
    roughness below 0.5 (metal and plastic, not diffuse) is traced once; the
    fraction of all pixels whose ray hits a hidden shape is
    `hidden_reflected`.
    """
    import drjit as dr
    import mitsuba as mi

    missing = [h for h in draw.hidden if h not in table.shape_names]
    if missing:
        raise RuntimeError(
            f"{family.name}: hidden shapes {missing} are not in the loaded scene "
            "under their names (merged meshes lose their ids: hide analytic "
            "shapes with a BSDF of their own)"
        )
    seen = {table.shape_names[k - 1] for k in np.unique(aovs["shape_index"]) if k > 0}
    covered = np.asarray(gbuffer.coverage) > 0
    mask = covered & (np.asarray(gbuffer.roughness) < 0.5)
    p = np.asarray(gbuffer.position, np.float64)[mask]
    n = np.asarray(gbuffer.normal, np.float64)[mask]
    eye = draw.camera.at(index).to_world.matrix[:3, 3]
    v = eye - p
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    d = 2 * np.sum(n * v, axis=-1, keepdims=True) * n - v
    o = p + np.asarray(gbuffer.geo_normal, np.float64)[mask] * 1e-3
    hidden_shapes = [table.shapes[table.shape_names.index(h)] for h in draw.hidden]
    hits = 0
    if len(p) and mi.variant().startswith("scalar"):
        ptrs = {int(sh.ptr) for sh in hidden_shapes}
        for oi, di in zip(o, d, strict=True):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*oi), mi.Vector3f(*di)))
            hits += int(si.is_valid() and int(si.shape.ptr) in ptrs)
    elif len(p):
        ray = mi.Ray3f(
            mi.Point3f(*(mi.Float(c.astype(np.float32)) for c in o.T)),
            mi.Vector3f(*(mi.Float(c.astype(np.float32)) for c in d.T)),
        )
        si = scene.ray_intersect(ray)
        hit = dr.zeros(mi.Bool, len(p))
        for shape in hidden_shapes:
            hit |= si.is_valid() & (si.shape == mi.ShapePtr(shape))
        hits = int(np.count_nonzero(np.asarray(hit)))
    return {
        "hidden_seen": sorted(set(draw.hidden) & seen),
        "hidden_reflected": hits / mask.size,
        "hidden_reflected_px": hits,
    }


def resolve(family: Family, seed: int, attempt: int | None = None) -> Resolved:
    """The first draw of scene `seed` that passes the check (cached).

    With `attempt`, that draw is taken unchecked (no Mitsuba): for workers
    that rebuild a scene whose accepted attempt is recorded already.
    """
    key = (family.name, seed, attempt)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    rejected: list[dict] = []
    draw_s = check_s = 0.0
    result = None
    attempts = [attempt] if attempt is not None else range(family.max_attempts)
    problems: list[str] = []
    for k in attempts:
        t = time.perf_counter()
        draw = family.draw(family_rng(family.name, seed, k))
        draw_s += time.perf_counter() - t
        if attempt is not None:
            result = Resolved(draw, k, {}, [], 0.0, draw_s)
            break
        t = time.perf_counter()
        stats, problems = measure(family, draw)
        check_s += time.perf_counter() - t
        if not problems:
            result = Resolved(draw, k, stats, rejected, check_s, draw_s)
            break
        rejected.append({"attempt": k, "failures": problems[:4]})
    if result is None:
        raise PlacementError(
            f"{family.name}-{seed:05d}: no draw passed the placement check in "
            f"{family.max_attempts} attempts (last: {'; '.join(problems[:3])})"
        )
    _CACHE[key] = result
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return result


class FamilyScene(SceneSource):
    """Scene `seed` of a family, as a `SceneSource` (`data_gen.render`).

    `family` is the family's name, `spec` its `Family`, `seed` the seed;
    `attempt` (optional) takes that draw unchecked. Frame `i` is the
    accepted draw at frame `i` (movers moved, camera on its
    path) with the TAA jitter of frame `i`; its `info` records the family,
    seed, attempt and the placement numbers measured for it (frames the check
    did not cover, beyond a moving scene's default frames or the jittered
    repeats of a still one, say which frame's numbers they carry). The info
    holds no timings, so that it is the same in every run (the check's cost
    is on `resolved().check_s`).

    `lit=True` is the scene's lit variant, `f"{family}-{seed:05d}-lit"`: the
    same accepted draw with its emitters replaced by point and spot lights
    and a constant environment, and its BSDFs mapped to what `ssfx.shade`
    shades (`_lit`); its `info` adds `"lighting": "lit"` and `"lit"` (the
    lights drawn, the emitters removed, the material mapping).
    """

    def __init__(
        self,
        family: Family,
        seed: int,
        *,
        attempt: int | None = None,
        lit: bool = False,
    ):
        if not isinstance(lit, bool):
            raise ValueError(f"`lit` must be True or False, got {lit!r}")
        self.spec = family
        self.family = family.name
        self.seed = check_seed(seed)
        self.attempt = attempt
        self.lit = lit
        self.name = family.scene_name(self.seed)
        self.description = f"{family.name} family, seed {self.seed}: {family.summary}"
        if lit:
            self.name += "-lit"
            self.description += (
                " (lit variant: point and spot lights, a constant environment)"
            )
        self.default_frames = family.default_frames
        self.film_size = None

    def __repr__(self) -> str:
        return f"FamilyScene({self.name!r})"

    def resolved(self) -> Resolved:
        return resolve(self.spec, self.seed, self.attempt)

    def lit_lights(self):
        """The lights of the lit variant (`_lit.LitLights`; cached)."""
        from . import _lit

        r = self.resolved()
        key = (self.family, self.seed, r.attempt)
        if key not in _LIT_CACHE:
            _LIT_CACHE[key] = _lit.draw_lights(
                self.family, self.seed, r.attempt, r.draw.description, r.draw.camera
            )
            while len(_LIT_CACHE) > _CACHE_SIZE:
                _LIT_CACHE.popitem(last=False)
        _LIT_CACHE.move_to_end(key)
        return _LIT_CACHE[key]

    def placement_info(self, index: int) -> dict:
        r = self.resolved()
        base = {
            "resolution": list(_placement.CHECK_RESOLUTION),
            "ranges": self.spec.ranges.as_dict(),
            "attempt": r.attempt,
            "rejected_draws": len(r.rejected),
            "rejected": r.rejected,
        }
        if not r.stats:
            return {**base, "checked": False}
        measured = index if index in r.stats else max(r.stats)
        if not r.draw.moves:
            measured = 0
        return {
            **base,
            "checked": True,
            "checked_frames": sorted(r.stats),
            "frame_measured": measured,
            **r.stats[measured],
        }

    def frame(self, index: int) -> Frame:
        if index < 0:
            raise ValueError(f"frame index must be >= 0, got {index}")
        r = self.resolved()
        desc = r.draw.description_at(index)
        info = {
            "family": self.family,
            "seed": self.seed,
            "attempt": r.attempt,
            "families_version": FAMILIES_VERSION,
            "placement": self.placement_info(index),
            **r.draw.info,
        }
        if r.draw.movers:
            info["moving_objects"] = r.draw.moving_objects(index)
        if r.draw.hidden:
            info["hidden_objects"] = list(r.draw.hidden)
        if self.lit:
            from ._lit import LIT_VERSION, lit_description

            lights = self.lit_lights()
            desc, facts = lit_description(desc, lights)
            info["lighting"] = "lit"
            info["lit"] = {**lights.info, **facts}
            source_hash = content_hash(
                "family",
                self.family,
                FAMILIES_VERSION,
                "lit",
                LIT_VERSION,
                _mesh.canonical_description(desc),
            )
        else:
            source_hash = content_hash(
                "family",
                self.family,
                FAMILIES_VERSION,
                _mesh.canonical_description(desc),
            )
        return Frame(
            scene=self.name,
            index=index,
            source_hash=source_hash,
            camera=r.draw.camera.at(index),
            jitter_px=frame_jitter(index),
            references={"beauty": {}, **r.draw.references},
            info=info,
            description=desc,
        )

    def load(self, frame: Frame):
        return load_description(frame.description)


def unknown_family(name: str, known) -> SceneError:
    return SceneError(f"unknown family {name!r}; families: {', '.join(known)}")
