"""From one demo to many: the paper's piecewise warp, the replays, the dataset they fill.

* :mod:`~oneact_gym.augment.warp` -- the piecewise linear warp and the replay resampling;
* :mod:`~oneact_gym.augment.generation` -- filling a dataset folder with accepted replays
  (attempt order, resume, identity check, crash-safe writes);
* :mod:`~oneact_gym.augment.replay_pool` -- replay worker processes (each rebuilds the env from
  its gymnasium spec); :mod:`~oneact_gym.augment.ray_replays` -- the same as Ray actors;
* :mod:`~oneact_gym.augment.takeover` -- takeover distillation: a state policy finishes the
  scenes a camera policy starts, its part a new episode (DAgger-style recovery data).

The gymnasium wrapper users hold is :class:`oneact_gym.wrappers.DemoAugmentationEnv`; the
on-disk episode format is :mod:`oneact_gym.data`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from oneact_gym._lazy import lazy_exports

__all__ = [
    "IDENTITY_KEYS",
    "AugmentationReport",
    "ReplayPool",
    "ReplayWorkerError",
    "ResumePoint",
    "TakeoverReport",
    "attempt_seed",
    "check_dataset_matches",
    "find_resume_point",
    "generate_dataset",
    "resample_plan",
    "takeover_dataset",
    "warp_demo",
]

_WHERE = {
    "IDENTITY_KEYS": "oneact_gym.augment.generation",
    "AugmentationReport": "oneact_gym.augment.generation",
    "ResumePoint": "oneact_gym.augment.generation",
    "attempt_seed": "oneact_gym.augment.generation",
    "check_dataset_matches": "oneact_gym.augment.generation",
    "find_resume_point": "oneact_gym.augment.generation",
    "generate_dataset": "oneact_gym.augment.generation",
    "ReplayPool": "oneact_gym.augment.replay_pool",
    "ReplayWorkerError": "oneact_gym.augment.replay_pool",
    "TakeoverReport": "oneact_gym.augment.takeover",
    "takeover_dataset": "oneact_gym.augment.takeover",
    "resample_plan": "oneact_gym.augment.warp",
    "warp_demo": "oneact_gym.augment.warp",
}

if TYPE_CHECKING:
    from oneact_gym.augment.generation import (
        IDENTITY_KEYS,
        AugmentationReport,
        ResumePoint,
        attempt_seed,
        check_dataset_matches,
        find_resume_point,
        generate_dataset,
    )
    from oneact_gym.augment.replay_pool import ReplayPool, ReplayWorkerError
    from oneact_gym.augment.takeover import TakeoverReport, takeover_dataset
    from oneact_gym.augment.warp import resample_plan, warp_demo

__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
