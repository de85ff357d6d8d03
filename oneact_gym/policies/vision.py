"""Camera encoders of ACT beside the ResNet18 trunk: a shallow conv net, spatial-softmax keypoints
and the random-shift augmentation.

Which one a policy uses is ``ACTConfig.backbone`` / ``image_tokens`` / ``random_shift``; the
network (:mod:`oneact_gym.policies.act`) assembles them. Shapes: ``N`` images, ``C`` channels,
``h x w`` feature map, ``K`` keypoints. Keypoint coordinates are in [-1, 1] across the feature
map (-1: left/top edge centre, +1: right/bottom), not in pixels.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["SHALLOW_CONV_CHANNELS", "SpatialSoftmax", "random_shift", "shallow_conv"]

#: output channels of :func:`shallow_conv`
SHALLOW_CONV_CHANNELS = 32


def shallow_conv() -> nn.Module:
    """A 3-layer conv net (16-32-32 channels), output stride 4.

    Sized for 48-96 px images on a CPU: ~8 MFLOP per 64 px image, against ~0.6 GFLOP for
    ResNet18's full trunk. Forward + backward of 128 images at 64 px took ~0.1 s on one core
    of the 2-core dev VM, ResNet18's first stage alone ~1 s (docs/act.md). No normalisation
    layers: batch statistics of few-demo data are noisy, and three layers train without them
    (robomimic's low-data encoders do the same).
    """
    c = SHALLOW_CONV_CHANNELS
    return nn.Sequential(
        nn.Conv2d(3, 16, kernel_size=5, stride=2, padding=2),
        nn.ReLU(inplace=True),
        nn.Conv2d(16, c, kernel_size=3, stride=2, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(c, c, kernel_size=3, padding=1),
    )


class SpatialSoftmax(nn.Module):
    """Feature map -> ``K`` keypoints: the softmax-weighted mean position of each of ``K``
    learned 1x1-conv channels (Levine et al. 2016; robomimic's low-data pooling).

    Args:
        in_channels: ``C`` of the feature map.
        n_keypoints: ``K``.

    ``forward((N, C, h, w)) -> (N, K, 2)``, (x, y) in [-1, 1]. The softmax temperature is
    learned (initially 1).
    """

    def __init__(self, in_channels: int, n_keypoints: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, n_keypoints, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, features: Tensor) -> Tensor:
        """(N, C, h, w) -> (N, K, 2) expected (x, y) of each keypoint channel."""
        heat = self.proj(features)
        n, k, h, w = heat.shape
        attn = torch.softmax(heat.flatten(2) / self.log_temperature.exp(), dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=heat.device, dtype=heat.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=heat.device, dtype=heat.dtype)
        grid = torch.stack(
            (xs[None, :].expand(h, w).reshape(-1), ys[:, None].expand(h, w).reshape(-1)), dim=1
        )  # (h * w, 2)
        return attn @ grid


def random_shift(images: Tensor, pad: int) -> Tensor:
    """Shift each image by a random whole number of pixels in [-pad, pad] along both axes,
    filling with the edge pixels (DrQ's augmentation). Draws from torch's global generator,
    which the training loop seeds.

    Works on any dtype (the training network shifts the uint8 images before it converts them:
    a quarter of the bytes to move) and any memory layout; the result is an (N, C, h, w) view of
    channels-last (N, h, w, C) memory. The edge padding is two ``index_select`` calls shared by
    the batch and the shift one slice per image, ~3x faster than one advanced-indexing gather
    over the batch (the same values: both copy pixels).

    Args:
        images: (N, C, h, w).
        pad: largest shift [px]; 0 returns ``images`` unchanged.
    """
    if pad <= 0:
        return images
    n, _, h, w = images.shape
    offsets = torch.randint(0, 2 * pad + 1, (n, 2), device=images.device).tolist()
    rows = torch.arange(-pad, h + pad, device=images.device).clamp_(0, h - 1)
    cols = torch.arange(-pad, w + pad, device=images.device).clamp_(0, w - 1)
    padded = images.permute(0, 2, 3, 1).index_select(1, rows).index_select(2, cols)
    out = torch.stack([padded[i, r : r + h, c : c + w] for i, (r, c) in enumerate(offsets)])
    return out.permute(0, 3, 1, 2)  # (n, C, h, w) view of (n, h, w, C) memory
