"""Gymnasium wrappers and policy wrappers of oneact-gym (installed as ``oneact_gym.wrappers``)."""

from __future__ import annotations

from oneact_gym.wrappers.bidirectional import BidirectionalDecodingWrapper, ChunkSampler
from oneact_gym.wrappers.consensus import ConsensusEnsembler
from oneact_gym.wrappers.demo_augmentation import AugmentationReport, DemoAugmentationEnv
from oneact_gym.wrappers.ensemble_modes import ENSEMBLE_MODES, ENSEMBLE_VARIANTS, EXECUTION_MODES
from oneact_gym.wrappers.ensembler import EnsembleConfig, TemporalEnsembler
from oneact_gym.wrappers.execution_rules import AsyncChunkQueue, CogACTEnsembler
from oneact_gym.wrappers.perturbations import (
    PERTURBATIONS,
    ActionNoise,
    DisplaceObject,
    ObservationLatency,
    ObservationNoise,
    make_perturbation,
)
from oneact_gym.wrappers.temporal_ensemble import TemporalEnsembleWrapper

__all__: list[str] = [
    "PERTURBATIONS",
    "ActionNoise",
    "AsyncChunkQueue",
    "AugmentationReport",
    "BidirectionalDecodingWrapper",
    "ChunkSampler",
    "CogACTEnsembler",
    "ConsensusEnsembler",
    "DemoAugmentationEnv",
    "DisplaceObject",
    "ENSEMBLE_MODES",
    "ENSEMBLE_VARIANTS",
    "EXECUTION_MODES",
    "EnsembleConfig",
    "ObservationLatency",
    "ObservationNoise",
    "TemporalEnsembleWrapper",
    "TemporalEnsembler",
    "make_perturbation",
]
