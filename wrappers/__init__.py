"""The wrappers users compose (installed as ``oneact_gym.wrappers``).

* env side (gymnasium wrappers): :class:`DemoAugmentationEnv` (warp the demo onto each scene,
  replay, record), the seeded perturbations (:class:`DisplaceObject`, :class:`ObservationNoise`,
  :class:`ActionNoise`, :class:`ObservationLatency`, :func:`make_perturbation`);
* policy side (SB3 ``predict`` around any chunk policy): :class:`TemporalEnsembleWrapper` (every
  registered execution mode), :class:`BidirectionalDecodingWrapper` (``bid``).

The rules themselves and the mode registry are :mod:`oneact_gym.execution`; their names are
still importable from here for one release, with a ``DeprecationWarning``.
"""

from __future__ import annotations

from oneact_gym.wrappers.bidirectional import BidirectionalDecodingWrapper, ChunkSampler
from oneact_gym.wrappers.demo_augmentation import AugmentationReport, DemoAugmentationEnv
from oneact_gym.wrappers.perturbations import (
    PERTURBATIONS,
    ActionNoise,
    DisplaceObject,
    ObservationLatency,
    ObservationNoise,
    make_perturbation,
)
from oneact_gym.wrappers.temporal_ensemble import TemporalEnsembleWrapper

from oneact_gym._lazy import lazy_exports

__all__: list[str] = [
    "PERTURBATIONS",
    "ActionNoise",
    "AugmentationReport",
    "BidirectionalDecodingWrapper",
    "ChunkSampler",
    "DemoAugmentationEnv",
    "DisplaceObject",
    "ObservationLatency",
    "ObservationNoise",
    "TemporalEnsembleWrapper",
    "make_perturbation",
]

# the rules and presets moved to oneact_gym.execution (one release of grace)
_MOVED = {
    "AsyncChunkQueue": "oneact_gym.execution.rules",
    "CogACTEnsembler": "oneact_gym.execution.rules",
    "ConsensusEnsembler": "oneact_gym.execution.consensus",
    "ENSEMBLE_MODES": "oneact_gym.execution.presets",
    "ENSEMBLE_VARIANTS": "oneact_gym.execution.presets",
    "EXECUTION_MODES": "oneact_gym.execution.presets",
    "EnsembleConfig": "oneact_gym.execution.ensembler",
    "TemporalEnsembler": "oneact_gym.execution.ensembler",
}
__getattr__, __dir__ = lazy_exports(__name__, {}, __all__, moved=_MOVED)
