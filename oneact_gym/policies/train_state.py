"""What the training loop and its callbacks share: the policy contract, the run's state, and
the result a run returns.

The trainer knows a policy only through :class:`TrainablePolicy` (it never imports
:class:`~oneact_gym.policies.ActionChunkPolicy`); callbacks read and update one
:class:`TrainState`; :func:`~oneact_gym.policies.training.train` returns a :class:`TrainResult`
instead of writing into the policy.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch
from torch import Tensor

from oneact_gym.policies.act import ACTModel
from oneact_gym.policies.checkpoint import checkpoint_path
from oneact_gym.policies.config import ACTConfig
from oneact_gym.policies.dataset import ChunkBatch, ChunkDataset

if TYPE_CHECKING:
    from oneact_gym.policies.feature_cache import KeypointCache

__all__ = ["TrainResult", "TrainState", "TrainablePolicy"]


class TrainablePolicy(Protocol):
    """What the trainer needs from a policy (``ActionChunkPolicy`` provides it)."""

    config: ACTConfig
    device: torch.device
    model: ACTModel
    seed: int
    task: str | None
    state_dim: int
    scene_dim: int
    action_dim: int

    @property
    def stats(self) -> Mapping[str, Any] | None:
        """Normalisation statistics, or ``None`` while unset."""

    @property
    def chunk_size(self) -> int:
        """Actions per predicted chunk."""

    def compute_loss(self, batch: ChunkBatch, use_posterior: bool = True) -> dict[str, Tensor]:
        """``{"l1", "kl", "total"}`` scalar losses of a device-resident batch."""

    def predict_chunk(self, observation: Mapping[str, Any]) -> np.ndarray:
        """``(n_envs, H, A)`` actions in metres."""

    def describe(self, trained_steps: int | None = None) -> dict[str, Any]:
        """The JSON record of the policy, with ``trained_steps`` recorded."""

    def save(self, path: str | os.PathLike, trained_steps: int | None = None) -> Path:
        """Write the policy folder; returns it."""


@dataclass(frozen=True)
class TrainResult:
    """What one call of :func:`~oneact_gym.policies.training.train` learned.

    Attributes:
        steps: gradient steps done in total (a resumed run counts the earlier ones).
        steps_this_call: gradient steps done by this call.
        wall_time_s: wall time of this call's loop [s].
        best_val_l1: best validation L1 (normalised actions, z = 0); ``inf`` without
            validation episodes.
        best_step: step of ``best_val_l1`` (the latest step when there is no validation split;
            -1 before any).
        last_val_l1: the last validation L1 (``inf`` before any).
        last_eval_success_rate: the last ``eval/success_rate`` in [0, 1], ``None`` without an
            eval env.
        run_dir: the TensorBoard run folder, ``None`` when nothing was logged.
        checkpoint: ``<out_dir>/checkpoints/last.pt``, ``None`` without ``out_dir``.
        stopped_early: a callback returned ``False`` before ``total_steps``.
    """

    steps: int
    steps_this_call: int
    wall_time_s: float
    best_val_l1: float
    best_step: int
    last_val_l1: float
    last_eval_success_rate: float | None
    run_dir: str | None
    checkpoint: str | None = None
    stopped_early: bool = False


@dataclass
class TrainState:
    """The state of a training run, shared by the loop and its callbacks.

    The loop owns ``step``, ``losses``, ``grad_norm``, ``batch`` and ``logged``; the
    validation callback owns ``best_val``, ``best_step``, ``last_val``; the eval callback
    ``last_eval``; the TensorBoard callback ``run_dir`` and ``writer``.
    """

    policy: TrainablePolicy
    dataset: ChunkDataset
    total_steps: int
    seed: int
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    generator: torch.Generator
    train_ids: Tensor
    val_ids: Tensor
    camera_index: Tensor | None
    out_dir: Path | None
    fingerprint: str
    step: int = 0
    start_step: int = 0
    resumed: bool = False
    best_val: float = math.inf
    best_step: int = -1
    last_val: float = math.inf
    last_eval: float | None = None
    run_dir: Path | None = None
    writer: Any = None
    losses: dict[str, float] = field(default_factory=dict)
    grad_norm: float = math.nan
    batch: ChunkBatch | None = None
    logged: dict[str, float] | None = None
    stop_signal: str | None = None
    stopped_early: bool = False
    feature_cache: KeypointCache | None = None  # a frozen encoder's keypoints, or None

    def at(self, every: int) -> bool:
        """Whether this step is a multiple of ``every`` or the last one."""
        return self.step % every == 0 or self.step == self.total_steps

    def scalar(self, tag: str, value: float) -> None:
        """Log a TensorBoard scalar at this step (nothing when no writer is open)."""
        if self.writer is not None:
            self.writer.add_scalar(tag, value, self.step)

    @property
    def checkpoint_file(self) -> Path | None:
        """``<out_dir>/checkpoints/last.pt`` (``None`` without ``out_dir``)."""
        return None if self.out_dir is None else checkpoint_path(self.out_dir)

    def result(self, wall_time_s: float) -> TrainResult:
        """The :class:`TrainResult` of the run so far."""
        ckpt = self.checkpoint_file
        return TrainResult(
            steps=self.step,
            steps_this_call=self.step - self.start_step,
            wall_time_s=wall_time_s,
            best_val_l1=self.best_val,
            best_step=self.best_step,
            last_val_l1=self.last_val,
            last_eval_success_rate=self.last_eval,
            run_dir=str(self.run_dir) if self.run_dir is not None else None,
            checkpoint=str(ckpt) if ckpt is not None and ckpt.is_file() else None,
            stopped_early=self.stopped_early,
        )
