"""The ACT network: a CVAE whose decoder is a transformer over camera features and state tokens.

Shapes use ``B`` batch, ``H`` chunk size, ``d`` hidden size, ``A = 4`` action size.

Training (``actions`` given, ``model.train()``)::

    style encoder   [CLS, state, a_1..a_H] + 1D sine pos --> transformer --> CLS --> mu, logvar
    z = mu + exp(logvar / 2) * eps                                             (latent_dim)

Inference (no ``actions``): ``z = 0``. Then::

    observation encoder  [z-token, state, (scene), cam_1 features..., cam_k features...]
                         + learned pos (low-dim tokens) / 2D sine pos (feature maps), added to
                         queries and keys in every layer (DETR style)
    decoder              H learned queries cross-attend to the encoder memory --> (B, H, A)

Camera features come from ``config.backbone`` (ACT's ResNet18 trunk by default, a truncated one
or the shallow conv net of :mod:`oneact_gym.policies.vision`) and become tokens per
``config.image_tokens``: feature-map cells with a 2D sine position (``grid``, ACT's), or
spatial-softmax keypoints with learned positions (``keypoints``: one token each; ``camera``: one
token per camera).

Inputs are already normalised (state, scene, actions: dataset mean/std); images arrive as uint8
``(B, n_cams, h, w, 3)`` or float in [0, 1] and get the ImageNet normalisation here. Nothing in
this module knows about physical units; :class:`oneact_gym.policies.ActionChunkPolicy` does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oneact_gym.policies.config import BACKBONES, ACTConfig
from oneact_gym.policies.vision import SpatialSoftmax, random_shift, shallow_conv

__all__ = [
    "ACTModel",
    "PretrainedWeightsError",
    "check_pretrained_weights",
    "kl_divergence",
    "masked_l1",
    "sine_table_1d",
    "sine_embedding_2d",
]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def sine_table_1d(n_positions: int, dim: int) -> Tensor:
    """Fixed sinusoidal position table ``(n_positions, dim)`` (Vaswani et al.)."""
    pos = torch.arange(n_positions, dtype=torch.float64)[:, None]
    i = torch.arange(dim, dtype=torch.float64)[None, :]
    angle = pos / torch.pow(10000.0, 2 * torch.div(i, 2, rounding_mode="floor") / dim)
    table = torch.where(i.long() % 2 == 0, torch.sin(angle), torch.cos(angle))
    return table.float()


def sine_embedding_2d(height: int, width: int, dim: int, temperature: float = 10000.0) -> Tensor:
    """2D sine position embedding ``(height * width, dim)`` of a feature map, row-major.

    Half the channels encode the row, half the column; each half interleaves sin and cos of the
    coordinate normalised to (0, 2 pi] at geometrically spaced frequencies (DETR's scheme).
    """
    if dim % 4:
        raise ValueError(f"dim must be a multiple of 4, got {dim}")
    half = dim // 2
    eps = 1e-6
    y = torch.arange(1, height + 1, dtype=torch.float64) / (height + eps) * 2 * math.pi
    x = torch.arange(1, width + 1, dtype=torch.float64) / (width + eps) * 2 * math.pi
    k = torch.arange(half, dtype=torch.float64)
    freq = temperature ** (2 * torch.div(k, 2, rounding_mode="floor") / half)

    def encode(coord: Tensor) -> Tensor:  # (n,) -> (n, half)
        a = coord[:, None] / freq[None, :]
        return torch.stack((a[:, 0::2].sin(), a[:, 1::2].cos()), dim=2).flatten(1)

    ey = encode(y)[:, None, :].expand(height, width, half)
    ex = encode(x)[None, :, :].expand(height, width, half)
    return torch.cat((ey, ex), dim=2).reshape(height * width, dim).float()


def masked_l1(pred: Tensor, target: Tensor, is_pad: Tensor) -> Tensor:
    """Mean absolute error over the steps that are not padding.

    ``pred``, ``target``: (B, H, A); ``is_pad``: (B, H) bool. The mean runs over the valid
    entries only (ACT's code divides by all entries, which weighs short tails less; the valid-only
    mean keeps the loss scale independent of how much padding a batch has).
    """
    valid = (~is_pad).unsqueeze(-1).to(pred.dtype)
    n = valid.sum() * pred.shape[-1]
    return (torch.abs(pred - target) * valid).sum() / n.clamp_min(1.0)


def rtc_training_inputs(
    config: ACTConfig, target: Tensor, is_pad: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Training-time RTC's inputs for a batch of normalised target chunks ``(B, H, A)``.

    ``d`` committed actions per sample, drawn uniformly in ``0 .. rtc_max_prefix`` (``0`` with
    probability ``rtc_prefix_dropout``), taken from the target chunk with ``rtc_prefix_noise``
    added. Returns ``(prefix (B, P, A), prefix_len d (B,), loss padding (B, H))``: the padding
    holds the committed positions too with ``rtc_mask_prefix_loss``. The options draw random
    numbers only when set, so a model trained without them keeps its weights.
    """
    P, B = config.rtc_max_prefix, target.shape[0]
    d = torch.randint(0, P + 1, (B,), device=target.device)
    if config.rtc_prefix_dropout > 0:
        drop = torch.rand(B, device=target.device) < config.rtc_prefix_dropout
        d = torch.where(drop, torch.zeros_like(d), d)
    prefix = target[:, :P]
    if config.rtc_prefix_noise > 0:
        prefix = prefix + config.rtc_prefix_noise * torch.randn_like(prefix)
    loss_pad = is_pad
    if config.rtc_mask_prefix_loss:
        pos = torch.arange(target.shape[1], device=target.device)
        loss_pad = is_pad | (pos[None, :] < d[:, None])
    return prefix, d, loss_pad


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, 1)), summed over latent dims, averaged over the batch."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=1).mean()


class _EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer; ``pos`` is added to queries and keys only."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.ff1 = nn.Linear(d, ff)
        self.ff2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)
        self.drop1 = nn.Dropout(dropout)
        self.drop2 = nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        qk = x + pos
        y = self.attn(qk, qk, x, key_padding_mask=key_padding_mask, need_weights=False)[0]
        x = self.norm1(x + self.drop1(y))
        y = self.ff2(self.drop(F.relu(self.ff1(x))))
        return self.norm2(x + self.drop2(y))


class _DecoderLayer(nn.Module):
    """Post-norm transformer decoder layer (self-attention, cross-attention, MLP)."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.ff1 = nn.Linear(d, ff)
        self.ff2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)
        self.drop1 = nn.Dropout(dropout)
        self.drop2 = nn.Dropout(dropout)
        self.drop3 = nn.Dropout(dropout)

    def forward(self, tgt: Tensor, query_pos: Tensor, memory: Tensor, mem_pos: Tensor) -> Tensor:
        qk = tgt + query_pos
        y = self.self_attn(qk, qk, tgt, need_weights=False)[0]
        tgt = self.norm1(tgt + self.drop1(y))
        y = self.cross_attn(tgt + query_pos, memory + mem_pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.drop2(y))
        y = self.ff2(self.drop(F.relu(self.ff1(tgt))))
        return self.norm3(tgt + self.drop3(y))


class _Encoder(nn.Module):
    def __init__(self, n_layers: int, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(_EncoderLayer(d, heads, ff, dropout) for _ in range(n_layers))

    def forward(self, x: Tensor, pos: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        for layer in self.layers:
            x = layer(x, pos, key_padding_mask)
        return x


class _Decoder(nn.Module):
    def __init__(self, n_layers: int, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(_DecoderLayer(d, heads, ff, dropout) for _ in range(n_layers))
        self.norm = nn.LayerNorm(d)

    def forward(self, tgt: Tensor, query_pos: Tensor, memory: Tensor, mem_pos: Tensor) -> Tensor:
        for layer in self.layers:
            tgt = layer(tgt, query_pos, memory, mem_pos)
        return self.norm(tgt)


class PretrainedWeightsError(RuntimeError):
    """torchvision's ImageNet ResNet18 weights could not be loaded (no network, no cache)."""


def _weights_error(exc: BaseException) -> PretrainedWeightsError:
    return PretrainedWeightsError(
        "could not load torchvision's ImageNet ResNet18 weights "
        f"({type(exc).__name__}: {exc}). Without network access, copy "
        "'resnet18-f37072fd.pth' into $TORCH_HOME/hub/checkpoints "
        "(default ~/.cache/torch/hub/checkpoints), or build the policy with "
        "pretrained_backbone=False (random initialisation; CLI: --set "
        "pretrained_backbone=false)"
    )


def check_pretrained_weights() -> None:
    """Load (downloading once into torch's cache) the ImageNet ResNet18 weights, or raise
    :class:`PretrainedWeightsError` with the fix -- so a camera run can fail before it spends
    minutes on augmentation rather than after."""
    import torchvision

    try:
        torchvision.models.ResNet18_Weights.IMAGENET1K_V1.get_state_dict(progress=False)
    except Exception as exc:  # download failures come as URLError/OSError/RuntimeError
        raise _weights_error(exc) from exc


def _resnet18_trunk(pretrained: bool, n_layers: int = 4) -> nn.Module:
    """ResNet18 without its pooling and classifier, batch norm frozen, cut after residual stage
    ``n_layers`` (1-4; 4: output stride 32, 512 channels)."""
    import torchvision
    from torchvision.ops.misc import FrozenBatchNorm2d

    weights = None
    if pretrained:
        weights = torchvision.models.ResNet18_Weights.IMAGENET1K_V1
    try:
        net = torchvision.models.resnet18(weights=weights, norm_layer=FrozenBatchNorm2d)
    except Exception as exc:  # download failures come as URLError/OSError/RuntimeError
        raise _weights_error(exc) from exc
    stages = (net.layer1, net.layer2, net.layer3, net.layer4)[:n_layers]
    return nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, *stages)


def _backbone(config: ACTConfig) -> nn.Module:
    """One camera backbone as ``config.backbone`` names it (see ``config.BACKBONES``)."""
    if config.backbone == "conv":
        return shallow_conv()
    n_layers = 4 if config.backbone == "resnet18" else int(config.backbone[-1])
    return _resnet18_trunk(config.pretrained_backbone, n_layers)


class ACTModel(nn.Module):
    """The ACT network (see the module docstring for the data flow).

    Args:
        config: sizes and inputs.
        state_dim: size of the proprioceptive state (4: EE xyz [m] + finger width [m]).
        scene_dim: size of the scene vector (used only if ``config.use_scene``).
        action_dim: size of one action (4: EE target xyz [m] + gripper width [m]).
    """

    def __init__(
        self, config: ACTConfig, state_dim: int = 4, scene_dim: int = 0, action_dim: int = 4
    ) -> None:
        super().__init__()
        if config.use_scene and scene_dim < 1:
            raise ValueError(
                "config.use_scene is set but scene_dim is 0: train on a dataset with a scene "
                "vector, or set use_scene=False"
            )
        self.config = config
        self.state_dim = state_dim
        self.scene_dim = scene_dim if config.use_scene else 0
        self.action_dim = action_dim
        d, c = config.hidden_dim, config
        H = config.chunk_size

        # --- CVAE style encoder (training only)
        self.vae_cls = nn.Parameter(torch.zeros(1, 1, d))
        self.vae_state_proj = nn.Linear(state_dim, d)
        self.vae_action_proj = nn.Linear(action_dim, d)
        self.vae_encoder = _Encoder(
            c.n_vae_encoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout
        )
        self.vae_latent_proj = nn.Linear(d, 2 * c.latent_dim)
        self.register_buffer("vae_pos", sine_table_1d(2 + H, d)[None], persistent=False)

        # --- observation encoder
        self.latent_out_proj = nn.Linear(c.latent_dim, d)
        self.state_proj = nn.Linear(state_dim, d)
        self.scene_proj = nn.Linear(self.scene_dim, d) if self.scene_dim else None
        self.n_low_tokens = 2 + (1 if self.scene_dim else 0)  # latent, state, (scene)
        self.low_pos = nn.Parameter(torch.zeros(1, self.n_low_tokens, d))
        self.cameras = tuple(config.cameras)
        self.keypoints: nn.ModuleList | None = None
        if self.cameras:
            n_backbones = 1 if config.shared_backbone else len(self.cameras)
            self.backbones = nn.ModuleList(_backbone(config) for _ in range(n_backbones))
            self.backbones.to(memory_format=torch.channels_last)
            channels, stride = BACKBONES[config.backbone]
            if config.image_tokens in ("keypoints", "camera"):
                self._build_keypoints(n_backbones, channels, d)
            else:
                self.input_proj = nn.Conv2d(channels, d, kernel_size=1)
                fh, fw = (math.ceil(s / stride) for s in config.image_size)
                # every camera's feature map gets the same 2D sine embedding, as in ACT
                pos = sine_embedding_2d(fh, fw, d).repeat(len(self.cameras), 1)
                self.register_buffer("image_pos", pos[None], persistent=False)
            self.register_buffer(
                "img_mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False
            )
            self.register_buffer(
                "img_std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False
            )
        else:
            self.backbones = nn.ModuleList()
            self.input_proj = None
        self.encoder = _Encoder(c.n_encoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout)

        # --- action decoder
        self.query_embed = nn.Parameter(torch.zeros(1, H, d))
        self.decoder = _Decoder(c.n_decoder_layers, d, c.n_heads, c.dim_feedforward, c.dropout)
        self.action_head = nn.Linear(d, action_dim)
        self._reset_parameters()
        # --- committed-prefix input (training-time RTC), built last for the same reason
        self.prefix_proj = nn.Linear(action_dim, d) if config.rtc_max_prefix > 0 else None
        # --- auxiliary scene head (training only; built after the initialisation above, so it
        # draws its initial weights last and a model without it starts exactly as before)
        self.aux_scene_dim = scene_dim if (config.aux_scene_weight > 0 and self.cameras) else 0
        self.aux_scene_head = nn.Linear(d, self.aux_scene_dim) if self.aux_scene_dim else None

    def _build_keypoints(self, n_backbones: int, channels: int, d: int) -> None:
        """Spatial-softmax heads (one per backbone), the keypoints -> token projection and one
        learned position per token: per (camera, keypoint) with ``image_tokens="keypoints"``,
        per camera with ``"camera"`` (the camera's K (x, y) pairs -> one token)."""
        k = self.config.n_keypoints
        self.keypoints = nn.ModuleList(SpatialSoftmax(channels, k) for _ in range(n_backbones))
        per_camera = self.config.image_tokens == "camera"
        self.input_proj = nn.Linear(2 * k if per_camera else 2, d)
        n_tokens = len(self.cameras) * (1 if per_camera else k)
        self.image_pos = nn.Parameter(torch.zeros(1, n_tokens, d))
        nn.init.normal_(self.image_pos, std=0.02)

    def _reset_parameters(self) -> None:
        # xavier on the transformer's matrices (DETR's habit), small normal for embeddings
        for module in (self.vae_encoder, self.encoder, self.decoder):
            for p in module.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)
        for p in (self.vae_cls, self.low_pos, self.query_embed):
            nn.init.normal_(p, std=0.02)

    # ------------------------------------------------------------------ parts
    def backbone_parameters(self) -> list[nn.Parameter]:
        """Parameters of the camera backbones (they get ``lr_backbone``)."""
        return [p for p in self.backbones.parameters()]

    def encoder_modules(self) -> list[nn.Module]:
        """The camera encoder: the backbones and (keypoint tokens) the spatial-softmax heads;
        the projection of their output into tokens belongs to the transformer's side."""
        return [self.backbones] + ([self.keypoints] if self.keypoints is not None else [])

    def freeze_encoder(self) -> None:
        """Keep the camera encoder fixed from now on: no gradients, and in eval mode whatever
        :meth:`train` is asked (a ResNet's batch norms keep their running statistics)."""
        for module in self.encoder_modules():
            module.requires_grad_(False)
            module.eval()
        self._encoder_frozen = True

    @property
    def encoder_frozen(self) -> bool:
        """Whether :meth:`freeze_encoder` was called."""
        return getattr(self, "_encoder_frozen", False)

    def train(self, mode: bool = True) -> ACTModel:
        """``nn.Module.train``; a frozen encoder (:meth:`freeze_encoder`) stays in eval mode."""
        super().train(mode)
        if getattr(self, "_encoder_frozen", False):
            for module in self.encoder_modules():
                module.eval()
        return self

    def encode_style(
        self, state: Tensor, actions: Tensor, is_pad: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """CVAE posterior ``(mu, logvar)``, each (B, latent_dim), from state and action chunk."""
        B = state.shape[0]
        tokens = torch.cat(
            (
                self.vae_cls.expand(B, -1, -1),
                self.vae_state_proj(state)[:, None],
                self.vae_action_proj(actions),
            ),
            dim=1,
        )
        mask = None
        if is_pad is not None:
            head = torch.zeros(B, 2, dtype=torch.bool, device=is_pad.device)
            mask = torch.cat((head, is_pad), dim=1)
        out = self.vae_encoder(tokens, self.vae_pos[:, : tokens.shape[1]], mask)
        stats = self.vae_latent_proj(out[:, 0])
        mu, logvar = stats.chunk(2, dim=1)
        return mu, logvar

    def _prep_image(self, img: Tensor, augment: bool | None = None) -> Tensor:
        """(B, h, w, 3) uint8 or (B, 3, h, w) float in [0, 1] -> ImageNet-normalised float in
        channels-last memory (oneDNN's preferred layout: ~15 % faster convolutions on CPU).
        ``augment``: apply ``config.random_shift`` (``None``: in training mode only)."""
        raw = img.dtype == torch.uint8
        x = img.permute(0, 3, 1, 2) if raw else img  # uint8: NCHW view of NHWC memory
        augment = self.training if augment is None else augment
        if augment and self.config.random_shift:
            # before the conversion: the shift only copies pixels, so shifting the uint8 bytes
            # gives the same floats as shifting the normalised images, for a quarter of the bytes
            x = random_shift(x, self.config.random_shift)
        x = x.float().div(255.0) if raw else x.float()
        x = (x - self.img_mean) / self.img_std
        return x.contiguous(memory_format=torch.channels_last)

    def _features(self, index: int, x: Tensor) -> Tensor:
        """Backbone ``index`` on prepared images (N, 3, h, w) -> tokens (N, n, d)."""
        f = self.backbones[index](x)
        if self.keypoints is not None:
            return self._point_tokens(self.keypoints[index](f))
        return self.input_proj(f).flatten(2).transpose(1, 2)  # (N, fh * fw, d)

    def _point_tokens(self, points: Tensor) -> Tensor:
        """One camera's keypoints (N, K, 2) -> its tokens (N, 1, d) or (N, K, d)."""
        if self.config.image_tokens == "camera":
            return self.input_proj(points.flatten(1))[:, None]  # (N, 1, d)
        return self.input_proj(points)  # (N, K, d)

    def keypoints_of(self, cam: int, x: Tensor) -> Tensor:
        """Camera ``cam``'s backbone (the shared one, if shared) and spatial-softmax head on
        prepared images (N, 3, h, w) (:meth:`_prep_image`) -> keypoints (N, K, 2)."""
        if self.keypoints is None:
            raise ValueError("keypoints need image_tokens 'keypoints' or 'camera'")
        b = 0 if len(self.backbones) == 1 else cam
        return self.keypoints[b](self.backbones[b](x))

    def camera_points(self, images: Tensor, augment: bool = False) -> Tensor:
        """The encoder alone: (B, n_cams, h, w, 3) uint8 images -> their spatial-softmax
        keypoints (B, n_cams, K, 2), (x, y) in [-1, 1]; ``augment``: shift the images first
        (``config.random_shift``, torch's global generator). Keypoint tokens only."""
        return torch.stack([self.keypoints_of(i, self._prep_image(images[:, i], augment=augment))
                            for i in range(images.shape[1])], dim=1)  # fmt: skip

    def _image_tokens(self, images: Tensor) -> Tensor:
        """(B, n_cams, h, w, 3) uint8 or (B, n_cams, 3, h, w) float in [0, 1] -> (B, n, d)."""
        B, n_cams = images.shape[:2]
        if n_cams != len(self.cameras):
            raise ValueError(f"expected {len(self.cameras)} camera images, got {n_cams}")
        if len(self.backbones) == 1:
            # one trunk: all cameras in one batch, camera-major
            x = torch.cat([self._prep_image(images[:, i]) for i in range(n_cams)], dim=0)
            f = self._features(0, x)  # (n_cams * B, n, d)
            f = f.reshape(n_cams, B, f.shape[1], f.shape[2]).transpose(0, 1)
            return f.reshape(B, n_cams * f.shape[2], f.shape[3])
        feats = [self._features(i, self._prep_image(images[:, i])) for i in range(n_cams)]
        return torch.cat(feats, dim=1)

    def _decoder_input(
        self, query_pos: Tensor, prefix: Tensor | None, prefix_len: Tensor | None
    ) -> Tensor:
        """The decoder's input tokens: zeros (ACT), plus the projected committed actions at the
        first ``prefix_len`` positions of a model with the prefix input."""
        tgt = torch.zeros_like(query_pos)
        if prefix is None or prefix_len is None:
            return tgt
        if self.prefix_proj is None:
            raise ValueError(
                "this policy was trained without the committed-prefix input "
                "(rtc_max_prefix=0): train one with --set rtc_max_prefix=N"
            )
        B, H, _ = query_pos.shape
        P = prefix.shape[1]
        if P > H:
            raise ValueError(f"prefix has {P} actions, more than the chunk's {H}")
        pos = torch.arange(P, device=prefix.device)
        keep = (pos[None, :] < prefix_len.to(prefix.device)[:, None]).to(query_pos.dtype)
        tgt[:, :P] = self.prefix_proj(prefix) * keep[:, :, None]
        return tgt

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        state: Tensor,
        scene: Tensor | None = None,
        images: Tensor | None = None,
        actions: Tensor | None = None,
        is_pad: Tensor | None = None,
        z: Tensor | None = None,
        return_aux: bool = False,
        prefix: Tensor | None = None,
        prefix_len: Tensor | None = None,
        image_points: Tensor | None = None,
    ) -> tuple[Tensor, ...]:
        """Predict a normalised action chunk.

        Args:
            state: (B, state_dim) normalised state.
            scene: (B, scene_dim) normalised scene vector (needed iff ``config.use_scene``).
            images: camera images, (B, n_cams, h, w, 3) uint8 or (B, n_cams, 3, h, w) float.
            actions: (B, H, action_dim) normalised target chunk; given in training, it feeds the
                CVAE encoder and z is sampled from the posterior. Without it z = 0.
            is_pad: (B, H) bool, True where ``actions`` is padding past the episode's end.
            z: (B, latent_dim) latent to decode from when no actions are given (a sample of the
                CVAE prior, for policies that sample chunks); ``None``: z = 0.
            return_aux: also return the auxiliary scene prediction (B, scene_dim), normalised
                (``None`` for a model without the head): training only.
            prefix: (B, P, action_dim) normalised committed actions, entry ``j`` for chunk
                position ``j`` (``config.rtc_max_prefix > 0`` only); with ``prefix_len`` (B,)
                ints, the first ``prefix_len[b]`` are read: the decoder query of each such
                position gets the projected action added. ``None``: plain ACT.
            image_points: (B, n_cams, K, 2) keypoints of the images (:meth:`camera_points`),
                read instead of ``images``: a frozen encoder's feature cache in training.

        Returns:
            ``(chunk, mu, logvar)``: chunk (B, H, action_dim); mu/logvar (B, latent_dim) or
            ``None`` when no actions were given; ``(chunk, mu, logvar, scene)`` with
            ``return_aux``.
        """
        B = state.shape[0]
        mu = logvar = None
        if actions is not None:
            mu, logvar = self.encode_style(state, actions, is_pad)
            if self.training:
                z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
            else:
                z = mu
        elif z is None:
            z = state.new_zeros(B, self.config.latent_dim)

        tokens = [self.latent_out_proj(z)[:, None], self.state_proj(state)[:, None]]
        if self.scene_proj is not None:
            if scene is None:
                raise ValueError("this model reads the scene vector: pass scene=")
            tokens.append(self.scene_proj(scene)[:, None])
        pos = [self.low_pos.expand(B, -1, -1)]
        aux = None
        if self.cameras:
            if image_points is not None:  # a frozen encoder's cached keypoints
                image_tokens = torch.cat(
                    [self._point_tokens(image_points[:, i]) for i in range(len(self.cameras))], 1
                )
            elif images is None:
                raise ValueError(f"this model reads cameras {self.cameras}: pass images=")
            else:
                image_tokens = self._image_tokens(images)
            tokens.append(image_tokens)
            pos.append(self.image_pos.expand(B, -1, -1))
            if return_aux and self.aux_scene_head is not None:
                aux = self.aux_scene_head(image_tokens.mean(dim=1))
        src = torch.cat(tokens, dim=1)
        src_pos = torch.cat(pos, dim=1)
        if src.shape[1] != src_pos.shape[1]:
            raise ValueError(
                f"images give {src.shape[1] - self.n_low_tokens} feature tokens but the model was "
                f"built for {self.config.image_size} images: resize the images to that size"
            )
        memory = self.encoder(src, src_pos)
        query_pos = self.query_embed.expand(B, -1, -1)
        out = self.decoder(self._decoder_input(query_pos, prefix, prefix_len), query_pos, memory,
                           src_pos)  # fmt: skip
        if return_aux:
            return self.action_head(out), mu, logvar, aux
        return self.action_head(out), mu, logvar
