"""A frozen camera encoder (issue #24): its weights copied from another policy, its keypoints
computed once per frame (the feature cache) and read by training instead of the images."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from act_helpers import CAMS, _one_torch_thread, camera_obs, pixel_dataset, pixel_policy  # noqa: F401

from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.policies.config import make_config
from oneact_gym.policies.feature_cache import (
    ENCODER_PREFIXES,
    KeypointCache,
    build_keypoint_cache,
    copy_encoder,
)

QUIET = dict(progress_bar=False, tensorboard_log=None, val_fraction=0.0)


@pytest.fixture(scope="module")
def pixel_ds(tmp_path_factory):
    return pixel_dataset(tmp_path_factory.mktemp("cache"), n_episodes=4, length=12)


def _split(policy) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Copies of (the encoder's tensors, every other tensor)."""
    enc, rest = {}, {}
    for k, v in policy.model.state_dict().items():
        (enc if k.startswith(ENCODER_PREFIXES) else rest)[k] = v.clone()
    return enc, rest


def _encoder(policy) -> dict[str, torch.Tensor]:
    return _split(policy)[0]


@pytest.mark.parametrize(
    "preset, fields, match",
    [("cpu", {"freeze_encoder": True}, "freeze_encoder keeps the camera encoder fixed: it needs"),
     ("cpu-pixels", {"freeze_encoder": 1}, "freeze_encoder must be true or false"),
     ("cpu-pixels", {"feature_cache_shifts": -1}, "feature_cache_shifts must be an integer in 0"),
     ("cpu-pixels", {"feature_cache_shifts": 65}, "feature_cache_shifts must be an integer in 0"),
     ("cpu-pixels", {"feature_cache_shifts": 2.0}, "feature_cache_shifts must be an integer"),
     ("cpu-pixels", {"freeze_encoder_at": -1}, "freeze_encoder_at must be a step >= 0"),
     ("cpu-pixels", {"freeze_encoder_at": True}, "freeze_encoder_at must be a step >= 0"),
     ("cpu", {"freeze_encoder_at": 10}, "freeze_encoder_at freezes the camera encoder mid-run")],
)  # fmt: skip
def test_the_fields_are_checked(preset, fields, match):
    cams = () if preset == "cpu" else CAMS
    with pytest.raises(ValueError, match=match):
        make_config(preset, cameras=cams, **fields)


def test_version_zero_is_what_the_encoder_sees_at_inference(pixel_ds):
    """The cache's unshifted version equals the encoder on the images (eval mode); the shifted
    versions differ from it, are seeded, and leave the caller's RNG as it was; the network
    reads the cached keypoints exactly as it reads the images."""
    p = pixel_policy(pixel_ds, random_shift=2)
    p.model.eval()
    torch.manual_seed(123)
    expected_next = torch.rand(1)
    torch.manual_seed(123)
    cache = build_keypoint_cache(p.model, pixel_ds, None, versions=3, seed=5)
    assert torch.equal(torch.rand(1), expected_next)  # the global RNG untouched
    n = pixel_ds.images.shape[0]
    assert cache.points.shape == (n, 3, 2, 4, 2) and cache.versions == 3
    assert cache.nbytes == n * 3 * 2 * 4 * 2 * 4
    with torch.no_grad():
        direct = p.model.camera_points(pixel_ds.images)
    torch.testing.assert_close(cache.points[:, 0], direct, rtol=0, atol=1e-5)
    assert not torch.allclose(cache.points[:, 1], direct, atol=1e-3)  # the shifted copies
    again = build_keypoint_cache(p.model, pixel_ds, None, versions=3, seed=5)
    assert torch.equal(again.points, cache.points)
    other = build_keypoint_cache(p.model, pixel_ds, None, versions=3, seed=6)
    assert not torch.equal(other.points[:, 1:], cache.points[:, 1:])
    # no shift augmentation: one version is all there is
    flat = pixel_policy(pixel_ds, random_shift=0)
    assert build_keypoint_cache(flat.model, pixel_ds, None, versions=8, seed=0).versions == 1

    batch = pixel_ds.gather(torch.tensor([0, 2, 3]), torch.tensor([0, 5, 11]), 8)
    fixed = KeypointCache(points=cache.points[:, :1], offsets=cache.offsets)
    cached = fixed.attach(batch, torch.Generator().manual_seed(0))
    assert cached.images is None and cached.image_points.shape == (3, 2, 4, 2)
    with torch.no_grad():
        a = p.model(**p.model_inputs(batch))[0]
        b = p.model(**p.model_inputs(cached))[0]
    torch.testing.assert_close(a, b, rtol=0, atol=1e-5)


def test_the_camera_order_of_the_policy_is_cached(pixel_ds):
    p = pixel_policy(pixel_ds)
    cache = build_keypoint_cache(p.model, pixel_ds, None, versions=1, seed=0)
    swapped = build_keypoint_cache(p.model, pixel_ds, torch.tensor([1, 0]), versions=1, seed=0)
    with torch.no_grad():
        direct = p.model.camera_points(pixel_ds.images[:, [1, 0]])
    torch.testing.assert_close(swapped.points[:, 0], direct, rtol=0, atol=1e-5)
    assert not torch.allclose(swapped.points, cache.points)


def test_training_with_a_frozen_encoder(pixel_ds, tmp_path, capsys):
    """The encoder stays as it was, the rest trains; same seed, same weights; a stopped run
    resumes to the weights of an uninterrupted one (the cache is rebuilt from the checkpoint)."""
    p = pixel_policy(pixel_ds, random_shift=2, freeze_encoder=True, feature_cache_shifts=4)
    before = {k: v.clone() for k, v in p.model.state_dict().items()}
    p.learn(pixel_ds, 5, verbose=True, **QUIET)
    out = capsys.readouterr().out
    assert "cached the frozen encoder's keypoints: 48 frames x 4 versions" in out
    after = p.model.state_dict()
    changed = {k for k in after if not torch.equal(after[k], before[k])}
    assert changed and not any(k.startswith(ENCODER_PREFIXES) for k in changed)
    assert all(not m.training for m in p.model.encoder_modules())
    p.model.train()
    assert p.model.training and not p.model.backbones.training  # a frozen encoder stays in eval
    p.model.eval()

    q = pixel_policy(pixel_ds, random_shift=2, freeze_encoder=True, feature_cache_shifts=4)
    q.learn(pixel_ds, 5, **QUIET)
    obs = camera_obs(pixel_ds, [0, 7])
    np.testing.assert_array_equal(p.predict_chunk(obs), q.predict_chunk(obs))

    half = pixel_policy(pixel_ds, random_shift=2, freeze_encoder=True, feature_cache_shifts=4)
    half.learn(pixel_ds, 2, out_dir=tmp_path / "r", checkpoint_every=1, **QUIET)
    again = pixel_policy(pixel_ds, random_shift=2, freeze_encoder=True, feature_cache_shifts=4)
    again.learn(pixel_ds, 5, out_dir=tmp_path / "r", resume=True, **QUIET)
    np.testing.assert_array_equal(again.predict_chunk(obs), p.predict_chunk(obs))


def test_a_two_stage_run_freezes_its_encoder_mid_run(pixel_ds, tmp_path, capsys):
    """``freeze_encoder_at``: the encoder trains until that step, then stays as it was while
    the rest trains on the keypoints cached at that step; a run stopped in either stage
    resumes to the weights of an uninterrupted one."""
    two = dict(random_shift=2, freeze_encoder_at=3, feature_cache_shifts=4)
    at3 = pixel_policy(pixel_ds, **two)
    at3.learn(pixel_ds, 3, **QUIET)  # the first stage only: nothing is frozen yet
    assert not at3.model.encoder_frozen
    p = pixel_policy(pixel_ds, **two)
    before = _encoder(p)
    p.learn(pixel_ds, 9, verbose=True, **QUIET)
    out = capsys.readouterr().out
    assert "step 3: the camera encoder is frozen" in out
    assert "for the 3 end-to-end steps; then 6 steps on the frozen encoder" in out  # cost lines
    assert "on the frozen encoder's cached keypoints from step 3: ~" in out
    assert "cached the frozen encoder's keypoints: 48 frames x 4 versions" in out
    assert p.model.encoder_frozen
    enc3, rest3 = _split(at3)
    enc6, rest6 = _split(p)
    assert any(not torch.equal(before[k], enc3[k]) for k in enc3)  # stage 1 trains it
    # batch-norm running statistics would move in train mode: every tensor stays
    assert all(torch.equal(enc3[k], enc6[k]) for k in enc3)
    assert any(not torch.equal(rest3[k], rest6[k]) for k in rest3)  # the rest goes on

    obs = camera_obs(pixel_ds, [0, 7])
    for stop in (2, 3, 4):  # before, at and after the freeze
        folder = tmp_path / f"stop{stop}"
        half = pixel_policy(pixel_ds, **two)
        half.learn(pixel_ds, stop, out_dir=folder, checkpoint_every=1, **QUIET)
        again = pixel_policy(pixel_ds, **two)
        again.learn(pixel_ds, 9, out_dir=folder, resume=True, **QUIET)
        np.testing.assert_array_equal(again.predict_chunk(obs), p.predict_chunk(obs))


def test_torchrun_refuses_a_run_that_crosses_the_freeze(pixel_ds):
    """DDP reduces the same parameters at every step: a run whose steps cross
    ``freeze_encoder_at`` is refused before it starts; one that ends before it, one resumed
    past it, and ``freeze_encoder`` (frozen from the start) are not."""
    from oneact_gym.policies.feature_cache import check_two_stage_under_ddp

    p = pixel_policy(pixel_ds, freeze_encoder_at=3)
    with pytest.raises(ValueError, match="freeze_encoder_at=3 stops the encoder's gradients"):
        check_two_stage_under_ddp(p.config, 0, 5)
    check_two_stage_under_ddp(p.config, 0, 3)
    check_two_stage_under_ddp(p.config, 4, 9)  # resumed past the freeze
    both = pixel_policy(pixel_ds, freeze_encoder_at=3, freeze_encoder=True)
    assert both.config.two_stage_at == 0
    check_two_stage_under_ddp(both.config, 0, 5)


def test_without_the_cache_the_frozen_encoder_runs_on_each_batch(pixel_ds, capsys):
    p = pixel_policy(pixel_ds, random_shift=2, freeze_encoder=True, feature_cache_shifts=0)
    enc = _encoder(p)
    p.learn(pixel_ds, 3, verbose=True, **QUIET)
    assert "cached the frozen encoder" not in capsys.readouterr().out
    assert all(torch.equal(v, p.model.state_dict()[k]) for k, v in enc.items())
    grid = pixel_policy(pixel_ds, image_tokens="grid", freeze_encoder=True)  # no keypoints
    enc = _encoder(grid)
    grid.learn(pixel_ds, 2, verbose=True, **QUIET)
    assert "cached the frozen encoder" not in capsys.readouterr().out
    assert all(torch.equal(v, grid.model.state_dict()[k]) for k, v in enc.items())


def test_copy_encoder_takes_the_encoder_only(pixel_ds, tmp_path):
    donor = pixel_policy(pixel_ds).learn(pixel_ds, 3, **QUIET)
    donor.save(tmp_path / "donor")
    p = pixel_policy(pixel_ds)
    torch.manual_seed(0)
    for t in p.model.parameters():  # make every tensor differ from the donor's
        t.data.add_(torch.randn_like(t) * 0.1)
    rest = _split(p)[1]
    n = copy_encoder(p, ActionChunkPolicy.load(tmp_path / "donor"))
    assert n == len(_encoder(donor)) > 0
    assert all(torch.equal(v, p.model.state_dict()[k]) for k, v in _encoder(donor).items())
    assert all(torch.equal(v, p.model.state_dict()[k]) for k, v in rest.items())

    with pytest.raises(ValueError, match="its n_keypoints is 4, this policy's 6"):
        copy_encoder(pixel_policy(pixel_ds, n_keypoints=6), donor)
    mismatch = "its backbone is 'resnet18-layer1', this policy's 'conv'"
    with pytest.raises(ValueError, match=mismatch) as e:
        copy_encoder(pixel_policy(pixel_ds, backbone="conv"), donor)
    assert """--set backbone='"resnet18-layer1"'""" in str(e.value)  # how to build one that fits


def _one_line(capsys, argv) -> str:
    """``oneact-gym argv`` in-process: exit 2 and one stderr line, returned."""
    from oneact_gym.cli import main

    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and ": error: " in err[0], err
    return err[0]


def test_train_encoder_from_on_the_command_line(tmp_path, capsys):
    """``oneact-gym train --encoder-from DONOR --set freeze_encoder=true``: the donor's encoder,
    kept; a missing or unfitting donor and ``--resume`` with it are one line each."""
    from oneact_gym.cli import main
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "d", n_episodes=4, length=12, cameras=CAMS,
                                   image_size=32)  # fmt: skip
    small = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8",
             "n_keypoints=4"]  # fmt: skip
    base = ["train", "--data", str(data), "--preset", "cpu-pixels", "--steps", "3",
            "--no-progress", "--no-tensorboard"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "donor"), *small]) == 0
    head = tmp_path / "head"
    argv = [*base, "--out", str(head), "--seed", "1", "--encoder-from", str(tmp_path / "donor"),
            *small, "freeze_encoder=true"]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    donor = ActionChunkPolicy.load(tmp_path / "donor")
    got = ActionChunkPolicy.load(head)
    assert got.config.freeze_encoder
    assert all(torch.equal(v, got.model.state_dict()[k]) for k, v in _encoder(donor).items())

    line = _one_line(capsys, [*base, "--out", str(tmp_path / "x"), "--encoder-from",
                              str(tmp_path / "nowhere"), *small])  # fmt: skip
    assert "--encoder-from" in line and "nowhere" in line
    line = _one_line(capsys, [*base, "--out", str(tmp_path / "y"), "--encoder-from", str(data),
                              *small])  # fmt: skip
    assert "no saved policy there" in line
    line = _one_line(capsys, [*base, "--out", str(tmp_path / "z"), "--encoder-from",
                              str(tmp_path / "donor"), *small[:-1], "n_keypoints=6"])  # fmt: skip
    assert "its n_keypoints is 4, this policy's 6" in line
    line = _one_line(capsys, [*argv[:-1], "--resume"])
    assert "--encoder-from starts a new run" in line
