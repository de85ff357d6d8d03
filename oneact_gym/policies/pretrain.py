"""In-domain self-supervised pretraining of the camera encoder: a deep spatial autoencoder.

Finn et al. (2016), "Deep Spatial Autoencoders for Visuomotor Learning": each camera's conv
backbone and spatial-softmax head -- the policy's own modules (:mod:`oneact_gym.policies.act`)
-- learn ``K`` keypoints from which a decoder must redraw a downsampled colour copy of the image
(:class:`SpatialAutoencoder`: Finn et al.'s linear decoder, or one that draws a blob at each
keypoint). The targets are the images themselves: no labels and no sim-only information, so
the same pretraining works on a real robot's recordings. The images are those of the training
episodes (the validation episodes stay held out), shifted as in training (``random_shift``; the
target is the shifted image, so the keypoints follow what moved).

``ACTConfig.pretrain_steps > 0`` turns it on: :func:`~oneact_gym.policies.training.train` calls
:func:`pretrain_keypoints` at a fresh start, before ACT's first gradient step, and drops the
decoder afterwards (it is not part of the saved policy). A resumed run restores the pretrained
and trained weights from its checkpoint and does not pretrain again. Finn et al.'s smoothness
term (keypoints of successive frames stay close) is not used: batches are random frames.

Cost: a step is the backbone's forward and backward on ``batch_size`` images per camera, about
the camera half of an ACT step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oneact_gym.policies.act import ACTModel
from oneact_gym.policies.dataset import ChunkDataset
from oneact_gym.policies.vision import random_shift

__all__ = [
    "DECODERS",
    "DECODER_CHANNELS",
    "GAUSSIAN_SIGMA",
    "RECON_SIDE",
    "PretrainResult",
    "SpatialAutoencoder",
    "gaussian_maps",
    "pretrain_keypoints",
]

#: side [px] of the colour image each camera's keypoints must redraw (Finn et al. redraw a
#: 60 x 60 image at a quarter of its area; 32 px keeps a 4 cm block at ~2 px from a 64 px view)
RECON_SIDE = 32
#: std of each keypoint's blob in the decoder, in keypoint units ([-1, 1] across the image)
GAUSSIAN_SIGMA = 0.1
#: channels of the decoder's hidden convolutions
DECODER_CHANNELS = 32
#: the decoders :class:`SpatialAutoencoder` builds
DECODERS = ("linear", "blobs")


def gaussian_maps(points: Tensor, side: int, sigma: float = GAUSSIAN_SIGMA) -> Tensor:
    """(N, K, 2) keypoints, (x, y) in [-1, 1] -> (N, K, side, side) Gaussian blobs of std
    ``sigma`` (in the same [-1, 1] units) centred on them, peak 1."""
    axis = torch.linspace(-1.0, 1.0, side, device=points.device, dtype=points.dtype)
    dx = (axis[None, None, None, :] - points[..., 0, None, None]) ** 2  # (N, K, 1, side)
    dy = (axis[None, None, :, None] - points[..., 1, None, None]) ** 2  # (N, K, side, 1)
    return torch.exp(-(dx + dy) / (2.0 * sigma**2))


class SpatialAutoencoder(nn.Module):
    """The keypoints of ``model``'s cameras -> one decoder per camera -> a ``side x side`` RGB
    image in [0, 1].

    ``decoder="linear"``: Finn et al.'s, one linear map from the ``2K`` coordinates to the
    image. ``"blobs"``: a Gaussian blob at each keypoint (:func:`gaussian_maps`), the ``K``
    blob maps turned into the image by three 3x3 convolutions over a learned background image;
    it can draw an object where a keypoint is, which a linear map of the coordinates cannot.

    Args:
        model: an ACT network with keypoint tokens (``image_tokens`` ``"keypoints"`` or
            ``"camera"``); its backbones and spatial-softmax heads are trained in place.
        side: side of the reconstruction [px].
        decoder: ``"linear"`` or ``"blobs"`` (see above).

    ``forward(images) -> loss``: images (B, n_cams, h, w, 3) uint8; the loss is the mean squared
    error per pixel and channel, averaged over cameras.
    """

    def __init__(self, model: ACTModel, side: int = RECON_SIDE, decoder: str = "linear") -> None:
        super().__init__()
        if model.keypoints is None:
            raise ValueError(
                "the spatial autoencoder pretrains spatial-softmax keypoints: build the policy "
                "with image_tokens='keypoints' or 'camera'"
            )
        if not isinstance(side, int) or side < 4:
            raise ValueError(f"side must be an integer >= 4 [px], got {side!r}")
        if decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
        self.side, self.decoder = side, decoder
        k, width = model.config.n_keypoints, DECODER_CHANNELS
        if decoder == "linear":
            self.decoders = nn.ModuleList(
                nn.Linear(2 * k, 3 * side * side) for _ in model.cameras
            )
        else:
            self.decoders = nn.ModuleList(
                nn.Sequential(
                    nn.Conv2d(k, width, 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(width, width, 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(width, 3, 3, padding=1),
                )
                for _ in model.cameras
            )
        self.backgrounds = nn.Parameter(torch.full((len(model.cameras), 3, side, side), 0.5))
        # not a submodule: the policy's network is trained through it, not owned by it
        self._model = [model]

    @property
    def model(self) -> ACTModel:
        """The ACT network whose camera encoder is trained."""
        return self._model[0]

    def encoder_parameters(self) -> list[nn.Parameter]:
        """The parameters pretraining changes in the policy: backbones and keypoint heads."""
        return [p for m in self.model.encoder_modules() for p in m.parameters()]

    def forward(self, images: Tensor) -> Tensor:
        """(B, n_cams, h, w, 3) uint8 -> scalar reconstruction loss."""
        model = self.model
        assert model.keypoints is not None
        if images.dtype != torch.uint8 or images.dim() != 5 or images.shape[-1] != 3:
            raise ValueError(f"images must be (B, n_cams, h, w, 3) uint8, got {images.shape}")
        if images.shape[1] != len(self.decoders):
            raise ValueError(f"expected {len(self.decoders)} cameras, got {images.shape[1]}")
        losses = []
        for cam, decoder in enumerate(self.decoders):
            shifted = random_shift(images[:, cam].permute(0, 3, 1, 2), model.config.random_shift)
            x = model._prep_image(shifted.permute(0, 2, 3, 1), augment=False)
            points = model.keypoints_of(cam, x)  # (B, K, 2)
            target = F.interpolate(shifted.float().div(255.0), size=(self.side, self.side),
                                   mode="area")  # fmt: skip
            drawn = self.backgrounds[cam] + (
                decoder(points.flatten(1)).view(-1, 3, self.side, self.side)
                if self.decoder == "linear"
                else decoder(gaussian_maps(points, self.side))
            )
            losses.append(F.mse_loss(drawn, target))
        return torch.stack(losses).mean()


@dataclass(frozen=True)
class PretrainResult:
    """What :func:`pretrain_keypoints` did.

    Attributes:
        steps: gradient steps.
        first_loss: reconstruction loss (MSE per pixel and channel, images in [0, 1]) of the
            first step, before any update.
        last_loss: mean loss of the last ``min(50, steps)`` steps.
        wall_time_s: wall time [s], the optimiser's construction included (the first one in a
            process imports parts of torch: ~3 s here).
    """

    steps: int
    first_loss: float
    last_loss: float
    wall_time_s: float


def pretrain_keypoints(
    model: ACTModel,
    dataset: ChunkDataset,
    episode_ids: Tensor,
    steps: int,
    *,
    batch_size: int,
    lr: float,
    generator: torch.Generator,
    camera_index: Tensor | None = None,
    device: torch.device | str = "cpu",
    on_step: Callable[[int, float], None] | None = None,
    decoder: str = "linear",
) -> PretrainResult:
    """Train ``model``'s camera backbones and keypoint heads as a spatial autoencoder.

    Args:
        model: the policy's ACT network (keypoint tokens); changed in place.
        dataset: the training data (images in memory).
        episode_ids: the episodes whose frames are used (the training split).
        steps: gradient steps (>= 1).
        batch_size: frames per step (each with all of its cameras).
        lr: Adam learning rate.
        generator: draws the frames (the global generator draws the shifts).
        camera_index: the dataset cameras the model reads, in its order (``None``: all).
        device: where the network is.
        on_step: called as ``on_step(step, loss)`` after each step (a progress bar).
        decoder: the decoder :class:`SpatialAutoencoder` builds (``"linear"`` or ``"blobs"``).

    Returns:
        The losses and time (:class:`PretrainResult`).
    """
    t0 = time.perf_counter()
    if dataset.images is None:
        raise ValueError("pretraining the camera encoder needs a dataset with camera images")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    autoencoder = SpatialAutoencoder(model, decoder=decoder).to(device)
    params = [*autoencoder.encoder_parameters(), *autoencoder.decoders.parameters(),
              autoencoder.backgrounds]
    grad_was = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(True)
    optimizer = torch.optim.Adam(params, lr=lr)
    rows = dataset.frame_rows(episode_ids)
    if rows.numel() == 0:
        raise ValueError("pretraining needs at least one training episode")
    was_training = model.training
    model.train()
    first, recent = math.nan, []
    try:
        for step in range(1, steps + 1):
            pick = rows[torch.randint(0, rows.numel(), (batch_size,), generator=generator)]
            images = dataset.images[pick]
            if camera_index is not None:
                images = images[:, camera_index]
            loss = autoencoder(images.to(device))
            if not torch.isfinite(loss):
                raise FloatingPointError(
                    f"pretraining loss became {float(loss)} at step {step}: lower lr (--set lr=...)"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            value = float(loss.detach())
            first = value if step == 1 else first
            recent = [*recent[-49:], value]
            if on_step is not None:
                on_step(step, value)
    finally:
        for p, g in zip(params, grad_was, strict=True):
            p.requires_grad_(g)
        model.train(was_training)
    return PretrainResult(steps, first, sum(recent) / len(recent), time.perf_counter() - t0)
