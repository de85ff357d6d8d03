"""Gymnasium wrappers and policy wrappers of oneact-gym (installed as ``oneact_gym.wrappers``)."""

from __future__ import annotations

from oneact_gym.wrappers.demo_augmentation import AugmentationReport, DemoAugmentationEnv
from oneact_gym.wrappers.temporal_ensemble import (
    ENSEMBLE_MODES,
    TemporalEnsembler,
    TemporalEnsembleWrapper,
)

__all__: list[str] = [
    "AugmentationReport",
    "DemoAugmentationEnv",
    "ENSEMBLE_MODES",
    "TemporalEnsembleWrapper",
    "TemporalEnsembler",
]
