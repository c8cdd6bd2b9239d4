"""`ssfx apply`: run an effect on a G-buffer file and write the result as EXR."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

AO_METHODS = ("ssao", "hbao", "gtao")


def _ao_table() -> dict[str, tuple[Any, Any, Any]]:
    from . import ao

    return {
        "ssao": (ao.ssao, ao.SSAOParams, ao.SSAOConfig),
        "hbao": (ao.hbao, ao.HBAOParams, ao.HBAOConfig),
        "gtao": (ao.gtao, ao.GTAOParams, ao.GTAOConfig),
    }


def module_from_dict(cls, values: dict, *, what: str):
    """Build an `eqx.Module` (Params or Config) from a JSON dict, naming bad keys."""
    if not isinstance(values, dict):
        raise ValueError(f"{what} must be a JSON object, got {type(values).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(
            f"{what}: {cls.__name__} has no field(s) {', '.join(unknown)}; "
            f"its fields are {', '.join(names)}"
        )
    return cls(**values)


def load_json_object(path: Path, *, what: str) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{what}: no such file {path}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{what}: {path} is not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what}: {path} must hold a JSON object")
    return data


def apply_ao(
    gbuffer: Path,
    out: Path,
    *,
    method: str,
    params: Path | None = None,
    config: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Run `ssao`/`hbao`/`gtao` on a G-buffer EXR (or frame folder); write `out`.

    `params`/`config` are JSON files of Params/Config field values (a
    `params.json` from `ssfx fit` holds `{"params": {...}}`; both shapes are
    accepted). The output is a single-channel EXR (`Y` = ambient visibility)
    carrying the G-buffer's camera.
    """
    import jax

    from . import io

    table = _ao_table()
    if method not in table:
        raise ValueError(
            f"--method must be one of {', '.join(AO_METHODS)}, got {method!r}"
        )
    effect, params_cls, config_cls = table[method]
    source = Path(gbuffer)
    if source.is_dir():
        source = source / "gbuffer.exr"
    p = {}
    if params is not None:
        p = load_json_object(params, what="--params")
        p = p.get("params", p) if isinstance(p.get("params"), dict) else p
    c = load_json_object(config, what="--config") if config is not None else {}
    effect_params = module_from_dict(params_cls, p, what="--params")
    effect_config = module_from_dict(config_cls, c, what="--config")
    gb, camera = io.read_gbuffer(source)
    run = jax.jit(lambda g, cam, prm: effect(g, cam, prm, config=effect_config))
    av = run(gb, camera, effect_params)
    if isinstance(av, tuple):  # bent normals requested: keep the visibility
        av = av[0]
    attributes = {
        "effect": method,
        "effectParams": json.dumps(_jsonable(effect_params)),
    }
    return io.write_image(
        out,
        jax.device_get(av),
        camera=camera,
        overwrite=overwrite,
        attributes=attributes,
    )


def _jsonable(module) -> dict:
    import numpy as np

    return {
        f.name: np.asarray(getattr(module, f.name)).tolist()
        for f in dataclasses.fields(module)
    }
