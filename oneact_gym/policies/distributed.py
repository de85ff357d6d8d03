"""Distributed training under ``torchrun``: one ACT trained by several processes with DDP.

``torchrun --nproc_per_node N -m oneact_gym train ...`` (or ``--nnodes``/``--rdzv-endpoint``
for several nodes) starts N copies of the command with ``WORLD_SIZE``, ``RANK`` and
``LOCAL_RANK`` set. :func:`from_env` sees them and :func:`oneact_gym.policies.training.train`
then:

* joins the process group (``gloo`` on CPU, ``nccl`` on CUDA; CUDA rank ``r`` uses its node's
  GPU ``LOCAL_RANK``), and wraps the network in ``DistributedDataParallel``, which starts every
  rank from rank 0's weights and averages the gradients after each backward pass;
* shards the batch sampler by rank: every rank draws the same global batch of ``batch_size``
  samples from the same seeded generator (so the sequence of batches is the single-process
  one) and trains on its own ``batch_size / WORLD_SIZE`` rows of it;
* logs the losses averaged over ranks; rank 0 alone writes checkpoints, the best policy,
  TensorBoard and (in ``oneact-gym train``) the final policy, shows the progress bar and
  prints; the other ranks keep nothing on disk.

``--resume`` works as in one process: every rank reads the checkpoint (on one node, or a file
system all nodes see) and restores the same step, weights, optimiser, scheduler and generator.
Without these variables (or with ``WORLD_SIZE=1``) nothing here runs and a training is the
single-process one, bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["DistributedTraining", "from_env", "is_main_process"]


def _env_int(name: str, default: int) -> int:
    text = os.environ.get(name, "")
    try:
        return int(text) if text else default
    except ValueError:
        raise ValueError(f"environment variable {name}={text!r} must be an integer") from None


def is_main_process() -> bool:
    """``True`` unless this process is a ``torchrun`` rank other than 0."""
    return _env_int("RANK", 0) == 0


@dataclass
class DistributedTraining:
    """This process's place in a ``torchrun`` job; see the module docstring.

    Attributes:
        world_size: processes in the job (> 1).
        rank: this process, ``0 .. world_size - 1``.
        local_rank: this process on its node (its GPU index on CUDA).
    """

    world_size: int
    rank: int
    local_rank: int
    _ddp: Any = None
    _owns_group: bool = False

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0 (the one that writes)."""
        return self.rank == 0

    def rank_settings(self, settings: Any) -> Any:
        """``settings`` (a ``TrainSettings``) as this rank runs them: unchanged on rank 0; the
        other ranks write nothing (no out_dir, no TensorBoard) and print nothing."""
        if self.is_main:
            return settings
        return dataclasses.replace(
            settings, out_dir=None, tensorboard_log=None, progress_bar=False, verbose=False
        )

    def start(self, policy: Any) -> None:
        """Join the process group and wrap ``policy.model`` in DDP.

        Raises:
            ValueError: the batch size is not a multiple of the world size, or a CUDA rank has
                no GPU ``LOCAL_RANK``.
        """
        import torch.distributed as dist

        batch = int(policy.config.batch_size)
        if batch % self.world_size:
            raise ValueError(
                f"batch_size {batch} is not a multiple of the {self.world_size} torchrun "
                f"processes: use --batch-size {self.world_size * max(1, batch // self.world_size)}"
            )
        cuda = policy.device.type == "cuda"
        if cuda and self.local_rank >= torch.cuda.device_count():
            raise ValueError(
                f"LOCAL_RANK {self.local_rank} but this node has {torch.cuda.device_count()} "
                "GPUs: start at most that many processes per node (--nproc_per_node)"
            )
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if cuda else "gloo")
            self._owns_group = True
        from torch.nn.parallel import DistributedDataParallel

        self._ddp = DistributedDataParallel(
            policy.model,
            device_ids=[self.local_rank] if cuda else None,
        )

    def shard(self, batch: Any) -> Any:
        """This rank's contiguous ``len(batch) / world_size`` rows of the global batch."""
        n = len(batch) // self.world_size
        return batch.rows(self.rank * n, (self.rank + 1) * n)

    def compute_loss(self, policy: Any, batch: Any) -> dict[str, torch.Tensor]:
        """``policy.compute_loss(batch)`` with the forward pass through the DDP wrapper (so the
        backward pass averages the gradients over ranks)."""
        model = policy.model
        policy.model = self._ddp
        try:
            return policy.compute_loss(batch)
        finally:
            policy.model = model

    def mean_values(self, values: Mapping[str, float]) -> dict[str, float]:
        """The losses averaged over ranks (the loss of the global batch, for logs)."""
        import torch.distributed as dist

        keys = list(values)
        t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
        dist.all_reduce(t)
        return {k: float(v) / self.world_size for k, v in zip(keys, t.tolist(), strict=True)}

    def close(self) -> None:
        """Wait for every rank, then leave the process group if :meth:`start` joined it."""
        import torch.distributed as dist

        self._ddp = None
        if self._owns_group and dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()
        self._owns_group = False


def from_env() -> DistributedTraining | None:
    """The ``torchrun`` job this process belongs to, or ``None`` when it runs alone."""
    world = _env_int("WORLD_SIZE", 1)
    if world <= 1:
        return None
    rank = _env_int("RANK", 0)
    if not 0 <= rank < world:
        raise ValueError(f"RANK={rank} must be in 0..{world - 1} (WORLD_SIZE={world})")
    return DistributedTraining(world, rank, _env_int("LOCAL_RANK", rank))
