"""The ACT network: shapes, CVAE/inference paths, pixel forward/backward, embeddings."""

from __future__ import annotations

import pytest
import torch
from act_helpers import TINY, _one_torch_thread  # noqa: F401

from oneact_gym.policies import ACTModel, make_config
from oneact_gym.policies.act import kl_divergence, masked_l1, sine_embedding_2d, sine_table_1d


def test_state_model_shapes_and_z_zero_at_inference():
    torch.manual_seed(0)
    model = ACTModel(make_config("cpu", **TINY), state_dim=4, scene_dim=6)
    state, scene = torch.randn(3, 4), torch.randn(3, 6)
    actions, is_pad = torch.randn(3, 8, 4), torch.zeros(3, 8, dtype=torch.bool)
    model.train()
    chunk, mu, logvar = model(state, scene, actions=actions, is_pad=is_pad)
    assert chunk.shape == (3, 8, 4) and mu.shape == (3, 8) and logvar.shape == (3, 8)
    model.eval()
    a, mu0, _ = model(state, scene)
    b, _, _ = model(state, scene)
    assert mu0 is None and torch.equal(a, b)  # z = 0: deterministic
    # the style encoder is unused at inference: its weights do not change the output
    with torch.no_grad():
        model.vae_latent_proj.weight.add_(1.0)
    assert torch.equal(model(state, scene)[0], a)


def test_scene_token_only_when_configured():
    m = ACTModel(make_config("cpu", **TINY, use_scene=False), state_dim=4, scene_dim=6)
    assert m.scene_proj is None and m.n_low_tokens == 2
    with pytest.raises(ValueError, match="use_scene"):
        ACTModel(make_config("cpu", **TINY), state_dim=4, scene_dim=0)


@pytest.mark.parametrize("shared", [False, True])
def test_pixel_forward_backward_small_images(shared):
    torch.manual_seed(0)
    cfg = make_config(
        "cpu", **TINY, cameras=("wrist", "iso"), image_size=32, shared_backbone=shared
    )
    model = ACTModel(cfg, state_dim=4, scene_dim=6)
    assert len(model.backbones) == (1 if shared else 2)
    images = torch.randint(0, 256, (2, 2, 32, 32, 3), dtype=torch.uint8)
    actions = torch.randn(2, 8, 4)
    is_pad = torch.zeros(2, 8, dtype=torch.bool)
    is_pad[1, 5:] = True
    model.train()
    chunk, mu, logvar = model(torch.randn(2, 4), images=images, actions=actions, is_pad=is_pad)
    loss = masked_l1(chunk, actions, is_pad) + 10 * kl_divergence(mu, logvar)
    loss.backward()
    conv1 = model.backbones[0][0].weight
    assert conv1.grad is not None and conv1.grad.abs().sum() > 0
    # frozen batch norm: statistics are buffers, not parameters
    names = [n for n, _ in model.backbones.named_parameters()]
    assert not any("bn" in n or "running" in n for n in names)
    model.eval()
    out, _, _ = model(torch.randn(2, 4), images=images)
    assert out.shape == (2, 8, 4) and torch.isfinite(out).all()


def test_pixel_model_rejects_wrong_image_size():
    cfg = make_config("cpu", **TINY, cameras=("wrist",), image_size=64)
    model = ACTModel(cfg, state_dim=4).eval()
    with pytest.raises(ValueError, match="resize"):
        model(torch.randn(1, 4), images=torch.zeros(1, 1, 32, 32, 3, dtype=torch.uint8))


def test_pretrained_weights_error_says_how_to_fix(monkeypatch):
    import torchvision

    def offline(*args, **kwargs):
        raise OSError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setattr(torchvision.models, "resnet18", offline)
    cfg = make_config("cpu", **TINY, cameras=("wrist",), pretrained_backbone=True)
    with pytest.raises(RuntimeError, match="pretrained_backbone=False") as info:
        ACTModel(cfg, state_dim=4)
    assert "ImageNet" in str(info.value) and "hub/checkpoints" in str(info.value)


def test_masked_l1_ignores_padding_and_kl_of_prior_is_zero():
    pred = torch.zeros(1, 4, 2)
    target = torch.ones(1, 4, 2)
    target[0, 2:] = 100.0
    is_pad = torch.tensor([[False, False, True, True]])
    assert masked_l1(pred, target, is_pad).item() == pytest.approx(1.0)
    assert kl_divergence(torch.zeros(3, 5), torch.zeros(3, 5)).item() == 0.0


def test_position_embeddings():
    t = sine_table_1d(10, 16)
    assert t.shape == (10, 16) and torch.allclose(t[0, 0::2], torch.zeros(8))
    e = sine_embedding_2d(3, 4, 32)
    assert e.shape == (12, 32)
    assert len({tuple(row.tolist()) for row in e}) == 12  # every cell distinct
    with pytest.raises(ValueError):
        sine_embedding_2d(3, 3, 30)
