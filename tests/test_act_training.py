"""Training: overfitting, determinism, resume after a kill, non-finite loss, TensorBoard, CLI,
and a short run on a real augmented push dataset."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from act_helpers import TINY, _one_torch_thread  # noqa: F401

from oneact_gym.policies import ActionChunkPolicy, ChunkDataset, NonFiniteLossError
from oneact_gym.policies.synthetic import write_synthetic_dataset
from oneact_gym.policies.training import checkpoint_path

QUIET = dict(progress_bar=False, tensorboard_log=None)
TINY_SET = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
"""`oneact-gym train` overrides for a model small enough to train in seconds."""


@pytest.fixture(scope="module")
def syn(tmp_path_factory):
    d = write_synthetic_dataset(tmp_path_factory.mktemp("syn"), n_episodes=6, length=20, seed=2)
    return d, ChunkDataset.from_folder(d)


def _scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return acc


def test_overfits_a_tiny_dataset(tmp_path):
    tiny = ChunkDataset.from_folder(write_synthetic_dataset(tmp_path, 2, 20, seed=2))
    cfg = {**TINY, "batch_size": 32, "lr": 3e-3, "lr_schedule": "cosine"}
    p = ActionChunkPolicy.from_dataset(tiny, preset="cpu", device="cpu", **cfg)
    l1: list[float] = []
    p.learn(tiny, 400, val_fraction=0.0, callback=lambda s: l1.append(s["losses"]["l1"]), **QUIET)
    first, last = np.mean(l1[:10]), np.mean(l1[-20:])
    assert last < first / 10, (first, last)


def test_same_seed_same_weights(syn):
    _, ds = syn
    states = []
    for _ in range(2):
        p = ActionChunkPolicy.from_dataset(
            ds, preset="cpu", device="cpu", seed=5, **{**TINY, "dropout": 0.1}
        )
        p.learn(ds, 8, **QUIET)
        states.append(p.model.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    other = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=6, **TINY)
    assert not torch.equal(other.model.action_head.weight, states[0]["action_head.weight"])


def test_resume_after_kill_continues_at_the_saved_step(syn, tmp_path):
    _, ds = syn
    cfg = {**TINY, "dropout": 0.1}  # dropout draws from the global RNG: its state must resume

    def record(log):
        return lambda s: log.append(
            (s["step"], s["batch"].episode.clone(), s["batch"].start.clone())
        )

    full_log: list = []
    full = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **cfg)
    full.learn(
        ds,
        20,
        out_dir=tmp_path / "full",
        checkpoint_every=5,
        val_every=4,
        callback=record(full_log),
        **QUIET,
    )

    def killer(s):
        if s["step"] == 13:
            raise KeyboardInterrupt("simulated kill")

    killed = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **cfg)
    with pytest.raises(KeyboardInterrupt):
        killed.learn(
            ds,
            20,
            out_dir=tmp_path / "run",
            checkpoint_every=5,
            val_every=4,
            callback=killer,
            **QUIET,
        )
    saved = torch.load(checkpoint_path(tmp_path / "run"), weights_only=True)
    assert saved["step"] == 10

    resumed_log: list = []
    again = ActionChunkPolicy.from_checkpoint(tmp_path / "run", device="cpu")
    assert again.num_timesteps == 10
    again.learn(
        ds,
        20,
        out_dir=tmp_path / "run",
        resume=True,
        checkpoint_every=5,
        val_every=4,
        callback=record(resumed_log),
        **QUIET,
    )
    assert resumed_log[0][0] == 11 and len(resumed_log) == 10
    for (s1, e1, t1), (s2, e2, t2) in zip(full_log[10:], resumed_log, strict=True):
        assert s1 == s2 and torch.equal(e1, e2) and torch.equal(t1, t2)  # identical batches
    a, b = full.model.state_dict(), again.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # the best checkpoint of both runs is the same policy
    pa = ActionChunkPolicy.load(tmp_path / "full", device="cpu")
    pb = ActionChunkPolicy.load(tmp_path / "run", device="cpu")
    obs = {"state": ds.state[:3].numpy(), "scene": ds.scene[:3].numpy()}
    assert np.array_equal(pa.predict_chunk(obs), pb.predict_chunk(obs))


def test_resume_refuses_other_data_or_config(syn, tmp_path):
    d, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    p.learn(ds, 3, out_dir=tmp_path, **QUIET)
    other = ChunkDataset.from_folder(write_synthetic_dataset(tmp_path / "other", 6, 20, seed=9))
    with pytest.raises(ValueError, match="other data"):
        ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu").learn(
            other, 6, out_dir=tmp_path, resume=True, **QUIET
        )
    wider = ActionChunkPolicy.from_dataset(
        ds, preset="cpu", device="cpu", **{**TINY, "hidden_dim": 64}
    )
    with pytest.raises(ValueError, match="hidden_dim"):
        wider.learn(ds, 6, out_dir=tmp_path, resume=True, **QUIET)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(syn, tmp_path):
    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    original = p.compute_loss
    calls = {"n": 0}

    def poisoned(batch, use_posterior=True):
        losses = original(batch, use_posterior)
        if use_posterior:
            calls["n"] += 1
            if calls["n"] == 7:
                losses = {k: v * math.nan for k, v in losses.items()}
        return losses

    p.compute_loss = poisoned
    with pytest.raises(NonFiniteLossError, match="step 7") as info:
        p.learn(ds, 20, out_dir=tmp_path, checkpoint_every=5, **QUIET)
    assert "last good checkpoint" in str(info.value)
    saved = torch.load(checkpoint_path(tmp_path), weights_only=True)
    assert saved["step"] == 5
    assert all(torch.isfinite(v).all() for v in saved["model"].values() if v.is_floating_point())


def test_atomic_write_leaves_the_old_file_on_failure(tmp_path):
    from oneact_gym.policies.action_chunk_policy import _atomic_write_bytes

    target = tmp_path / "last.pt"
    target.write_bytes(b"good")

    def crash(tmp):
        with open(tmp, "wb") as fh:
            fh.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        _atomic_write_bytes(target, crash)
    assert target.read_bytes() == b"good" and sorted(tmp_path.iterdir()) == [target]


def test_tensorboard_event_file_has_the_scalars(syn, tmp_path):
    import gymnasium as gym

    import oneact_gym  # noqa: F401

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    env = gym.make("OneAct/Push-v0", obs_mode="state")
    try:
        p.learn(
            ds,
            10,
            eval_env=env,
            eval_every=10,
            n_eval_episodes=1,
            progress_bar=False,
            tensorboard_log=tmp_path / "runs",
            tb_log_name="act",
            log_every=5,
            val_every=5,
        )
    finally:
        env.close()
    run = tmp_path / "runs" / "act_1"
    assert p.train_summary["run_dir"] == str(run)
    tags = _scalars(run).Tags()
    for tag in (
        "loss/l1",
        "loss/kl",
        "loss/total",
        "val/l1",
        "lr",
        "grad_norm",
        "samples_per_s",
        "eval/success_rate",
    ):
        assert tag in tags["scalars"], tag
    assert [e.step for e in _scalars(run).Scalars("loss/l1")] == [5, 10]
    # hyper-parameters are logged once (the hparams plugin)
    assert (
        "hparams" in _scalars(run).PluginTagToContent("hparams") or tags.get("tensors") is not None
    )
    # a second run gets the next folder
    p.learn(ds, 2, progress_bar=False, tensorboard_log=tmp_path / "runs")
    assert (tmp_path / "runs" / "act_2").is_dir()


def test_pixel_training_logs_camera_images(tmp_path):
    d = write_synthetic_dataset(
        tmp_path / "px", n_episodes=3, length=8, cameras=("wrist", "iso"), image_size=32
    )
    p = ActionChunkPolicy.from_dataset(d, preset="cpu", device="cpu", **TINY)
    before = p.model.backbones[0][0].weight.detach().clone()
    p.learn(d, 3, progress_bar=False, tensorboard_log=tmp_path / "runs", log_every=1)
    assert not torch.equal(before, p.model.backbones[0][0].weight)
    tags = _scalars(tmp_path / "runs" / "act_1").Tags()
    assert {"batch/wrist", "batch/iso"} <= set(tags["images"])


def test_cli_train_then_load(tmp_path, capsys):
    from oneact_gym.cli import main

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    out = tmp_path / "model"
    common = [
        "train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--preset",
        "cpu",
        "--no-progress",
        *TINY_SET,
        "--batch-size",
        "8",
    ]
    assert main([*common, "--steps", "4"]) == 0
    assert "trained 4 steps" in capsys.readouterr().out
    p = ActionChunkPolicy.load(out, device="cpu")
    assert p.config.hidden_dim == 32 and p.chunk_size == 8
    assert (out / "runs" / "act_1").is_dir() and (out / "final" / "policy.json").is_file()
    assert main([*common, "--steps", "6"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(out),
                "--steps",
                "6",
                "--resume",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "trained 6 steps (2 now" in capsys.readouterr().out
    assert main(["train", "--data", str(tmp_path / "nope"), "--out", str(out)]) == 2


@pytest.fixture(scope="module")
def real_push(tmp_path_factory):
    """Eight accepted augmented push replays (state observations), from the real simulator."""
    import gymnasium as gym
    from oneact_gym.wrappers import DemoAugmentationEnv

    import oneact_gym

    out = tmp_path_factory.mktemp("push_state")
    env = gym.make("OneAct/Push-v0", obs_mode="state")
    aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo("push"))
    aug.generate(8, out, seed=0, progress_bar=False)
    aug.close()
    return out


def test_state_training_on_a_real_augmented_dataset(real_push):
    import gymnasium as gym

    import oneact_gym  # noqa: F401

    ds = ChunkDataset.from_folder(real_push)
    assert ds.n_episodes == 8 and ds.scene_dim == 6 and ds.task == "push"
    p = ActionChunkPolicy.from_dataset(
        ds, preset="cpu", device="cpu", lr=1e-3, **{**TINY, "chunk_size": 25}
    )
    train_ids, _ = ds.split(0.1, seed=p.seed)  # the split learn() will use
    seen = ds.fixed_samples(train_ids, 25)

    def inference_l1() -> float:  # z = 0, the path predict_chunk takes
        with torch.no_grad():
            return float(p.compute_loss(seen, use_posterior=False)["l1"])

    before = inference_l1()
    l1 = []
    p.learn(ds, 300, callback=lambda s: l1.append(s["losses"]["l1"]), val_every=100, **QUIET)
    assert np.mean(l1[-20:]) < np.mean(l1[:10]) / 2
    # 7 training episodes do not generalise to the held-out one; the inference path must fit
    # the seen ones (a train/inference mismatch of the CVAE would show here)
    assert inference_l1() < before / 2
    assert math.isfinite(p.train_summary["best_val_l1"])
    env = gym.make("OneAct/Push-v0", obs_mode="state")
    try:
        obs, _ = env.reset(seed=1000)
        chunk = p.predict_chunk(obs)
        assert chunk.shape == (1, 25, 4)
        # actions are absolute EE targets near the workspace, not normalised values
        assert np.all(np.abs(chunk[0, :, :2]) < 0.5) and np.all(chunk[0, :, 3] > -0.05)
        obs, *_ = env.step(chunk[0, 0])
    finally:
        env.close()


@pytest.mark.slow
def test_sigkill_during_cli_training_then_resume(tmp_path):
    """A real ``kill -9`` of ``oneact-gym train``; ``--resume`` continues from the checkpoint."""
    import os
    import signal
    import subprocess
    import sys
    import time

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=6, length=20)
    out = tmp_path / "model"
    cmd = [
        sys.executable,
        "-m",
        "oneact_gym.cli",
        "train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--steps",
        "3000",
        "--checkpoint-every",
        "20",
        "--no-progress",
        *TINY_SET,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = checkpoint_path(out)
    deadline = time.time() + 120
    while time.time() < deadline and not ckpt.exists():
        time.sleep(0.2)
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ckpt.exists(), proc.stderr.read().decode()
    saved = torch.load(ckpt, weights_only=True)["step"]
    assert saved % 20 == 0 and saved < 3000
    resume = [*cmd[:9], str(saved + 40), "--resume", "--no-progress"]
    done = subprocess.run(resume, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"trained {saved + 40} steps (40 now" in done.stdout
    assert ActionChunkPolicy.load(out, device="cpu").num_timesteps > 0
