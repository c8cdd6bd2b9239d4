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


def _json_files(params: Path | None, config: Path | None) -> tuple[dict, dict]:
    """The `--params` values (a bare object or an `ssfx fit` params.json) and
    the `--config` values."""
    p = {}
    if params is not None:
        p = load_json_object(params, what="--params")
        p = p.get("params", p) if isinstance(p.get("params"), dict) else p
    c = load_json_object(config, what="--config") if config is not None else {}
    return p, c


def _colour_frame(gbuffer: Path, color: Path | None, default: str):
    """`(gbuffer, camera, rgb)` of a frame: the G-buffer (a file or its frame
    folder) and a colour image of its size (default: `default` next to it)."""
    from . import io

    source = Path(gbuffer)
    if source.is_dir():
        source = source / "gbuffer.exr"
    color_path = Path(color) if color is not None else source.parent / default
    if not color_path.is_file():
        raise ValueError(f"--color: no such file {color_path}")
    gb, camera = io.read_gbuffer(source)
    image = io.read_image(color_path)
    if image.ndim != 3 or image.shape[:2] != tuple(camera.shape):
        raise ValueError(
            f"--color: {color_path} is {image.shape} but the G-buffer is "
            f"{tuple(camera.shape)} (height, width)"
        )
    return gb, camera, image[..., :3]


def apply_ssr(
    gbuffer: Path,
    out: Path,
    *,
    color: Path | None = None,
    params: Path | None = None,
    config: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Run `ssfx.ssr.ssr` on a G-buffer EXR (or frame folder); write `out`.

    `color` is the lit colour buffer (an RGB EXR; default `ref_beauty.exr`
    next to the G-buffer). The output holds the premultiplied reflected
    radiance as top-level `R G B` and the confidence as layer `confidence.Y`,
    with the G-buffer's camera.
    """
    import jax

    from . import io, ssr

    p, c = _json_files(params, config)
    effect_params = module_from_dict(ssr.SSRParams, p, what="--params")
    effect_config = module_from_dict(ssr.SSRConfig, c, what="--config")
    gb, camera, image = _colour_frame(gbuffer, color, "ref_beauty.exr")
    run = jax.jit(
        lambda g, cam, col, prm: ssr.ssr(g, cam, col, prm, config=effect_config)
    )
    result = jax.device_get(run(gb, camera, image, effect_params))
    return io.write_image(
        out,
        result.radiance,
        camera=camera,
        layers={"confidence": result.confidence},
        overwrite=overwrite,
        attributes={
            "effect": "ssr",
            "effectParams": json.dumps(_jsonable(effect_params)),
        },
    )


def apply_aa(
    gbuffer: Path,
    out: Path,
    *,
    method: str,
    color: Path | None = None,
    params: Path | None = None,
    config: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Run `ssfx.aa.mlaa` or the TAA sequence on frame data; write `out`.

    - `mlaa`: `gbuffer` is a `gbuffer.exr` or a frame folder; `color` the
      aliased image (default: `ref_aa.exr` next to the G-buffer). Output: the
      antialiased RGB.
    - `taa`: `gbuffer` is a frame folder (the sequence is its scene's frames
      `frame_0000` up to it) or a scene folder (all its frames), each with
      `gbuffer.exr` and `ref_aa.exr`. Output: the last frame's result as
      top-level RGB and every frame's as a layer `frame_NNNN`.
    """
    import jax
    import numpy as np

    from . import aa, io

    if method not in ("mlaa", "taa"):
        raise ValueError(f"effect must be mlaa or taa, got {method!r}")
    p, c = _json_files(params, config)
    source = Path(gbuffer)
    if method == "mlaa":
        effect_params = module_from_dict(aa.MLAAParams, p, what="--params")
        effect_config = module_from_dict(aa.MLAAConfig, c, what="--config")
        gb, camera, image = _colour_frame(gbuffer, color, "ref_aa.exr")
        run = jax.jit(
            lambda x, g, prm: aa.mlaa(x, prm, gbuffer=g, config=effect_config)
        )
        result = jax.device_get(run(image, gb, effect_params))
        layers = {}
    else:
        from .aa._task import load_taa_sequence

        if color is not None:
            raise ValueError("--color: taa reads ref_aa.exr of every frame folder")
        effect_params = module_from_dict(aa.TAAParams, p, what="--params")
        effect_config = module_from_dict(aa.TAAConfig, c, what="--config")
        if (source / "gbuffer.exr").exists():  # a frame folder: frames up to it
            folders = sorted(
                f for f in source.parent.glob("frame_*") if f.name <= source.name
            )
        else:
            folders = sorted(source.glob("frame_*"))
        if not folders:
            raise ValueError(f"--gbuffer: no frame folders at {source}")
        frames, _ = load_taa_sequence(folders)
        _, camera = io.read_gbuffer(folders[-1] / "gbuffer.exr")
        # TAA resolves into the unjittered pixel grid of the last pose.
        camera = dataclasses.replace(camera, jitter_px=np.zeros(2, np.float32))
        run = jax.jit(lambda f, prm: aa.taa_sequence(f, prm, config=effect_config)[0])
        outputs = jax.device_get(run(frames, effect_params))
        result = outputs[-1]
        layers = {f.name: o for f, o in zip(folders, outputs, strict=True)}
    return io.write_image(
        out,
        result,
        camera=camera,
        layers=layers,
        overwrite=overwrite,
        attributes={
            "effect": method,
            "effectParams": json.dumps(_jsonable(effect_params)),
        },
    )


def apply_dof(
    gbuffer: Path,
    out: Path,
    *,
    color: Path | None = None,
    params: Path | None = None,
    config: Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Run `ssfx.dof.dof` on a pinhole image and its G-buffer; write `out`.

    `color` is the pinhole render (an RGB EXR; default `ref_beauty.exr` next
    to the G-buffer); `params` should give the lens (`aperture_radius`,
    `focus_distance`, world units). The output is the RGB image with the
    G-buffer's camera.
    """
    import jax

    from . import dof as dof_module, io

    p, c = _json_files(params, config)
    effect_params = module_from_dict(dof_module.DoFParams, p, what="--params")
    effect_config = module_from_dict(dof_module.DoFConfig, c, what="--config")
    gb, camera, image = _colour_frame(gbuffer, color, "ref_beauty.exr")
    run = jax.jit(
        lambda col, g, cam, prm: dof_module.dof(col, g, cam, prm, config=effect_config)
    )
    result = jax.device_get(run(image, gb, camera, effect_params))
    return io.write_image(
        out,
        result,
        camera=camera,
        overwrite=overwrite,
        attributes={
            "effect": "dof",
            "effectParams": json.dumps(_jsonable(effect_params)),
        },
    )
