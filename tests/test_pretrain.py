"""The camera lever 'in-domain self-supervised pretraining' (issue #24): a deep spatial autoencoder
trains the policy's own backbones and keypoint heads on the dataset's images before ACT."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from act_helpers import CAMS, _one_torch_thread, camera_obs, pixel_dataset, pixel_policy  # noqa: F401

from oneact_gym.policies import ChunkDataset
from oneact_gym.policies.checkpoint import checkpoint_path
from oneact_gym.policies.config import make_config
from oneact_gym.policies.pretrain import SpatialAutoencoder, gaussian_maps, pretrain_keypoints
from oneact_gym.policies.synthetic import write_synthetic_dataset

KW = {"random_shift": 2, "lr": 1e-3}
QUIET = dict(progress_bar=False, tensorboard_log=None, val_fraction=0.0)


@pytest.fixture(scope="module")
def pixel_ds(tmp_path_factory):
    return pixel_dataset(tmp_path_factory.mktemp("pre"), n_episodes=4, length=12)


def _policy(ds, **kw):
    return pixel_policy(ds, **{**KW, **kw})


_obs = camera_obs


@pytest.mark.parametrize(
    "fields, match",
    [({"pretrain_steps": -1}, "pretrain_steps must be an integer >= 0"),
     ({"pretrain_steps": True}, "pretrain_steps must be an integer"),
     ({"pretrain_steps": 1.5}, "pretrain_steps must be an integer"),
     ({"pretrain_steps": 10, "image_tokens": "grid"}, "needs cameras and image_tokens")],
)  # fmt: skip
def test_the_steps_are_checked(fields, match):
    with pytest.raises(ValueError, match=match):
        make_config("cpu-pixels", cameras=CAMS, **fields)


def test_a_state_policy_refuses_the_lever():
    with pytest.raises(ValueError, match="needs cameras"):
        make_config("cpu", pretrain_steps=10)


def test_pretraining_trains_the_encoder_only(pixel_ds):
    """The loss falls well below its start; only the backbones and keypoint heads change, and
    the decoder is no part of the policy. (On these synthetic discs of 2 px radius it gets
    about as far as the mean image: whether keypoints find the object is measured on real
    images by benchmarks/pretrain_probe.py.)"""
    p = _policy(pixel_ds)
    before = {k: v.clone() for k, v in p.model.state_dict().items()}
    ids = torch.arange(pixel_ds.n_episodes)
    result = pretrain_keypoints(p.model, pixel_ds, ids, 150, batch_size=16, lr=3e-3,
                                generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert result.steps == 150 and result.wall_time_s > 0
    assert result.last_loss < 0.5 * result.first_loss, result
    after = p.model.state_dict()
    assert set(after) == set(before)  # nothing added to the policy
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert changed and all(k.startswith(("backbones.", "keypoints.")) for k in changed)
    assert not p.model.training  # the mode it had


def test_the_blob_decoder_draws_where_the_keypoints_are(pixel_ds):
    maps = gaussian_maps(torch.tensor([[[-1.0, -1.0], [0.5, 0.0]]]), side=9)
    assert maps.shape == (1, 2, 9, 9)
    assert maps[0, 0, 0, 0] == 1.0 and maps[0, 1, 4, 6] == 1.0  # (x, y) -> column, row
    assert maps[0, 1].argmax() == 4 * 9 + 6
    p = _policy(pixel_ds)
    ids = torch.arange(pixel_ds.n_episodes)
    result = pretrain_keypoints(p.model, pixel_ds, ids, 40, batch_size=8, lr=3e-3,
                                generator=torch.Generator().manual_seed(0), decoder="blobs")
    assert result.last_loss < 0.5 * result.first_loss, result
    with pytest.raises(ValueError, match="decoder must be one of"):
        SpatialAutoencoder(p.model, decoder="conv")


def test_refuses_what_it_cannot_pretrain(pixel_ds, tmp_path):
    grid = _policy(pixel_ds, image_tokens="grid")
    with pytest.raises(ValueError, match="image_tokens='keypoints' or 'camera'"):
        SpatialAutoencoder(grid.model)

    state_ds = ChunkDataset.from_folder(write_synthetic_dataset(tmp_path, n_episodes=2, length=5))
    p = _policy(pixel_ds)
    with pytest.raises(ValueError, match="needs a dataset with camera images"):
        pretrain_keypoints(p.model, state_ds, torch.arange(2), 3, batch_size=2, lr=1e-3,
                           generator=torch.Generator())  # fmt: skip
    with pytest.raises(ValueError, match="steps must be an integer >= 1"):
        pretrain_keypoints(p.model, pixel_ds, torch.arange(2), 0, batch_size=2, lr=1e-3,
                           generator=torch.Generator())  # fmt: skip


def test_training_pretrains_once_deterministically_and_resumes(pixel_ds, tmp_path, capsys):
    plain = _policy(pixel_ds).learn(pixel_ds, 4, **QUIET)
    a = _policy(pixel_ds, pretrain_steps=30).learn(pixel_ds, 4, verbose=True, **QUIET)
    assert "pretrained the camera keypoints: 30 steps of a spatial autoencoder" in \
        capsys.readouterr().out
    b = _policy(pixel_ds, pretrain_steps=30).learn(pixel_ds, 4, **QUIET)
    obs = _obs(pixel_ds, [0, 5])
    np.testing.assert_array_equal(a.predict_chunk(obs), b.predict_chunk(obs))  # same seed
    assert not np.allclose(a.predict_chunk(obs), plain.predict_chunk(obs))  # it pretrained
    # stopped after 2 steps and resumed: the same weights as 4 steps at once, no second pretraining
    half = _policy(pixel_ds, pretrain_steps=30)
    half.learn(pixel_ds, 2, out_dir=tmp_path / "r", checkpoint_every=1, **QUIET)
    again = _policy(pixel_ds, pretrain_steps=30)
    again.learn(pixel_ds, 4, out_dir=tmp_path / "r", resume=True, verbose=True, **QUIET)
    assert "pretrained the camera keypoints" not in capsys.readouterr().out
    np.testing.assert_array_equal(again.predict_chunk(obs), a.predict_chunk(obs))


def test_a_checkpoint_from_before_the_field_still_resumes(pixel_ds, tmp_path):
    """A checkpoint written before ``pretrain_steps`` existed reads it as 0 and resumes."""
    first = _policy(pixel_ds)
    first.learn(pixel_ds, 2, out_dir=tmp_path, checkpoint_every=1, **QUIET)
    path = checkpoint_path(tmp_path)
    state = torch.load(path, map_location="cpu", weights_only=True)
    del state["config"]["pretrain_steps"]
    torch.save(state, path)
    again = _policy(pixel_ds).learn(pixel_ds, 3, out_dir=tmp_path, resume=True, **QUIET)
    assert again.num_timesteps == 3
