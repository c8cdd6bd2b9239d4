"""SSAO, HBAO, GTAO and SAO against the ray-traced ambient visibility (ssfx.testing).

The committed frames `tests/references/{crease,mirror}/frame_0000/` hold the
G-buffer and `ref_ao.exr` (1024 spp, radii 0.25/0.5/1.0, constant falloff),
regenerated with `pytest tests/test_references.py --ssfx-regenerate`. Each
method runs at its default parameters with the reference radius; the
thresholds are the mean absolute error measured at commit time (48x36) with a
30% margin, per scene, method and radius, as Mitsuba's render tests keep
per-scene thresholds. They guard against regressions; `ssfx.fit` is what
lowers the error.

`gtao` is GTAO as it ships, with its depth-aware denoiser
(`GTAOConfig.denoise_passes`, default 2); its thresholds were re-measured
when the denoiser was added. `gtao_raw` is the estimator alone
(`denoise_passes=0`), with the thresholds measured before the denoiser.
"""

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import ssfx.testing
from ssfx import ao
from ssfx.frames import ao_layers as layer_names

REFERENCES = Path(__file__).parent / "references"
METHODS = {
    "ssao": (ao.ssao, ao.SSAOParams),
    "hbao": (ao.hbao, ao.HBAOParams),
    "gtao": (ao.gtao, ao.GTAOParams),
    "gtao_raw": (
        functools.partial(ao.gtao, config=ao.GTAOConfig(denoise_passes=0)),
        ao.GTAOParams,
    ),
    "sao": (ao.sao, ao.SAOParams),
}


@dataclass(frozen=True)
class SceneConfig:
    """One reference scene and its per-method, per-radius MAE thresholds."""

    name: str
    mae: dict  # (method, radius) -> measured mean absolute error at commit time

    @property
    def frame(self) -> Path:
        return REFERENCES / self.name / "frame_0000"

    def tolerance(self, method: str, radius: float) -> float:
        return 1.3 * self.mae[(method, radius)]


# Measured with default Params (radius = reference radius) on the committed
# 48x36 frames: `python -m tests.test_ao_references` prints the table (MAE and
# MSE; SAO's entries measured when it was added, GTAO's with its denoiser when
# that was added, both with the others unchanged).
CONFIGS = {
    "crease": SceneConfig(
        "crease",
        {
            ("ssao", 0.25): 0.0360, ("hbao", 0.25): 0.0466, ("gtao", 0.25): 0.0306,
            ("sao", 0.25): 0.0405, ("gtao_raw", 0.25): 0.0220,
            ("ssao", 0.5): 0.0526, ("hbao", 0.5): 0.0716, ("gtao", 0.5): 0.0282,
            ("sao", 0.5): 0.0502, ("gtao_raw", 0.5): 0.0431,
            ("ssao", 1.0): 0.0820, ("hbao", 1.0): 0.1135, ("gtao", 1.0): 0.0541,
            ("sao", 1.0): 0.0991, ("gtao_raw", 1.0): 0.0819,
        },
    ),
    "mirror": SceneConfig(
        "mirror",
        {
            ("ssao", 0.25): 0.0214, ("hbao", 0.25): 0.0288, ("gtao", 0.25): 0.0179,
            ("sao", 0.25): 0.0219, ("gtao_raw", 0.25): 0.0212,
            ("ssao", 0.5): 0.0478, ("hbao", 0.5): 0.0466, ("gtao", 0.5): 0.0408,
            ("sao", 0.5): 0.0535, ("gtao_raw", 0.5): 0.0511,
            ("ssao", 1.0): 0.0684, ("hbao", 1.0): 0.0606, ("gtao", 1.0): 0.0610,
            ("sao", 1.0): 0.0667, ("gtao_raw", 1.0): 0.0839,
        },
    ),
}  # fmt: skip


def _run(method: str, frame, radius: float) -> np.ndarray:
    effect, params = METHODS[method]
    return np.asarray(effect(frame.gbuffer, frame.camera, params(), radius=radius))


def _mae(av, reference, covered) -> float:
    return float(np.abs(av - reference)[covered].mean())


@pytest.mark.parametrize("radius", [0.25, 0.5, 1.0])
@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("scene", list(CONFIGS))
def test_ao_matches_ray_traced_reference(scene, method, radius, ssfx_reference):
    config = CONFIGS[scene]
    frame = ssfx_reference.frame(config.frame)
    covered = np.asarray(~frame.gbuffer.sky)
    layer, _ = layer_names(radius)
    reference = frame.image("ao", layer=layer)
    av = _run(method, frame, radius)
    tol = config.tolerance(method, radius)
    ssfx_reference.check(
        av,
        (config.frame / "ref_ao.exr", layer),
        metric="absolute",
        mean_tol=tol,
        mask=covered,
        name=f"{scene}_{method}_r{radius:g}",
    )
    # And it does better than no ambient occlusion at all.
    assert _mae(av, reference, covered) < _mae(np.ones_like(av), reference, covered)


if __name__ == "__main__":  # print the measured table the thresholds come from
    for config in CONFIGS.values():
        frame = ssfx.testing.load_frame(config.frame)
        covered = np.asarray(~frame.gbuffer.sky)
        for radius in (0.25, 0.5, 1.0):
            layer, _ = layer_names(radius)
            reference = frame.image("ao", layer=layer)
            for method in METHODS:
                av = _run(method, frame, radius)
                mae = _mae(av, reference, covered)
                mse = float(np.square(av - reference)[covered].mean())
                print(
                    f"{config.name} {method} R={radius:g}: MAE {mae:.4f} MSE {mse:.4f}"
                )
