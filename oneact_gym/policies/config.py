"""Hyper-parameters of the ACT policy: a validated dataclass and its named presets.

``ACTConfig`` holds what shapes the network and its training (sizes, optimiser, loss weights) and
which inputs it reads (cameras, whether the privileged ``scene`` vector is a token). What comes
from the data (state/scene sizes, normalisation statistics, task) lives beside it in the saved
policy, not here. Every invalid combination fails at construction, with the fix in the message.

Presets (see ``docs/act.md`` for the measurements behind ``"cpu"``):

* ``"paper"``: the published code's settings (hidden 512, feedforward 3200, 8 heads, 4 encoder
  layers, batch 8, lr 1e-5, chunk 25, kl_weight 10, ImageNet ResNet18).
* ``"cpu"``: small enough that state-input training on 100 push demos reaches its goal in a few
  minutes on a 2-core CPU.
* ``"cpu-pixels"``: camera input on a CPU: the ``cpu`` transformer over one token per camera
  (spatial-softmax keypoints of ResNet18 cut after its first stage, random init), 64 px images,
  random-shift augmentation.
  ``run`` and ``bench`` pick it for camera input without CUDA (:func:`default_preset`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ACTConfig",
    "BACKBONES",
    "IMAGE_TOKENS",
    "MAX_CACHE_SHIFTS",
    "MAX_SIZES",
    "PRESETS",
    "PRESET_DEFAULT_STEPS",
    "PRESET_IMAGE_SIZE",
    "default_preset",
    "make_config",
]

_SCHEDULES = ("constant", "cosine")

#: camera backbones: name -> (output channels, output stride [px]). ``resnet18``: torchvision's
#: trunk up to layer4 (ACT's); ``resnet18-layerN``: the same trunk cut after layer N (the first
#: layers of the ImageNet weights when pretrained); ``conv``: a shallow 4-layer conv net
#: (:func:`oneact_gym.policies.vision.shallow_conv`), always randomly initialised.
BACKBONES: dict[str, tuple[int, int]] = {
    "resnet18": (512, 32),
    "resnet18-layer1": (64, 4),
    "resnet18-layer2": (128, 8),
    "resnet18-layer3": (256, 16),
    "conv": (32, 4),
}

#: how a camera's feature map becomes transformer tokens: ``grid``: one token per feature-map
#: cell with a 2D sine position (ACT's); ``keypoints``: ``n_keypoints`` spatial-softmax
#: keypoints per camera, one token each with a learned position; ``camera``: the same keypoints
#: as one token per camera (a linear map of its K (x, y) pairs, robomimic's low-data pooling).
#: The transformer's cost grows with the token count: on a CPU ``camera`` is the cheap one.
IMAGE_TOKENS = ("grid", "keypoints", "camera")


#: the largest value of each size field (the paper preset's are 25 / 512 / 8 / 3200 / 4 / 1 / 4 /
#: 32 / 8): a config beyond them (an edited ``policy.json``, a typo in ``--set``) is refused
#: before anything is allocated
MAX_SIZES: dict[str, int] = {
    "chunk_size": 10_000,
    "hidden_dim": 8192,
    "n_heads": 256,
    "dim_feedforward": 65_536,
    "n_encoder_layers": 64,
    "n_decoder_layers": 64,
    "n_vae_encoder_layers": 64,
    "latent_dim": 4096,
    "batch_size": 1_000_000,
    "n_keypoints": 4096,
    "image_side": 4096,
}

#: the most keypoint versions per frame the feature cache of a frozen encoder holds
#: (``feature_cache_shifts``): 64 x 2 cameras x 32 keypoints x 2 floats = 32 KiB a frame
MAX_CACHE_SHIFTS = 64


def _check_real(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")


@dataclass(frozen=True)
class ACTConfig:
    """Sizes and training settings of an ACT policy (all validated in ``__post_init__``).

    Attributes:
        chunk_size: H, actions predicted per query (the paper's 25 = 1 s at 25 Hz).
        hidden_dim: transformer width d_model.
        n_heads: attention heads; must divide ``hidden_dim``.
        dim_feedforward: width of each transformer layer's MLP.
        n_encoder_layers: layers of the main (observation) encoder.
        n_decoder_layers: layers of the action decoder. ACT's original code builds 7 but only the
            first layer's output reaches the loss, so 1 is the faithful setting.
        n_vae_encoder_layers: layers of the CVAE (style) encoder used only in training.
        latent_dim: size of the CVAE style variable z (z = 0 at inference).
        dropout: dropout probability inside the transformer layers.
        kl_weight: weight of the KL term against the L1 action loss.
        lr: AdamW learning rate of everything but the camera backbones.
        lr_backbone: learning rate of the ResNet18 backbones; 0 freezes them.
        weight_decay: AdamW weight decay.
        batch_size: episodes per training batch (one random start step each).
        lr_schedule: ``"constant"`` (ACT) or ``"cosine"`` (decay to 0 over the run).
        warmup_steps: linear learning-rate warm-up steps.
        grad_clip_norm: clip the gradient's global L2 norm to this; ``None`` does not clip (ACT).
        cameras: camera names read from ``obs["pixels"]``; empty = the state-input variant.
        image_size: camera image (height, width) in pixels; only used with cameras.
        use_scene: add the ``scene`` vector (object/goal positions [m]) as a token. ``None``
            means "yes without cameras, no with cameras" (the paper's pixel policy sees no
            privileged state).
        shared_backbone: one backbone for all cameras instead of one per camera.
        pretrained_backbone: start the backbones from torchvision's ImageNet weights (ResNet18
            backbones only).
        backbone: camera backbone, a key of :data:`BACKBONES` (default: ACT's ResNet18 trunk).
        image_tokens: ``"grid"``, ``"keypoints"`` or ``"camera"`` (see :data:`IMAGE_TOKENS`).
        n_keypoints: spatial-softmax keypoints per camera (``"keypoints"``, ``"camera"``).
        random_shift: training-only augmentation: shift each training image by up to this many
            pixels (edge-padded random crop, DrQ); 0 = off. Never applied at inference.
        aux_scene_weight: weight of an auxiliary L1 loss that predicts the normalised scene
            vector (object and goal positions, stored in every episode) from the pooled image
            tokens; 0 = off. Training-time supervision only (sim-only information, which the
            paper did not use): the scene is never an input, and the policy runs from cameras
            and joints alone. Needs cameras.
        pretrain_steps: in-domain self-supervised pretraining of the camera encoder before
            training (:mod:`oneact_gym.policies.pretrain`): this many steps of a deep spatial
            autoencoder, whose keypoints must reconstruct a downsampled grey copy of each
            training image; the dataset's own images only, no labels. 0 = off. Needs cameras and
            keypoint tokens (``image_tokens`` ``"keypoints"`` or ``"camera"``).
        freeze_encoder: keep the camera encoder (the backbones and the spatial-softmax heads)
            fixed in training: its weights come from pretraining, ImageNet
            (``pretrained_backbone``) or another policy
            (:meth:`~oneact_gym.policies.ActionChunkPolicy.load_encoder`), and the rest of the
            network trains on its output. With keypoint tokens the keypoints of every frame are
            computed once, before the first step (:mod:`oneact_gym.policies.feature_cache`),
            and training reads them instead of the images. Needs cameras.
        freeze_encoder_at: a two-stage schedule in one run: the camera encoder trains end to
            end with the rest until this step, then it is frozen (as ``freeze_encoder`` does)
            and the rest trains on for the remaining steps, on the cached keypoints with
            keypoint tokens. 0 = off. Needs cameras. Moot with ``freeze_encoder`` (frozen from
            the first step: :attr:`two_stage_at` is then 0). A run under ``torchrun`` whose
            steps cross it is refused (DDP reduces the same parameters at every step).
        feature_cache_shifts: versions of each frame's keypoints in that cache: the unshifted
            image and ``feature_cache_shifts - 1`` randomly shifted copies (``random_shift``
            px), one drawn per training sample, so the frozen encoder keeps the shift
            augmentation. 0 turns the cache off (the frozen encoder then runs on every batch).
        rtc_max_prefix: training-time real-time chunking (#28): the decoder also reads the first
            ``d`` actions of the chunk (the actions already committed while the chunk is being
            computed), ``d`` drawn uniformly from ``0 .. rtc_max_prefix`` per training sample
            (the L1 loss on the whole chunk); 0 = off (plain ACT). At inference
            :meth:`~oneact_gym.policies.ActionChunkPolicy.predict_chunk` takes the committed
            actions as ``prefix`` (the ``rtc`` execution mode passes them).
        rtc_prefix_dropout: probability [0, 1] that a training sample gets no prefix (``d =
            0``) whatever its draw, so the chunk's first actions are also learnt from the
            observation alone (``rtc_max_prefix > 0`` only).
        rtc_prefix_noise: standard deviation of Gaussian noise added to the committed prefix in
            training, in normalised action units (the processor's action statistics; 0 = off):
            at inference the prefix is the policy's own older plan, not the demo's actions.
        rtc_mask_prefix_loss: leave the committed positions out of the L1 loss (Black et al.'s
            choice: they are given, not predicted); ``False``: the loss is on every position.
    """

    chunk_size: int = 25
    hidden_dim: int = 512
    n_heads: int = 8
    dim_feedforward: int = 3200
    n_encoder_layers: int = 4
    n_decoder_layers: int = 1
    n_vae_encoder_layers: int = 4
    latent_dim: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    lr: float = 1e-5
    lr_backbone: float = 1e-5
    weight_decay: float = 1e-4
    batch_size: int = 8
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    grad_clip_norm: float | None = None
    cameras: tuple[str, ...] = ()
    image_size: tuple[int, int] = (96, 96)
    use_scene: bool | None = None
    shared_backbone: bool = False
    pretrained_backbone: bool = True
    backbone: str = "resnet18"
    image_tokens: str = "grid"
    n_keypoints: int = 32
    random_shift: int = 0
    aux_scene_weight: float = 0.0
    pretrain_steps: int = 0
    freeze_encoder: bool = False
    freeze_encoder_at: int = 0
    feature_cache_shifts: int = 8
    rtc_max_prefix: int = 0
    rtc_prefix_dropout: float = 0.0
    rtc_prefix_noise: float = 0.0
    rtc_mask_prefix_loss: bool = False

    def _check_rtc_training(self) -> None:
        """The training options of the committed prefix (``rtc_*``)."""
        _check_real("rtc_prefix_dropout", self.rtc_prefix_dropout)
        _check_real("rtc_prefix_noise", self.rtc_prefix_noise)
        if not 0.0 <= self.rtc_prefix_dropout <= 1.0:
            raise ValueError(f"rtc_prefix_dropout must be in [0, 1], got {self.rtc_prefix_dropout}")
        if not (math.isfinite(self.rtc_prefix_noise) and self.rtc_prefix_noise >= 0):
            raise ValueError(
                f"rtc_prefix_noise must be finite and >= 0, got {self.rtc_prefix_noise}"
            )
        if not isinstance(self.rtc_mask_prefix_loss, bool):
            raise ValueError(
                f"rtc_mask_prefix_loss must be true or false, got {self.rtc_mask_prefix_loss!r}"
            )
        used = self.rtc_prefix_dropout > 0 or self.rtc_prefix_noise > 0 or self.rtc_mask_prefix_loss
        if used and self.rtc_max_prefix == 0:
            raise ValueError(
                "rtc_prefix_dropout / rtc_prefix_noise / rtc_mask_prefix_loss train the committed "
                "prefix input: they need rtc_max_prefix > 0"
            )

    def __post_init__(self) -> None:
        # normalise container types first so JSON round trips compare equal
        cams = self.cameras
        if isinstance(cams, str):
            raise ValueError(
                f"cameras must be a sequence of names, got the string {cams!r}: "
                f"write cameras=({cams!r},)"
            )
        object.__setattr__(self, "cameras", tuple(str(c) for c in cams))
        size = self.image_size
        if isinstance(size, int):
            size = (size, size)
        if len(tuple(size)) != 2:
            raise ValueError(f"image_size must be an int or (height, width), got {size!r}")
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        if self.use_scene is None:
            object.__setattr__(self, "use_scene", not self.cameras)
        if self.grad_clip_norm is not None:
            _check_real("grad_clip_norm", self.grad_clip_norm)
            object.__setattr__(self, "grad_clip_norm", float(self.grad_clip_norm))
        self._validate()

    def _validate(self) -> None:
        for name in ("dropout", "kl_weight", "lr", "lr_backbone", "weight_decay"):
            _check_real(name, getattr(self, name))
        for name in ("use_scene", "shared_backbone", "pretrained_backbone", "freeze_encoder"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")

        def positive_int(name: str) -> None:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
            if value > MAX_SIZES[name]:
                raise ValueError(
                    f"{name}={value} is larger than the {MAX_SIZES[name]} this oneact-gym "
                    f"builds (the network would not fit in memory): use at most {MAX_SIZES[name]}"
                )

        for name in (
            "chunk_size",
            "hidden_dim",
            "n_heads",
            "dim_feedforward",
            "n_encoder_layers",
            "n_decoder_layers",
            "n_vae_encoder_layers",
            "latent_dim",
            "batch_size",
            "n_keypoints",
        ):
            positive_int(name)
        if self.hidden_dim % self.n_heads:
            divisors = [h for h in (1, 2, 4, 8, 16) if self.hidden_dim % h == 0]
            raise ValueError(
                f"hidden_dim={self.hidden_dim} is not divisible by n_heads={self.n_heads}: "
                f"pick n_heads from {divisors} or a hidden_dim that is a multiple of "
                f"{self.n_heads}"
            )
        if self.cameras and self.hidden_dim % 4:
            raise ValueError(
                f"hidden_dim={self.hidden_dim} must be a multiple of 4 with cameras (the 2D sine "
                f"position embedding splits it into sin/cos halves per image axis): use "
                f"{4 * math.ceil(self.hidden_dim / 4)}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not (math.isfinite(self.kl_weight) and self.kl_weight >= 0):
            raise ValueError(f"kl_weight must be finite and >= 0, got {self.kl_weight}")
        _check_real("aux_scene_weight", self.aux_scene_weight)
        if not (math.isfinite(self.aux_scene_weight) and self.aux_scene_weight >= 0):
            raise ValueError(
                f"aux_scene_weight must be finite and >= 0, got {self.aux_scene_weight}"
            )
        p = self.rtc_max_prefix
        if isinstance(p, bool) or not isinstance(p, int) or not 0 <= p < self.chunk_size:
            raise ValueError(
                f"rtc_max_prefix must be an integer in [0, chunk_size={self.chunk_size}), got {p!r}"
            )
        self._check_rtc_training()
        if self.aux_scene_weight > 0 and not self.cameras:
            raise ValueError(
                "aux_scene_weight > 0 predicts the scene from the camera images: it needs "
                "cameras (a state policy reads the scene itself)"
            )
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not (math.isfinite(self.lr_backbone) and self.lr_backbone >= 0):
            raise ValueError(
                f"lr_backbone must be >= 0 (0 freezes the backbone), got {self.lr_backbone}"
            )
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.lr_schedule not in _SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {_SCHEDULES}, got {self.lr_schedule!r}")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be an integer >= 0, got {self.warmup_steps!r}")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ValueError(
                f"grad_clip_norm must be > 0 or None (no clipping), got {self.grad_clip_norm}"
            )
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras has duplicates: {self.cameras}")
        self._validate_vision()

    def _validate_vision(self) -> None:
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {sorted(BACKBONES)}, got {self.backbone!r}")
        if self.image_tokens not in IMAGE_TOKENS:
            raise ValueError(
                f"image_tokens must be one of {list(IMAGE_TOKENS)}, got {self.image_tokens!r}"
            )
        if max(self.image_size) > MAX_SIZES["image_side"] or min(self.image_size) < 1:
            raise ValueError(
                f"image_size={self.image_size} must be 1..{MAX_SIZES['image_side']} pixels a side"
            )
        shift = self.random_shift
        if not isinstance(shift, int) or isinstance(shift, bool) or shift < 0:
            raise ValueError(f"random_shift must be an integer >= 0 [px], got {shift!r}")
        if self.backbone == "conv" and self.pretrained_backbone:
            raise ValueError(
                "backbone='conv' has no pretrained weights: set pretrained_backbone=false, or "
                "pick a resnet18 backbone"
            )
        steps = self.pretrain_steps
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
            raise ValueError(f"pretrain_steps must be an integer >= 0, got {steps!r}")
        if steps and not (self.cameras and self.image_tokens in ("keypoints", "camera")):
            raise ValueError(
                "pretrain_steps > 0 pretrains the spatial-softmax keypoints of the cameras: it "
                "needs cameras and image_tokens='keypoints' or 'camera' (the cpu-pixels preset)"
            )
        self._check_frozen_encoder()
        if self.cameras:
            h, w = self.image_size
            stride = BACKBONES[self.backbone][1]
            if h < 32 or w < 32 or h < stride or w < stride:
                raise ValueError(
                    f"image_size={self.image_size} is too small for backbone {self.backbone!r} "
                    f"(stride {stride}): use at least {max(32, stride)} x {max(32, stride)} pixels"
                )
            if 4 * shift > min(h, w):
                raise ValueError(
                    f"random_shift={shift} px is more than a quarter of the {h} x {w} image: "
                    f"use at most {min(h, w) // 4}"
                )

    def _check_frozen_encoder(self) -> None:
        """``freeze_encoder``, ``freeze_encoder_at`` and ``feature_cache_shifts``."""
        n = self.feature_cache_shifts
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= MAX_CACHE_SHIFTS:
            raise ValueError(
                f"feature_cache_shifts must be an integer in 0..{MAX_CACHE_SHIFTS} (0: no "
                f"cache), got {n!r}"
            )
        if self.freeze_encoder and not self.cameras:
            raise ValueError(
                "freeze_encoder keeps the camera encoder fixed: it needs cameras (a state "
                "policy has no encoder to freeze)"
            )
        at = self.freeze_encoder_at
        if not isinstance(at, int) or isinstance(at, bool) or at < 0:
            raise ValueError(f"freeze_encoder_at must be a step >= 0 (0: off), got {at!r}")
        if at and not self.cameras:
            raise ValueError(
                "freeze_encoder_at freezes the camera encoder mid-run: it needs cameras (a "
                "state policy has no encoder to freeze)"
            )

    @property
    def two_stage_at(self) -> int:
        """The step at which training freezes the encoder mid-run (``freeze_encoder_at``);
        0 where it does not: no such step, or ``freeze_encoder`` freezes it from the start."""
        return 0 if self.freeze_encoder else self.freeze_encoder_at

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        d = dataclasses.asdict(self)
        d["cameras"] = list(self.cameras)
        d["image_size"] = list(self.image_size)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ACTConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown ACTConfig fields {unknown}; known: {sorted(names)}")
        d = dict(d)
        if "cameras" in d:
            d["cameras"] = tuple(d["cameras"])
        if "image_size" in d and not isinstance(d["image_size"], int):
            d["image_size"] = tuple(d["image_size"])
        return cls(**d)

    def replace(self, **changes: Any) -> ACTConfig:
        """A copy with some fields changed (validated again)."""
        if "cameras" in changes and "use_scene" not in changes:
            # keep the "auto" meaning of use_scene when cameras change
            changes["use_scene"] = None
        return dataclasses.replace(self, **changes)


#: Named presets, as ACTConfig keyword arguments.
PRESETS: dict[str, dict[str, Any]] = {
    # the published code's settings (chunk 25 as in the paper, hidden 512, ff 3200, batch 8,
    # lr 1e-5, 4 encoder layers, one decoder layer as effectively used by ACT)
    "paper": dict(
        chunk_size=25,
        hidden_dim=512,
        n_heads=8,
        dim_feedforward=3200,
        n_encoder_layers=4,
        n_decoder_layers=1,
        n_vae_encoder_layers=4,
        latent_dim=32,
        dropout=0.1,
        kl_weight=10.0,
        lr=1e-5,
        lr_backbone=1e-5,
        weight_decay=1e-4,
        batch_size=8,
        lr_schedule="constant",
        pretrained_backbone=True,
    ),
    # small enough for a 2-core CPU; see docs/act.md for the runs that chose it. dropout 0:
    # drawing the dropout masks costs ~40 % of a CPU step, and on 100 augmented push demos the
    # model without it learned faster (val/l1 0.108 vs 0.140 at 3000 steps, both 100 % success).
    # Batch 128 at lr 3e-4 for 750 steps (#29, docs/results.md "The first run in three
    # minutes"): the success of 2000 steps at batch 64 and lr 1e-4 in half the samples
    "cpu": dict(
        chunk_size=25,
        hidden_dim=128,
        n_heads=4,
        dim_feedforward=512,
        n_encoder_layers=2,
        n_decoder_layers=1,
        n_vae_encoder_layers=2,
        latent_dim=32,
        dropout=0.0,
        kl_weight=10.0,
        lr=3e-4,
        lr_backbone=1e-5,
        weight_decay=1e-4,
        batch_size=128,
        lr_schedule="constant",
        pretrained_backbone=False,
    ),
}
# camera input on a CPU: the "cpu" transformer over one token per camera, made of 32
# spatial-softmax keypoints of ResNet18 cut after layer1 (random init) at 64 px, random shifts
# in training. Issue #24 (docs/results.md, "ResNet18 cut after layer1"): on 100 push demos it
# reached 86 / 92 % plain chunking on two training seeds at 3000 steps, where the 3-layer conv
# net (backbone="conv", the preset before) spread over 14-60 % at 3000 steps on four seeds and
# reached 92 / 58 % at 6000. Its step costs more (docs/act.md, "Camera input on a CPU").
PRESETS["cpu-pixels"] = dict(
    PRESETS["cpu"],
    batch_size=64,
    # 3e-4 for both: at 1000 steps val/l1 0.22 vs 0.32 with the cpu preset's 1e-4 (docs/results.md)
    lr=3e-4,
    lr_backbone=3e-4,
    backbone="resnet18-layer1",
    image_tokens="camera",
    n_keypoints=32,
    random_shift=4,
    # two stages in one run: end to end for 3000 steps, then the rest on the frozen encoder's
    # cached keypoints (a third of the step's cost); on 100 push demos 90 / 98 % plain
    # chunking against 94 / 98 % for 6000 steps end to end (paired: 0 / 2 scenes, p = 0.5;
    # docs/results.md, "Two stages")
    freeze_encoder_at=3000,
)

#: Training steps ``oneact-gym train`` uses when ``--steps`` is not given. ``paper``: the
#: published 2000 epochs of 100 episodes at batch 8 (one ACT epoch samples each episode once);
#: ``cpu``: 100 augmented push demos at 98-100 % plain-chunking success, every mode >= 96 %, on
#: both training seeds (#29; docs/results.md).
#: ``cpu-pixels``: 100 push demos reach 94 / 98 % plain chunking on two training seeds at 6000
#: steps end to end, 86 / 92 % at 3000, 90 / 98 % with the preset's two stages (3000 end to end,
#: 3000 on the frozen encoder's cached keypoints; #24, docs/results.md "Two stages").
PRESET_DEFAULT_STEPS: dict[str, int] = {"paper": 25000, "cpu": 750, "cpu-pixels": 6000}

#: camera image side [px] ``run`` and ``bench`` use with a preset when none is given (others: 96)
PRESET_IMAGE_SIZE: dict[str, int] = {"cpu-pixels": 64}


def default_preset(obs: str, cuda: bool | None = None) -> tuple[str, str]:
    """``(preset, why)``: the preset ``run`` and ``bench`` train when none is named.

    ``obs="state"``: ``"cpu"``. Camera input: ``"paper"`` where CUDA is available, else
    ``"cpu-pixels"`` (the paper's ResNet18 ACT trains at ~1 sample/s on a 2-core CPU).
    ``cuda=None`` asks ``torch.cuda.is_available()``.
    """
    if obs == "state":
        return "cpu", "state input"
    if cuda is None:
        import torch

        cuda = bool(torch.cuda.is_available())
    if cuda:
        return "paper", "camera input, CUDA is available"
    return "cpu-pixels", "camera input, no CUDA device: the paper preset needs a GPU"


def make_config(
    preset: str = "cpu",
    cameras: Sequence[str] = (),
    image_size: int | tuple[int, int] | None = None,
    **overrides: Any,
) -> ACTConfig:
    """An :class:`ACTConfig` from a named preset plus overrides.

    Args:
        preset: a key of :data:`PRESETS` (``"paper"``, ``"cpu"``, ``"cpu-pixels"``).
        cameras: camera names (empty: the state-input variant).
        image_size: image (height, width) in pixels, or one int for square images (``None``:
            the preset's :data:`PRESET_IMAGE_SIZE`, else 96).
        **overrides: any other :class:`ACTConfig` field.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: choose one of {sorted(PRESETS)}")
    kwargs: dict[str, Any] = dict(PRESETS[preset])
    kwargs.update(cameras=cameras if isinstance(cameras, str) else tuple(cameras))
    if image_size is None:
        image_size = PRESET_IMAGE_SIZE.get(preset, 96)
    kwargs.update(image_size=image_size)
    kwargs.update(overrides)
    names = {f.name for f in dataclasses.fields(ACTConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise ValueError(f"unknown ACTConfig fields {unknown}; known: {sorted(names)}")
    return ACTConfig(**kwargs)
