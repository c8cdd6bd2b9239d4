"""Lit variants of family scenes: delta lights and a constant environment.

Scene `f"{family}-{seed:05d}-lit"` is the accepted draw of
`f"{family}-{seed:05d}"` (same geometry, camera path, movers and placement
check) relit with only what the deferred-shading pass `ssfx.shade` models:

1. Every emitter of the draw is removed: environment maps, constant skies,
   the directional sun, and the area emitters of shapes (the shape stays,
   without its emitter; a shape left with no BSDF gets a diffuse grey 0.8).
2. `light_0_point`, ..., `light_k_spot`, `light_n_constant` are added ahead
   of every other entry (the order of `data_gen.scenes._lights`, and so of
   `meta.json`'s `emitters`): 2-4 point lights, 1-2 spot lights and one
   `constant` environment of grey radiance 0.15-0.5. Each delta light
   gives an irradiance of 0.3-1.5 W/m^2 (slightly tinted RGB) at normal
   incidence at the aim point (`I = E d^2`); a spot's axis is within half
   its beam width of the aim point, so the aim point is in its full beam.
3. BSDFs map to the models `ssfx.shade` evaluates: smooth `plastic` becomes
   `roughplastic` (GGX, alpha 0.05, its other fields kept); every
   `roughconductor` and `roughplastic` gets `distribution: "ggx"` (Mitsuba's
   default is Beckmann); `diffuse` and smooth `conductor` stay; anything
   else (dielectric) stays and is listed in the frame's `info`.

The aim point is the camera target of frame 0, or, when the camera's
central ray hits a surface before it, that hit pulled 1% of the way back
towards the camera. A light is drawn around it: at 0.25-1.5x the camera's
distance to it horizontally, on the camera's side (azimuth within 100
degrees of the camera's), 0.5-3 m above it (times the camera distance / 5
where that exceeds 1: terrain views are tens of metres deep). A candidate
is rejected, and drawn again (up to `MAX_TRIES`), when the loaded base
scene blocks its segment to the aim point, when it is closer than
`clearance` to a surface along any axis, or when at least three of its six
axis rays first hit a back face (inside a closed shape). The draws come
from `family_rng(family, seed, attempt, tag="lit")`: a stream of their
own, so the base draw is untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..description import Transform
from ._core import PlacementError, family_rng, load_description

T = Transform

LIT_SUFFIX = "lit"
# Part of every lit frame's hash: bump when what a lit variant draws changes.
LIT_VERSION = 1

EMITTER_TYPES = frozenset(
    {
        "area",
        "constant",
        "directional",
        "directionalarea",
        "envmap",
        "point",
        "projector",
        "spot",
        "sunsky",
    }
)
ENVIRONMENT = (0.15, 0.5)  # grey radiance of the constant environment
POINT_LIGHTS = (2, 4)
SPOT_LIGHTS = (1, 2)
IRRADIANCE = (0.3, 1.5)  # W/m^2 at the aim point, per light
TINT = 0.08  # each channel within +-8% of the mean
CUTOFF_DEG = (25.0, 45.0)
BEAM_FRACTION = (0.6, 0.8)  # beam_width / cutoff_angle
LATERAL = (0.25, 1.5)  # horizontal distance to the aim point / camera distance
HEIGHT_M = (0.5, 3.0)  # above the aim point (times max(1, camera distance / 5))
AZIMUTH_DEG = 100.0  # from the camera's azimuth around the aim point
MAX_TRIES = 64  # candidates per light
SMOOTH_PLASTIC_ALPHA = 0.05
EMITTER_SHAPE_GREY = 0.8


class LightPlacementError(PlacementError):
    """No candidate position of a lit variant's light passed its tests."""


@dataclass(frozen=True)
class LitLights:
    """The lights of a lit variant: description entries (in order) and facts."""

    entries: dict
    info: dict


# -- description ----------------------------------------------------------------------


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(v) for v in c]}


def map_bsdf(bsdf: dict) -> tuple[dict, str | None, bool]:
    """`(bsdf', change, supported)`: `bsdf` in the models `ssfx.shade` shades.

    `change` says what was changed (None: nothing); `supported` is false for
    a BSDF left as it is that the lighting pass cannot shade.
    """
    kind = bsdf.get("type")
    if kind == "twosided":
        inner, change, ok = map_bsdf(bsdf["bsdf"])
        return {**bsdf, "bsdf": inner}, change, ok
    if kind == "plastic":
        fields = {k: v for k, v in bsdf.items() if k != "type"}
        out = {
            "type": "roughplastic",
            "distribution": "ggx",
            "alpha": SMOOTH_PLASTIC_ALPHA,
            **fields,
        }
        return out, f"plastic -> roughplastic (ggx, alpha {SMOOTH_PLASTIC_ALPHA})", True
    if kind in ("roughconductor", "roughplastic"):
        if bsdf.get("distribution") == "ggx":
            return bsdf, None, True
        was = bsdf.get("distribution", "beckmann (default)")
        return (
            {**bsdf, "distribution": "ggx"},
            f"{kind}: distribution {was} -> ggx",
            True,
        )
    if kind in ("diffuse", "conductor"):
        return bsdf, None, True
    return bsdf, None, False


def _bsdf_kind(bsdf: dict) -> str:
    kind = bsdf.get("type", "?")
    if kind == "twosided":
        return f"twosided {_bsdf_kind(bsdf['bsdf'])}"
    return str(kind)


def strip_and_map(description: dict) -> tuple[dict, dict]:
    """The description without emitters, its BSDFs mapped, and what changed.

    Returns `(description', facts)`: `facts["removed_emitters"]` lists
    `{"key", "type"}` of the emitters taken out; `facts["materials"]` the
    BSDF changes (`"mapped"`: key -> change), the shapes that lost an
    emitter and got the grey BSDF (`"emitter_shapes_grey"`) and the BSDFs
    the lighting pass cannot shade (`"unsupported"`: key -> type).
    """
    out: dict = {}
    removed: list[dict] = []
    mapped: dict[str, str] = {}
    unsupported: dict[str, str] = {}
    grey: list[str] = []
    for key, value in description.items():
        if not isinstance(value, dict):
            out[key] = value
            continue
        if value.get("type") in EMITTER_TYPES:
            removed.append({"key": key, "type": value["type"]})
            continue
        entry = dict(value)
        if "emitter" in entry:
            emitter = entry.pop("emitter")
            removed.append(
                {"key": key, "type": f"{emitter.get('type')} on {entry.get('type')}"}
            )
            if "bsdf" not in entry:
                entry["bsdf"] = {
                    "type": "diffuse",
                    "reflectance": _rgb([EMITTER_SHAPE_GREY] * 3),
                }
                grey.append(key)
        if isinstance(entry.get("bsdf"), dict):
            bsdf, change, ok = map_bsdf(entry["bsdf"])
            entry["bsdf"] = bsdf
            if change is not None:
                mapped[key] = change
            if not ok:
                unsupported[key] = _bsdf_kind(bsdf)
        out[key] = entry
    facts = {
        "removed_emitters": removed,
        "materials": {
            "mapped": mapped,
            "emitter_shapes_grey": grey,
            "unsupported": unsupported,
        },
    }
    return out, facts


def lit_description(description: dict, lights: LitLights) -> tuple[dict, dict]:
    """`(description', facts)`: `description` relit by `lights` (see module)."""
    stripped, facts = strip_and_map(description)
    head = {k: stripped[k] for k in ("type", "integrator") if k in stripped}
    clash = sorted(set(lights.entries) & set(stripped))
    if clash:
        raise ValueError(f"lit variant: the description has entries named {clash}")
    rest = {k: v for k, v in stripped.items() if k not in head}
    return {**head, **lights.entries, **rest}, facts


# -- ray tests ------------------------------------------------------------------------


def _trace(scene, origins: np.ndarray, directions: np.ndarray, maxt: np.ndarray):
    """`(hit, t, back)` of rays against `scene`: whether each hits before
    `maxt`, the distance, and whether the first hit is a back face."""
    import mitsuba as mi

    n = len(origins)
    hit = np.zeros(n, bool)
    dist = np.full(n, np.inf)
    back = np.zeros(n, bool)
    if mi.variant().startswith("scalar"):
        for k in range(n):
            ray = mi.Ray3f(mi.Point3f(*origins[k]), mi.Vector3f(*directions[k]))
            ray.maxt = float(maxt[k])
            si = scene.ray_intersect(ray)
            if si.is_valid():
                hit[k] = True
                dist[k] = float(si.t)
                back[k] = float(np.dot(np.asarray(si.n), directions[k])) > 0
        return hit, dist, back
    o = origins.astype(np.float32)
    d = directions.astype(np.float32)
    ray = mi.Ray3f(
        mi.Point3f(*(mi.Float(c) for c in o.T)),
        mi.Vector3f(*(mi.Float(c) for c in d.T)),
    )
    ray.maxt = mi.Float(maxt.astype(np.float32))
    si = scene.ray_intersect(ray)
    hit = np.asarray(si.is_valid()).astype(bool)
    t = np.asarray(si.t, np.float64)
    normal = np.stack([np.asarray(c, np.float64) for c in si.n], -1)
    dist = np.where(hit, t, np.inf)
    back = hit & (np.sum(normal * directions, -1) > 0)
    return hit, dist, back


_AXES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float
)


def candidate_problem(scene, position, aim, clearance: float) -> str | None:
    """Why a light at `position` is rejected (None: accepted)."""
    p = np.asarray(position, np.float64)
    to = np.asarray(aim, np.float64) - p
    d = float(np.linalg.norm(to))
    origins = np.repeat(p[None], 7, 0)
    dirs = np.concatenate([_AXES, (to / d)[None]])
    maxt = np.array([1e30] * 6 + [d * (1 - 1e-3)])
    hit, dist, back = _trace(scene, origins, dirs, maxt)
    if hit[6]:
        return "no line of sight to the aim point"
    if np.count_nonzero(back[:6]) >= 3:
        return "inside geometry"
    if dist[:6].min() < clearance:
        return f"within {clearance:.3g} m of a surface"
    return None


def aim_point(scene, camera) -> tuple[np.ndarray, float]:
    """The point the lights are aimed at, and the camera's distance to it."""
    origin = camera.origin_at(0)
    target = camera.target_at(0)
    to = target - origin
    d = float(np.linalg.norm(to))
    hit, dist, _ = _trace(scene, origin[None], (to / d)[None], np.array([d]))
    if hit[0]:
        d = float(dist[0]) * 0.99
        target = origin + to / np.linalg.norm(to) * d
    return target, d


# -- lights ---------------------------------------------------------------------------


def _perpendicular(v: np.ndarray, angle: float) -> np.ndarray:
    """A unit vector perpendicular to `v`, at `angle` around it."""
    a = np.cross(v, [0.0, 1.0, 0.0] if abs(v[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(v, a)
    return math.cos(angle) * a + math.sin(angle) * b


def draw_lights(family: str, seed: int, attempt: int, description: dict, camera):
    """The lights of the lit variant of an accepted draw (Mitsuba ray tests)."""
    import mitsuba as mi

    from ..variant import set_variant

    if mi.variant() is None:
        set_variant()
    rng = family_rng(family, seed, attempt, tag=LIT_SUFFIX)
    scene = load_description(description)
    aim, distance = aim_point(scene, camera)
    eye = camera.origin_at(0)
    azimuth0 = math.atan2(eye[2] - aim[2], eye[0] - aim[0])
    height_scale = max(1.0, distance / 5.0)
    clearance = max(0.05, 0.01 * distance)

    env = float(rng.uniform(*ENVIRONMENT))
    kinds = ["point"] * int(rng.integers(POINT_LIGHTS[0], POINT_LIGHTS[1] + 1))
    kinds += ["spot"] * int(rng.integers(SPOT_LIGHTS[0], SPOT_LIGHTS[1] + 1))
    entries: dict = {}
    facts: list[dict] = []
    rejected = 0
    for k, kind in enumerate(kinds):
        for _ in range(MAX_TRIES):
            a = azimuth0 + math.radians(rng.uniform(-AZIMUTH_DEG, AZIMUTH_DEG))
            r = distance * rng.uniform(*LATERAL)
            h = height_scale * rng.uniform(*HEIGHT_M)
            p = aim + np.array([r * math.cos(a), h, r * math.sin(a)])
            if candidate_problem(scene, p, aim, clearance) is None:
                break
            rejected += 1
        else:
            raise LightPlacementError(
                f"{family}-{seed:05d}-lit: no position for light {k} ({kind}) "
                f"in {MAX_TRIES} tries (each blocked from the aim point "
                f"{np.round(aim, 3).tolist()}, inside geometry or against a "
                "surface)"
            )
        to = aim - p
        d = float(np.linalg.norm(to))
        e = float(rng.uniform(*IRRADIANCE))
        tint = 1 + rng.uniform(-TINT, TINT, 3)
        tint /= tint.mean()
        intensity = e * d * d * tint
        fact = {
            "key": f"light_{k}_{kind}",
            "type": kind,
            "position": [round(float(v), 6) for v in p],
            "intensity": [round(float(v), 6) for v in intensity],
            "irradiance_at_aim": round(e, 6),
            "distance_to_aim": round(d, 6),
        }
        if kind == "point":
            entry = {
                "type": "point",
                "position": fact["position"],
                "intensity": _rgb(fact["intensity"]),
            }
        else:
            cutoff = float(rng.uniform(*CUTOFF_DEG))
            beam = cutoff * float(rng.uniform(*BEAM_FRACTION))
            off = math.radians(rng.uniform(0, beam / 2))
            axis_to = to / d
            axis = math.cos(off) * axis_to + math.sin(off) * _perpendicular(
                axis_to, rng.uniform(0, 2 * math.pi)
            )
            look = p + axis * d
            up = [0, 1, 0] if abs(axis[1]) < 0.99 else [0, 0, 1]
            fact.update(
                spot_target=[round(float(v), 6) for v in look],
                cutoff_angle_deg=round(cutoff, 4),
                beam_width_deg=round(beam, 4),
                off_axis_deg=round(math.degrees(off), 4),
            )
            entry = {
                "type": "spot",
                "to_world": T.look_at(p, fact["spot_target"], up),
                "intensity": _rgb(fact["intensity"]),
                "cutoff_angle": fact["cutoff_angle_deg"],
                "beam_width": fact["beam_width_deg"],
            }
        entries[fact["key"]] = entry
        facts.append(fact)
    env_key = f"light_{len(kinds)}_constant"
    entries[env_key] = {"type": "constant", "radiance": _rgb([round(env, 6)] * 3)}
    info = {
        "version": LIT_VERSION,
        "aim_point": [round(float(v), 6) for v in aim],
        "camera_distance": round(distance, 6),
        "environment": {"key": env_key, "radiance": round(env, 6)},
        "lights": facts,
        "rejected_positions": rejected,
    }
    return LitLights(entries, info)
