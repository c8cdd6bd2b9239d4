"""Choosing the Mitsuba variant, safely.

`llvm_ad_rgb` is fast (vectorised, ~300x faster than `scalar_rgb` for the Python
integrators used here) but needs a working LLVM: with LLVM 14/15 its first
kernel aborts the whole process (`LLVM ERROR: Cannot select ... fminimum`) and
no exception is raised. So the probe renders a tiny scene in a *subprocess* and
only a clean exit there lets this process use the variant.
"""

from __future__ import annotations

import os
import subprocess
import sys

ENV_VAR = "SSFX_MITSUBA_VARIANT"
PREFERRED = "llvm_ad_rgb"
FALLBACK = "scalar_rgb"
SUPPORTED = ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")

_PROBE = """
import mitsuba as mi
mi.set_variant({variant!r})
scene = mi.load_dict({{
    "type": "scene",
    "integrator": {{"type": "path", "max_depth": 3}},
    "sensor": {{"type": "perspective", "film": {{"type": "hdrfilm", "width": 8,
               "height": 8, "rfilter": {{"type": "box"}}}}}},
    "ball": {{"type": "sphere", "center": [0, 0, 3]}},
    "sky": {{"type": "constant"}},
}})
image = mi.render(scene, spp=2)
import numpy as np
assert np.isfinite(np.asarray(image)).all()
print("ok")
"""

_cache: dict[str, str] = {}


def probe_variant(variant: str, *, timeout_s: float = 180.0) -> tuple[bool, str]:
    """Render a tiny scene with `variant` in a subprocess.

    **Returns:** `(works, reason)`; `reason` is the tail of the subprocess's
    output when it failed.
    """
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE.format(variant=variant)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout_s:.0f} s"
    if proc.returncode == 0 and proc.stdout.strip().endswith("ok"):
        return True, ""
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
    return False, f"exit code {proc.returncode}: {tail[0]}"


def choose_variant(*, verbose: bool = True) -> str:
    """The Mitsuba variant `data_gen` renders with, decided once per process.

    `$SSFX_MITSUBA_VARIANT` wins when set (no probe). Otherwise `llvm_ad_rgb` is
    probed in a subprocess and used if it renders; else `scalar_rgb`. The choice
    is printed (to stderr) the first time.
    """
    if "variant" in _cache:
        return _cache["variant"]
    forced = os.environ.get(ENV_VAR, "").strip()
    if forced:
        import mitsuba as mi

        if forced not in mi.variants():
            raise ValueError(
                f"${ENV_VAR}={forced!r} is not a Mitsuba variant; "
                f"available: {', '.join(mi.variants())}"
            )
        variant, why = forced, f"from ${ENV_VAR}"
    else:
        works, reason = probe_variant(PREFERRED)
        if works:
            variant, why = PREFERRED, "probe rendered"
        else:
            variant, why = FALLBACK, f"{PREFERRED} unusable ({reason})"
    _cache["variant"] = variant
    if verbose:
        print(f"data_gen: Mitsuba variant {variant} ({why})", file=sys.stderr)
    return variant


def set_variant(variant: str | None = None) -> str:
    """Activate `variant` (default: `choose_variant()`) and return its name."""
    import mitsuba as mi

    variant = variant or choose_variant()
    if variant not in SUPPORTED:
        # Spectral/polarised variants would need other AOV handling; refuse
        # rather than produce subtly wrong G-buffers.
        raise ValueError(
            f"variant {variant!r} is not supported by data_gen; use one of "
            f"{', '.join(SUPPORTED)}"
        )
    if mi.variant() != variant:
        mi.set_variant(variant)
    return variant
