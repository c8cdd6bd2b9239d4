"""Lights and the material table of the lighting pass.

Both are pytrees of floating arrays, so `jax.grad` differentiates a shaded
image with respect to every light and material value directly, and a new
value never recompiles (only a new number of lights does).

Units follow Mitsuba's emitters: a point or spot light's `intensity` is
radiant intensity (W/sr, linear RGB), a directional light's `irradiance` is
the irradiance it delivers to a surface facing it (W/m^2), the environment's
`radiance` is radiance (W/(m^2 sr)); positions are in world units and angles
in radians.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_shape, check_value, is_concrete
from ._brdf import TRANSMITTANCE_RES, rough_transmittance

#: `cutoff_angle` and `beam_width` of a point light: a spot light whose cone
#: is the whole sphere (its falloff is 1 in every direction).
POINT_CONE = float(np.pi)

#: Material models of the table, by the Mitsuba plugin they reproduce.
MODELS = ("none", "diffuse", "roughconductor", "roughplastic")

#: Emitter types `Lights.from_emitters` reads; others are refused or skipped.
EMITTER_TYPES = ("point", "spot", "directional", "constant")


def _float(x) -> Array:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.float32)


class Lights(eqx.Module):
    """The lights of a frame: local (point and spot), directional, environment.

    A point light is a spot light with `cutoff_angle = beam_width = pi`
    (`POINT_CONE`), so one set of arrays holds both.

    **Arguments:**

    - `position`: `(n, 3)` local light positions, world units.
    - `direction`: `(n, 3)` cone axes (the direction light travels); any
      length, normalised where used. Ignored for point lights.
    - `intensity`: `(n, 3)` radiant intensity, W/sr, linear RGB.
    - `cutoff_angle`, `beam_width`: `(n,)` half-angles of the cone, radians,
      `0 < beam_width <= cutoff_angle <= pi`: the falloff is 1 within
      `beam_width` of the axis, falls linearly in angle to 0 at
      `cutoff_angle` (Mitsuba's `spot`).
    - `radius`: `(n,)` light-volume radius, world units (`inf`: unbounded).
      The light is multiplied by the window `clip(1 - (d / radius)^4, 0, 1)^2`
      of the distance `d` (smooth, exactly 0 from `radius` on), which is what
      lets culling skip it. `bounded_radius` picks the radius from a threshold.
    - `sun_direction`: `(m, 3)` directions light travels, for directional lights.
    - `sun_irradiance`: `(m, 3)` their irradiance, W/m^2.
    - `environment`: `(3,)` constant environment radiance (the ambient term).
    """

    position: Float[Array, "n 3"] = eqx.field(converter=_float)
    direction: Float[Array, "n 3"] = eqx.field(converter=_float)
    intensity: Float[Array, "n 3"] = eqx.field(converter=_float)
    cutoff_angle: Float[Array, " n"] = eqx.field(converter=_float)
    beam_width: Float[Array, " n"] = eqx.field(converter=_float)
    radius: Float[Array, " n"] = eqx.field(converter=_float)
    sun_direction: Float[Array, "m 3"] = eqx.field(converter=_float)
    sun_irradiance: Float[Array, "m 3"] = eqx.field(converter=_float)
    environment: Float[Array, "3"] = eqx.field(converter=_float)

    def __check_init__(self):
        n = self.position.shape[0] if self.position.ndim == 2 else None
        for name in ("position", "direction", "intensity"):
            check_shape(name, getattr(self, name), (n, 3), "(lights, 3)")
        for name in ("cutoff_angle", "beam_width", "radius"):
            check_shape(name, getattr(self, name), (n,), "(lights,)")
        m = self.sun_direction.shape[0] if self.sun_direction.ndim == 2 else None
        check_shape("sun_direction", self.sun_direction, (m, 3), "(suns, 3)")
        check_shape("sun_irradiance", self.sun_irradiance, (m, 3), "(suns, 3)")
        check_shape("environment", self.environment, (3,))
        if is_concrete(self.cutoff_angle) and is_concrete(self.beam_width):
            cut, beam = np.asarray(self.cutoff_angle), np.asarray(self.beam_width)
            ok = (beam > 0) & (beam <= cut) & (cut <= np.pi + 1e-6)
            check_value(
                "beam_width",
                bool(np.all(ok)),
                "0 < beam_width <= cutoff_angle <= pi for every light",
                f"beam_width {beam.tolist()[:8]}, cutoff_angle {cut.tolist()[:8]}",
            )
        if is_concrete(self.radius):
            r = np.asarray(self.radius)
            check_value(
                "radius",
                bool(np.all(r > 0)),
                "positive (inf for an unbounded light)",
                r[~(r > 0)].tolist()[:8],
            )

    @property
    def count(self) -> int:
        """Number of local (point and spot) lights."""
        return int(self.position.shape[0])

    @property
    def sun_count(self) -> int:
        """Number of directional lights."""
        return int(self.sun_direction.shape[0])

    @property
    def bounded(self) -> bool:
        """Every local light has a finite radius (so culling can run)."""
        if not is_concrete(self.radius):
            return True  # traced: checked where the lights were built
        return bool(np.all(np.isfinite(np.asarray(self.radius))))

    @classmethod
    def create(
        cls,
        *,
        points: Sequence[Mapping] = (),
        spots: Sequence[Mapping] = (),
        suns: Sequence[Mapping] = (),
        environment: ArrayLike | Sequence[float] = (0.0, 0.0, 0.0),
        dtype=jnp.float32,
    ) -> Lights:
        """Lights from plain records (the frame schema's emitter fields):
        points `{"position", "intensity", ["radius"]}`, spots additionally
        `{"direction", "cutoff_angle", "beam_width"}`, suns `{"direction",
        "irradiance"}`. `radius` defaults to `inf` (unbounded)."""

        def rgb(x):
            return np.broadcast_to(np.asarray(x, np.float64), (3,))

        local = [(r, POINT_CONE, POINT_CONE) for r in points]
        local += [
            (
                r,
                float(r.get("cutoff_angle", np.radians(20.0))),
                float(
                    r.get("beam_width", 0.75 * r.get("cutoff_angle", np.radians(20.0)))
                ),
            )
            for r in spots
        ]
        n = len(local)
        pos = np.array([r["position"] for r, _, _ in local], np.float64).reshape(n, 3)
        axis = np.array(
            [r.get("direction", (0.0, 0.0, 1.0)) for r, _, _ in local], np.float64
        ).reshape(n, 3)
        inten = np.array([rgb(r["intensity"]) for r, _, _ in local]).reshape(n, 3)
        cut = np.array([c for _, c, _ in local], np.float64)
        beam = np.array([b for _, _, b in local], np.float64)
        radius = np.array([float(r.get("radius", np.inf)) for r, _, _ in local])
        sd = np.array([r["direction"] for r in suns], np.float64).reshape(-1, 3)
        si = np.array([rgb(r["irradiance"]) for r in suns]).reshape(-1, 3)
        return cls(
            position=jnp.asarray(pos, dtype),
            direction=jnp.asarray(axis, dtype),
            intensity=jnp.asarray(inten, dtype),
            cutoff_angle=jnp.asarray(cut, dtype),
            beam_width=jnp.asarray(beam, dtype),
            radius=jnp.asarray(radius, dtype),
            sun_direction=jnp.asarray(sd, dtype),
            sun_irradiance=jnp.asarray(si, dtype),
            environment=jnp.asarray(rgb(environment), dtype),
        )

    @classmethod
    def from_emitters(
        cls,
        emitters: Sequence[Mapping],
        *,
        threshold: float | None = None,
        unsupported: str = "raise",
        dtype=jnp.float32,
    ) -> Lights:
        """Lights from a frame's emitter records (`ssfx.frames.Frame.emitters`).

        **Arguments:**

        - `emitters`: the records, each with a `"type"` in `EMITTER_TYPES`.
        - `threshold`: bound local lights: each gets the radius at which its
          brightest channel's irradiance at normal incidence, `I / d^2`,
          falls to `threshold` (W/m^2; `bounded_radius`). `None`: unbounded.
        - `unsupported`: `"raise"` (default) or `"skip"` for records of other
          types (area lights, environment maps).

        **Returns:** `Lights` with the point and spot lights in the order of
        the records, then the directional ones (`light_index` maps a record's
        position to its light).
        """
        if unsupported not in ("raise", "skip"):
            raise ValueError(
                f"`unsupported` must be 'raise' or 'skip', got {unsupported!r}"
            )
        points, spots, suns = [], [], []
        env = np.zeros(3)
        for k, rec in enumerate(emitters):
            kind = rec.get("type")
            if kind == "point":
                points.append((k, rec))
            elif kind == "spot":
                spots.append((k, rec))
            elif kind == "directional":
                suns.append(rec)
            elif kind == "constant":
                env = env + np.asarray(rec["radiance"], np.float64)
            elif unsupported == "raise":
                raise ValueError(
                    f"emitter {k} has type {kind!r}, which the lighting pass cannot "
                    f"shade (it reads {', '.join(EMITTER_TYPES)}); pass "
                    "`unsupported='skip'` to leave it out"
                )
        records = []
        for _, r in sorted(points + spots, key=lambda kr: kr[0]):
            if r["type"] == "point":
                records.append(dict(r, cutoff_angle=POINT_CONE, beam_width=POINT_CONE))
            else:
                records.append(dict(r))
        if threshold is not None:
            for r in records:
                r["radius"] = bounded_radius(r["intensity"], threshold)
        return cls.create(spots=records, suns=suns, environment=env, dtype=dtype)


def light_index(emitters: Sequence[Mapping]) -> dict[int, int]:
    """Where each emitter record lands in `Lights.from_emitters(emitters)`:
    `{record position: light index}`, with local lights numbered `0 .. n-1`
    and directional lights `n .. n+m-1` (the numbering of `shade`'s
    `visibility`). Constant environments and skipped records have none."""
    local = [k for k, r in enumerate(emitters) if r.get("type") in ("point", "spot")]
    suns = [k for k, r in enumerate(emitters) if r.get("type") == "directional"]
    return {k: i for i, k in enumerate(local + suns)}


def bounded_radius(intensity: ArrayLike | Sequence[float], threshold: float) -> float:
    """The light-volume radius of a light of `intensity` (W/sr): the distance
    at which its brightest channel's `I / d^2` falls to `threshold` (W/m^2).

    With the window of `Lights.radius`, the irradiance a surface receives
    from the bounded light differs from the unbounded light's by at most
    `WINDOW_ERROR * threshold` (W/m^2 at normal incidence), at any distance.
    """
    if not (threshold > 0 and np.isfinite(threshold)):
        raise ValueError(
            f"`threshold` must be finite and positive (W/m^2), got {threshold}"
        )
    peak = float(np.max(np.asarray(intensity, np.float64)))
    return float(np.sqrt(max(peak, 0.0) / threshold)) if peak > 0 else 1e-6


#: `max_x (1 - W(x)) / x^2` over `x = d / radius` in (0, inf) with
#: `W = clip(1 - x^4, 0, 1)^2`: `2 x^2 - x^6` peaks at `x^2 = sqrt(2/3)`.
WINDOW_ERROR = float(2 * np.sqrt(2 / 3) - np.sqrt(2 / 3) ** 3)


class Materials(eqx.Module):
    """The material table: per-material constants, indexed by `material_id`.

    Row 0 is the sky (model `"none"`); the G-buffer supplies the per-pixel
    diffuse albedo and GGX alpha, the table what does not vary over a
    material (the deferred-shading material-id lookup).

    **Arguments** (each with one row per material id, `(k, ...)`):

    - `model`: static tuple of model names (`MODELS`), one per row.
    - `eta`, `k`: `(k, 3)` complex index of refraction of roughconductors
      (linear RGB, dimensionless).
    - `specular_reflectance`: `(k, 3)` scale of the specular lobe.
    - `ior`: `(k,)` relative index of roughplastics (inside over outside).
    - `transmittance`: `(k, TRANSMITTANCE_RES)` the rough interface's
      transmittance table of each roughplastic (`rough_transmittance`).
    - `internal_reflectance`: `(k,)` its internal diffuse reflectance.
    - `nonlinear`: static tuple of bools: roughplastic's `nonlinear` flag.

    Build it with `Materials.create` (which tabulates the interface from
    `alpha` and `ior`) or `Materials.from_records`.
    """

    model: tuple[str, ...] = eqx.field(static=True)
    eta: Float[Array, "k 3"] = eqx.field(converter=_float)
    k: Float[Array, "k 3"] = eqx.field(converter=_float)
    specular_reflectance: Float[Array, "k 3"] = eqx.field(converter=_float)
    ior: Float[Array, " k"] = eqx.field(converter=_float)
    transmittance: Float[Array, "k res"] = eqx.field(converter=_float)
    internal_reflectance: Float[Array, " k"] = eqx.field(converter=_float)
    nonlinear: tuple[bool, ...] = eqx.field(static=True)

    def __check_init__(self):
        n = len(self.model)
        for m in self.model:
            if m not in MODELS:
                raise ValueError(f"`model` entries must be one of {MODELS}, got {m!r}")
        for name in ("eta", "k", "specular_reflectance"):
            check_shape(name, getattr(self, name), (n, 3), "(materials, 3)")
        for name in ("ior", "internal_reflectance"):
            check_shape(name, getattr(self, name), (n,), "(materials,)")
        check_shape(
            "transmittance",
            self.transmittance,
            (n, TRANSMITTANCE_RES),
            "(materials, TRANSMITTANCE_RES)",
        )
        if len(self.nonlinear) != n:
            raise ValueError(
                f"`nonlinear` must have {n} entries, got {len(self.nonlinear)}"
            )

    @classmethod
    def create(cls, rows: Sequence[Mapping], *, dtype=jnp.float32) -> Materials:
        """A table from one record per material id, starting at id 0 (sky):
        `{"model": "diffuse"}`, `{"model": "roughconductor", "eta": rgb,
        "k": rgb, ["specular_reflectance": rgb]}`, `{"model": "roughplastic",
        "alpha": a, "eta": ior, ["specular_reflectance", "nonlinear"]}`.
        A roughplastic's interface is tabulated from its `alpha` and `eta`
        (which the table keeps only through `transmittance`)."""
        n = len(rows)
        eta = np.ones((n, 3))
        kk = np.zeros((n, 3))
        spec = np.ones((n, 3))
        ior = np.full(n, 1.5)
        trans = np.ones((n, TRANSMITTANCE_RES))
        fdr = np.zeros(n)
        models, nonlinear = [], []
        # The interface is tabulated in float64 for a float64 table, else float32.
        table_dtype = jnp.float64 if dtype == jnp.float64 else jnp.float32
        for i, r in enumerate(rows):
            model = r.get("model", "none")
            if model not in MODELS:
                raise ValueError(
                    f"material {i} has model {model!r}; the lighting pass shades "
                    f"{', '.join(MODELS[1:])}"
                )
            if r.get("distribution", "ggx") != "ggx":
                raise ValueError(
                    f"material {i} ({model}) uses the {r['distribution']!r} "
                    "distribution; the lighting pass evaluates GGX only"
                )
            models.append(model)
            nonlinear.append(bool(r.get("nonlinear", False)))
            spec[i] = np.broadcast_to(r.get("specular_reflectance", 1.0), 3)
            if model == "roughconductor":
                eta[i] = np.broadcast_to(r["eta"], 3)
                kk[i] = np.broadcast_to(r["k"], 3)
            elif model == "roughplastic":
                ior[i] = float(r.get("eta", 1.49 / 1.000277))
                t, f = rough_transmittance(
                    jnp.asarray(r["alpha"], table_dtype),
                    jnp.asarray(ior[i], table_dtype),
                )
                trans[i], fdr[i] = np.asarray(t), float(f)
        return cls(
            model=tuple(models),
            eta=jnp.asarray(eta, dtype),
            k=jnp.asarray(kk, dtype),
            specular_reflectance=jnp.asarray(spec, dtype),
            ior=jnp.asarray(ior, dtype),
            transmittance=jnp.asarray(trans, dtype),
            internal_reflectance=jnp.asarray(fdr, dtype),
            nonlinear=tuple(nonlinear),
        )

    @classmethod
    def from_records(
        cls,
        materials: Sequence[Mapping],
        *,
        unsupported: str = "raise",
        dtype=jnp.float32,
    ) -> Materials:
        """The table from a frame's material records (`Frame.materials`: each
        with an `"id"` and a `"shading"` dict). Ids without a record and
        `"unsupported"` or smooth `"conductor"` materials get the model
        `"none"` (no direct light) with `unsupported="skip"`; `"raise"`
        refuses unsupported ones, naming them. Smooth conductors always get
        `"none"`: a delta BSDF reflects no light from a point light."""
        if unsupported not in ("raise", "skip"):
            raise ValueError(
                f"`unsupported` must be 'raise' or 'skip', got {unsupported!r}"
            )
        n = 1 + max((int(m["id"]) for m in materials), default=0)
        rows: list[Mapping] = [{"model": "none"}] * n
        for m in materials:
            shading = dict(
                m.get("shading", {"model": "unsupported", "bsdf": m.get("bsdf")})
            )
            model = shading.get("model")
            if model == "conductor":
                shading = {"model": "none"}
            elif model not in MODELS[1:]:
                if unsupported == "raise":
                    raise ValueError(
                        f"material {m['id']} ({shading.get('bsdf', m.get('bsdf'))}) "
                        f"has shading model {model!r}, which the lighting pass "
                        "cannot shade; "
                        "pass `unsupported='skip'` to leave it unlit"
                    )
                shading = {"model": "none"}
            rows[int(m["id"])] = shading
        return cls.create(rows, dtype=dtype)


__all__ = [
    "EMITTER_TYPES",
    "MODELS",
    "POINT_CONE",
    "WINDOW_ERROR",
    "Lights",
    "Materials",
    "bounded_radius",
    "light_index",
]
