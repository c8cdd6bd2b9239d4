"""Trace-time argument checks shared by every public function.

Shape and dtype mistakes are caught while tracing, so they raise ordinary
`ValueError`/`TypeError` with the argument's name, never an XLA error deep in a
kernel. Value checks run only on concrete (non-traced) values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: A Python scalar where a float is meant (runtime checkers reject `int` for `float`).
Real = float | int


def is_concrete(x) -> bool:
    """True when `x` holds a value now (not a tracer inside `jit`/`grad`/`vmap`)."""
    return not isinstance(x, jax.core.Tracer)


def check_shape(name: str, x, expected: tuple, what: str = "") -> None:
    """Raise `ValueError` unless `x.shape` matches `expected`.

    `expected` holds ints or `None` (any size) for each axis.
    """
    shape = tuple(np.shape(x))
    ok = len(shape) == len(expected) and all(
        e is None or e == s for e, s in zip(expected, shape, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        extra = f" ({what})" if what else ""
        raise ValueError(f"`{name}` must have shape {want}{extra}, got {shape}")


def check_floating(name: str, x) -> None:
    """Raise `TypeError` unless `x` has a floating dtype."""
    dtype = jnp.result_type(x)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"`{name}` must be a floating-point array, got dtype {dtype}")


def check_value(name: str, ok, expected: str, got) -> None:
    """Raise `ValueError` when a concrete check fails; skip under tracing."""
    if is_concrete(ok) and not bool(np.all(np.asarray(ok))):
        raise ValueError(f"`{name}` must be {expected}, got {got}")
