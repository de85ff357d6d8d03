"""ACT policies: the network, its training, and the SB3-style ``ActionChunkPolicy``.

One module per concept: ``config`` (the validated config and presets), ``act`` (the network),
``processor`` (normalisation, apart from the network), ``dataset`` (the chunk sampler),
``action_chunk_policy`` (the policy users hold), ``serialization`` (the saved-policy folder),
``training`` (the loop), ``callbacks`` (checkpoint, validation, TensorBoard, evaluation,
progress), ``checkpoint`` (``last.pt`` / ``prev.pt``), ``train_state`` (what the loop and its
callbacks share, and the ``TrainResult``), ``pretrain`` and ``feature_cache`` (the camera
encoder pretrained, frozen, its keypoints cached).

Names are imported lazily (PEP 562), so importing the package -- which the CLI does for
``oneact-gym --help`` -- does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from oneact_gym._lazy import lazy_exports

__all__ = [
    "ACTConfig",
    "ACTModel",
    "ActionChunkPolicy",
    "BaseCallback",
    "CheckpointError",
    "ChunkBatch",
    "ChunkDataset",
    "FORMAT_VERSION",
    "NonFiniteLossError",
    "PRESETS",
    "PRESET_DEFAULT_STEPS",
    "TrainResult",
    "TrainSettings",
    "make_config",
    "rollout_success_rate",
]

_WHERE = {
    "ACTConfig": "config",
    "PRESETS": "config",
    "PRESET_DEFAULT_STEPS": "config",
    "make_config": "config",
    "ACTModel": "act",
    "ActionChunkPolicy": "action_chunk_policy",
    "FORMAT_VERSION": "action_chunk_policy",
    "ChunkBatch": "dataset",
    "ChunkDataset": "dataset",
    "NonFiniteLossError": "training",
    "TrainResult": "train_state",
    "TrainSettings": "training",
    "BaseCallback": "callbacks",
    "rollout_success_rate": "callbacks",
    "CheckpointError": "checkpoint",
}

if TYPE_CHECKING:
    from oneact_gym.policies.act import ACTModel
    from oneact_gym.policies.action_chunk_policy import FORMAT_VERSION, ActionChunkPolicy
    from oneact_gym.policies.callbacks import BaseCallback, rollout_success_rate
    from oneact_gym.policies.checkpoint import CheckpointError
    from oneact_gym.policies.config import PRESET_DEFAULT_STEPS, PRESETS, ACTConfig, make_config
    from oneact_gym.policies.dataset import ChunkBatch, ChunkDataset
    from oneact_gym.policies.train_state import TrainResult
    from oneact_gym.policies.training import NonFiniteLossError, TrainSettings


__getattr__, __dir__ = lazy_exports(
    __name__, {k: f"oneact_gym.policies.{v}" for k, v in _WHERE.items()}, __all__
)
