"""The one `Params` contract: each field declares its default, unit and interval.

Every effect's continuous (fittable) values are a subclass of `Params` whose
fields are declared with `param`:

    class GTAOParams(Params):
        radius_multiplier: Float[Array, ""] = param(
            1.457, unit="dimensionless", gt=0
        )

That one declaration drives everything that used to be written per effect:

- the **converter** (`as_param`: a strongly typed floating scalar, so a new
  value never recompiles);
- the **construction check**: a concrete value outside its interval, or not a
  scalar, raises `ValueError` naming the field, the interval and the unit;
- the **traced check** (`Params.checked`): the same test as `eqx.error_if`,
  for values that arrive traced (inside `jit`, `grad`, `vmap`), called once
  at an effect's entry point;
- the **fitting domain** (`ssfx.fit.Domain`): the open interval `(lo, hi)` a
  solver moves in, from the same bounds;
- the **params file** (`to_dict`, `from_dict`, `units`): what `ssfx fit`
  writes and `ssfx apply` / `ssfx eval` read, with each field's unit.

Units are one of `UNITS`: `"world units"` (the scene's length unit),
`"pixels"`, `"radians"` or `"dimensionless"` (ratios, fractions, exponents).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import Real, as_param, is_concrete

Unit = Literal["world units", "pixels", "radians", "dimensionless"]
UNITS: tuple[str, ...] = ("world units", "pixels", "radians", "dimensionless")

#: The `dataclasses.field` metadata key that holds a field's `Spec`.
_SPEC_KEY = "ssfx.param"


@dataclasses.dataclass(frozen=True)
class Spec:
    """The declaration of one `Params` field: unit and valid interval.

    `lo`/`hi` are `None` for no bound; `lo_closed`/`hi_closed` say whether the
    end itself is valid (`ge`/`le` rather than `gt`/`lt`). Values must always
    be finite.
    """

    unit: str
    lo: float | None = None
    hi: float | None = None
    lo_closed: bool = False
    hi_closed: bool = False

    def ok(self, x) -> jax.Array | np.ndarray | np.bool_:
        """Boolean array: `x` is finite and inside the interval.

        NumPy arithmetic for concrete values (so that a check runs now even
        while a `jit` is tracing), `jax.numpy` for traced ones.
        """
        xp = np if is_concrete(x) else jnp
        x = xp.asarray(x)
        good = xp.isfinite(x)
        if self.lo is not None:
            good = good & ((x >= self.lo) if self.lo_closed else (x > self.lo))
        if self.hi is not None:
            good = good & ((x <= self.hi) if self.hi_closed else (x < self.hi))
        return good

    def describe(self) -> str:
        """The interval in words, e.g. `"finite and positive"`, `"in (0, 1]"`."""
        lo, hi = self.lo, self.hi
        if lo is None and hi is None:
            return "finite"
        if hi is None:
            if lo == 0:
                return "finite and " + (
                    "non-negative" if self.lo_closed else "positive"
                )
            return f"finite and {'>=' if self.lo_closed else '>'} {lo:g}"
        if lo is None:
            return f"finite and {'<=' if self.hi_closed else '<'} {hi:g}"
        left = "[" if self.lo_closed else "("
        right = "]" if self.hi_closed else ")"
        return f"in {left}{lo:g}, {hi:g}{right}"

    @property
    def open_interval(self) -> tuple[float | None, float | None]:
        """`(lo, hi)` as an open interval: where a fit moves (ends excluded)."""
        return self.lo, self.hi


def param(
    default: Real,
    *,
    unit: Unit,
    gt: Real | None = None,
    ge: Real | None = None,
    lt: Real | None = None,
    le: Real | None = None,
) -> Any:
    """Declare a `Params` field: its default, unit and valid interval.

    **Arguments:**

    - `default`: the default value (a Python float).
    - `unit`: one of `UNITS`.
    - `gt`/`ge`: lower bound, exclusive or inclusive (at most one).
    - `lt`/`le`: upper bound, exclusive or inclusive (at most one).

    **Returns:** an `eqx.field` with the `as_param` converter and the `Spec`
    in its metadata.
    """
    if unit not in UNITS:
        raise ValueError(f"`unit` must be one of {UNITS}, got {unit!r}")
    if gt is not None and ge is not None:
        raise ValueError("give at most one of `gt` and `ge`")
    if lt is not None and le is not None:
        raise ValueError("give at most one of `lt` and `le`")
    lo = gt if ge is None else ge
    hi = lt if le is None else le
    spec = Spec(
        unit=unit,
        lo=None if lo is None else float(lo),
        hi=None if hi is None else float(hi),
        lo_closed=ge is not None,
        hi_closed=le is not None,
    )
    if not bool(spec.ok(default)):
        raise ValueError(f"default {default!r} is not {spec.describe()}")
    return eqx.field(converter=as_param, default=default, metadata={_SPEC_KEY: spec})


def param_like(params: type, name: str) -> Any:
    """Declare a field exactly as `params` (a `Params` subclass) declares its
    field `name`: same default, unit and interval. A task that passes a value
    on to an effect unchanged declares it with this, so the name keeps one
    meaning (`ShadeTaskParams.shadow_bias` is `ShadowParams.bias`)."""
    spec = params.specs()[name]
    default = next(f.default for f in dataclasses.fields(params) if f.name == name)
    bounds = {}
    if spec.lo is not None:
        bounds["ge" if spec.lo_closed else "gt"] = spec.lo
    if spec.hi is not None:
        bounds["le" if spec.hi_closed else "lt"] = spec.hi
    return param(default, unit=spec.unit, **bounds)


class Params(eqx.Module):
    """Base class of every effect's continuous parameters (see the module doc).

    Subclasses declare scalar fields with `param(...)`; they get the
    construction check, `checked()`, `specs()`, `units()`, `to_dict()` and
    `from_dict()`. New values never recompile a jitted effect.
    """

    #: Cache of `specs()` per subclass (class attribute, not a field).
    _specs_cache: ClassVar[dict[type, dict[str, Spec]]] = {}

    @classmethod
    def specs(cls) -> dict[str, Spec]:
        """Field name -> `Spec`, in declaration order."""
        if cls not in Params._specs_cache:
            specs = {}
            for f in dataclasses.fields(cls):
                spec = f.metadata.get(_SPEC_KEY)
                if spec is None:
                    raise TypeError(
                        f"{cls.__name__}.{f.name} is not declared with "
                        "ssfx's `param(...)`: every Params field needs a unit "
                        "and an interval"
                    )
                specs[f.name] = spec
            Params._specs_cache[cls] = specs
        return dict(Params._specs_cache[cls])

    @classmethod
    def units(cls) -> dict[str, str]:
        """Field name -> unit."""
        return {name: s.unit for name, s in cls.specs().items()}

    @classmethod
    def bounds(cls) -> dict[str, tuple[float | None, float | None]]:
        """Field name -> open interval `(lo, hi)` of the fitting domain."""
        return {name: s.open_interval for name, s in cls.specs().items()}

    def __check_init__(self):
        for name, spec in self.specs().items():
            value = getattr(self, name)
            if np.ndim(value) != 0:
                raise ValueError(
                    f"`{type(self).__name__}.{name}` must be a scalar, got shape "
                    f"{tuple(np.shape(value))}"
                )
            if is_concrete(value) and not bool(spec.ok(value)):
                raise ValueError(
                    f"`{type(self).__name__}.{name}` must be {spec.describe()} "
                    f"({spec.unit}), got {float(value)!r}"
                )

    def checked(self):
        """`self` with every field's interval check attached (`eqx.error_if`).

        Construction checks concrete values; this catches values that arrive
        traced. Effects call it once at their entry point, never in loops.
        """
        out = self
        for name, spec in self.specs().items():
            value = eqx.error_if(
                getattr(self, name),
                ~spec.ok(getattr(self, name)),
                f"`{type(self).__name__}.{name}` must be {spec.describe()} "
                f"({spec.unit})",
            )
            out = eqx.tree_at(lambda p, n=name: getattr(p, n), out, value)
        return out

    @classmethod
    def fitted(cls):
        """The values fitted on a rendered dataset that ssfx ships for this
        class (`ssfx.presets`: where they come from and how well they do
        are recorded in the preset file).

        **Raises:** `ValueError` when no preset holds this class.
        """
        from . import presets

        params, _ = presets.load(presets.for_params(cls))
        return params

    def to_dict(self) -> dict[str, float]:
        """Every field as a Python float (exact: float32 values round-trip)."""
        return {name: float(np.asarray(getattr(self, name))) for name in self.specs()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, what: str = "params"):
        """Build from `{field: number}`; missing fields keep their defaults.

        **Raises:** `ValueError` naming `what` and the field for an unknown
        name, a value that is not a real number, or one outside its interval.
        """
        if not isinstance(values, Mapping):
            raise ValueError(
                f"{what} must be an object of {cls.__name__} field values, got "
                f"{type(values).__name__}"
            )
        specs = cls.specs()
        unknown = sorted(set(values) - set(specs))
        if unknown:
            raise ValueError(
                f"{what}: {cls.__name__} has no field(s) {', '.join(unknown)}; "
                f"its fields are {', '.join(specs)}"
            )
        for name, v in values.items():
            real = isinstance(v, numbers.Real) and not isinstance(v, bool)
            if not real or not math.isfinite(float(v)):
                raise ValueError(
                    f"{what}: {cls.__name__}.{name} must be a finite number "
                    f"({specs[name].unit}), got {v!r}"
                )
        try:
            return cls(**{k: float(v) for k, v in values.items()})
        except ValueError as e:
            raise ValueError(f"{what}: {e}") from None


def declared_bounds(params) -> dict[str, tuple[float | None, float | None]]:
    """The fitting domain's open intervals of a `Params` (`{}` for any other
    module: its fields are unbounded unless a fit passes `bounds=`)."""
    if isinstance(params, Params):
        return type(params).bounds()
    return {}


__all__ = ["UNITS", "Params", "Spec", "Unit", "declared_bounds", "param", "param_like"]
