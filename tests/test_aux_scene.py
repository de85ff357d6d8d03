"""The camera lever 'auxiliary scene loss' (issue #24): the pooled image tokens predict the scene
vector during training only; the policy still runs from cameras and joints alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from act_helpers import CAMS, _one_torch_thread, camera_obs, pixel_dataset, pixel_policy  # noqa: F401

from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.policies.config import make_config


@pytest.fixture(scope="module")
def pixel_ds(tmp_path_factory):
    return pixel_dataset(tmp_path_factory.mktemp("aux"), n_episodes=3, length=10)


_policy, _obs = pixel_policy, camera_obs


@pytest.mark.parametrize(
    "fields, match",
    [({"aux_scene_weight": -1.0}, "aux_scene_weight must be"),
     ({"aux_scene_weight": float("nan")}, "aux_scene_weight must be"),
     ({"aux_scene_weight": "1"}, "aux_scene_weight")],
)  # fmt: skip
def test_the_weight_is_checked(fields, match):
    with pytest.raises(ValueError, match=match):
        make_config("cpu-pixels", cameras=CAMS, **fields)


def test_a_state_policy_refuses_the_lever():
    with pytest.raises(ValueError, match="needs cameras"):
        make_config("cpu", aux_scene_weight=1.0)


def test_the_head_is_built_last_and_only_when_asked(pixel_ds):
    plain, aux = _policy(pixel_ds), _policy(pixel_ds, aux_scene_weight=1.0)
    assert plain.model.aux_scene_head is None
    assert aux.model.aux_scene_head.out_features == pixel_ds.scene_dim
    a, b = plain.model.state_dict(), aux.model.state_dict()
    extra = sorted(set(b) - set(a))
    assert extra == ["aux_scene_head.bias", "aux_scene_head.weight"]
    for k in a:  # every shared tensor starts exactly as without the head
        assert torch.equal(a[k], b[k]), k


def test_the_loss_is_trained_and_the_scene_is_never_an_input(pixel_ds, tmp_path):
    p = _policy(pixel_ds, aux_scene_weight=1.0)
    batch = pixel_ds.sample(4, p.config.chunk_size, torch.Generator().manual_seed(0))
    losses = p.compute_loss(batch)
    assert {"l1", "kl", "total", "aux_scene"} <= set(losses)
    expect = losses["l1"] + p.config.kl_weight * losses["kl"] + losses["aux_scene"]
    assert torch.allclose(losses["total"], expect)
    plain = _policy(pixel_ds)
    plain.learn(pixel_ds, 6, progress_bar=False, tensorboard_log=None, val_fraction=0.0)
    p.learn(pixel_ds, 6, progress_bar=False, tensorboard_log=None, val_fraction=0.0)
    obs = _obs(pixel_ds, [0, 1])  # cameras and joints only: no "scene" key
    assert not np.allclose(p.predict_chunk(obs), plain.predict_chunk(obs))  # the loss trained
    loaded = ActionChunkPolicy.load(p.save(tmp_path / "aux"), device="cpu")
    assert loaded.config.aux_scene_weight == 1.0
    np.testing.assert_array_equal(loaded.predict_chunk(obs), p.predict_chunk(obs))
    with_scene = {**obs, "scene": np.full((2, pixel_ds.scene_dim), 9.0, np.float32)}
    np.testing.assert_array_equal(loaded.predict_chunk(with_scene), p.predict_chunk(obs))


def test_bench_set_reaches_every_model_and_fails_early():
    from dataclasses import replace

    from oneact_gym.experiments.bench.grid import BUDGETS

    smoke = replace(BUDGETS["smoke"], obs="pixels", preset=None, image_size=None)
    cfg = replace(smoke, act_overrides={"aux_scene_weight": 0.5})
    assert cfg.act_overrides == {"aux_scene_weight": 0.5}
    with pytest.raises(ValueError, match="aux_scene_weight must be"):
        replace(smoke, act_overrides={"aux_scene_weight": -1})
    with pytest.raises((TypeError, ValueError), match="nope"):
        replace(smoke, act_overrides={"nope": 1})
