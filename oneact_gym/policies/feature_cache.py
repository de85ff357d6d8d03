"""A frozen camera encoder: weights from another policy, and its keypoints computed once.

With ``ACTConfig.freeze_encoder`` the camera encoder (the backbones and the spatial-softmax
heads, :meth:`~oneact_gym.policies.act.ACTModel.encoder_modules`) does not train; the rest of
the network learns on its output. Its weights come from in-domain pretraining
(``pretrain_steps``), ImageNet (``pretrained_backbone``) or another trained policy
(:func:`copy_encoder`: issue #24 found the encoder to be what separates a strong camera policy
from a weak one, docs/results.md).

A frozen encoder maps each frame to the same keypoints at every step, so
:func:`build_keypoint_cache` computes them once, before the first gradient step, for every
frame of the dataset: ``versions`` per frame, the unshifted image first and then randomly
shifted copies (``random_shift`` px, seeded), so the shift augmentation is kept. Each training
sample then reads one version, drawn from the sampler's generator
(:meth:`KeypointCache.attach`), instead of running the conv nets: a training step costs about
what a state policy's does. Size: ``versions x cameras x K x 2`` float32 per frame, 4 KiB for
the ``cpu-pixels`` preset's 2 cameras x 32 keypoints at 8 versions.

Validation (``val/l1``) and inference run the encoder on the images as before; on the
unshifted images it gives the cached version 0.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from oneact_gym.policies.act import ACTModel
from oneact_gym.policies.dataset import ChunkBatch, ChunkDataset

__all__ = [
    "ENCODER_PREFIXES",
    "KeypointCache",
    "build_keypoint_cache",
    "check_two_stage_under_ddp",
    "copy_encoder",
    "crosses_freeze",
    "frozen_by",
]

#: state-dict prefixes of the camera encoder's tensors (backbones, spatial-softmax heads)
ENCODER_PREFIXES = ("backbones.", "keypoints.")
#: config fields two policies must share for one's encoder to fit the other
_ENCODER_FIELDS = ("cameras", "image_size", "backbone", "shared_backbone", "n_keypoints")
#: frames per forward pass while the cache is built
_BUILD_BATCH = 256


def copy_encoder(policy: Any, source: Any) -> int:
    """Copy the camera encoder of the policy ``source`` (e.g. ``ActionChunkPolicy.load(
    "runs/push_pixels/model")``) into ``policy``'s network, in place; the rest of ``policy``
    keeps its own weights.

    Returns:
        the number of tensors copied.

    Raises:
        ValueError: the two policies read other cameras or image sizes, or use another
            backbone, keypoint count or backbone sharing (the message names the field).
    """
    for name in _ENCODER_FIELDS:
        mine, theirs = getattr(policy.config, name), getattr(source.config, name)
        if mine != theirs:
            raise ValueError(
                f"the source's camera encoder does not fit: its {name} is {theirs!r}, this "
                f"policy's {mine!r}; build this policy with the source's {name} (on the "
                f"command line: --set {name}='{json.dumps(theirs)}')"
            )
    weights = {k: v for k, v in source.model.state_dict().items() if k.startswith(ENCODER_PREFIXES)}
    if not weights:
        raise ValueError("the source policy has no camera encoder (a state policy)")
    missing, unexpected = policy.model.load_state_dict(weights, strict=False)
    if unexpected or any(k.startswith(ENCODER_PREFIXES) for k in missing):
        raise ValueError(f"the source's encoder tensors do not fit: {unexpected or missing}")
    return len(weights)


@dataclass(frozen=True)
class KeypointCache:
    """Every frame's keypoints from a frozen encoder.

    Attributes:
        points: (n_frames, versions, n_cams, K, 2) float32, rows as in the dataset's
            concatenated arrays, cameras in the policy's order, (x, y) in [-1, 1].
        offsets: (n_episodes,) first row of each episode (the dataset's).
    """

    points: Tensor
    offsets: Tensor

    @property
    def versions(self) -> int:
        """Keypoint versions per frame (1: unshifted only)."""
        return int(self.points.shape[1])

    @property
    def nbytes(self) -> int:
        """Memory of the cache [bytes]."""
        return self.points.numel() * self.points.element_size()

    def attach(self, batch: ChunkBatch, generator: torch.Generator) -> ChunkBatch:
        """``batch`` with each sample's cached keypoints (one version drawn per sample from
        ``generator``) in place of its images."""
        rows = self.offsets[batch.episode] + batch.start
        pick = torch.randint(0, self.versions, (len(batch),), generator=generator)
        return replace(batch, images=None, image_points=self.points[rows, pick])


def build_keypoint_cache(
    model: ACTModel,
    dataset: ChunkDataset,
    camera_index: Tensor | None,
    versions: int,
    seed: int,
    device: torch.device | str = "cpu",
    on_batch: Callable[[int], None] | None = None,
) -> KeypointCache:
    """The keypoints of every frame of ``dataset`` through ``model``'s (frozen) encoder.

    Args:
        model: an ACT network with keypoint tokens.
        dataset: the training dataset, with the images of the model's cameras.
        camera_index: positions of the model's cameras among the dataset's (``None``: same).
        versions: keypoint versions per frame: the unshifted image, then ``versions - 1``
            copies shifted by up to ``config.random_shift`` px (1 when that is 0).
        seed: seed of the shifts (drawn from a forked generator: the caller's global RNG
            state is left as it was).
        device: where the encoder runs; the cache is kept on the CPU.
        on_batch: called with the number of frames done after each forward pass.
    """
    if dataset.images is None:
        raise ValueError("the dataset holds no camera images: nothing to cache")
    if versions < 1:
        raise ValueError(f"versions must be >= 1, got {versions}")
    versions = versions if model.config.random_shift else 1
    n = int(dataset.images.shape[0])
    out = torch.empty(n, versions, len(model.cameras), model.config.n_keypoints, 2)
    was_training = model.training
    model.eval()
    try:
        dev = torch.device(device)
        forked = [dev] if dev.type == "cuda" else []  # the shifts draw on the encoder's device
        with torch.random.fork_rng(devices=forked), torch.no_grad():
            torch.manual_seed(int(seed))
            for lo in range(0, n, _BUILD_BATCH):
                images = dataset.images[lo : lo + _BUILD_BATCH]
                if camera_index is not None:
                    images = images[:, camera_index]
                images = images.to(device)
                for v in range(versions):
                    out[lo : lo + len(images), v] = model.camera_points(images, augment=v > 0).cpu()
                if on_batch is not None:
                    on_batch(min(lo + _BUILD_BATCH, n))
    finally:
        model.train(was_training)
    return KeypointCache(points=out, offsets=dataset.offsets.clone())


def frozen_by(config: Any, step: int) -> bool:
    """Whether a two-stage run (``ACTConfig.freeze_encoder_at``) has frozen its encoder by
    ``step``."""
    at = getattr(config, "two_stage_at", 0)
    return bool(at) and step >= at


def crosses_freeze(config: Any, start: int, total_steps: int) -> bool:
    """Whether a run from step ``start`` to ``total_steps`` freezes its encoder on the way
    (``ACTConfig.freeze_encoder_at``): it has both stages."""
    return int(start) < getattr(config, "two_stage_at", 0) < total_steps


def check_two_stage_under_ddp(config: Any, start: int, total_steps: int) -> None:
    """Refuse a ``torchrun`` run from step ``start`` to ``total_steps`` that crosses
    ``freeze_encoder_at``: DDP reduces the gradients of the parameters it started with at
    every step. One resumed past it is fine (the encoder is frozen before DDP starts).

    Raises:
        ValueError: the run would freeze the encoder mid-run.
    """
    if crosses_freeze(config, start, total_steps):
        raise ValueError(
            f"freeze_encoder_at={config.two_stage_at} stops the encoder's gradients mid-run, "
            "which torchrun's DistributedDataParallel does not allow: train on one process, set "
            "freeze_encoder_at=0, or freeze from the start (freeze_encoder=true with the "
            "encoder of a trained policy)"
        )
