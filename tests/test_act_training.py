"""Training: overfitting, determinism, resume after a kill, non-finite loss, TensorBoard, CLI,
and a short run on a real augmented push dataset."""

from __future__ import annotations

import dataclasses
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


def test_a_copied_run_folder_resumes_its_tensorboard_log_in_the_copy(syn, tmp_path):
    """The checkpoint names the log folder it wrote to; a copy of the whole folder, resumed,
    logs under its own root (the same run name) and leaves the original's events as they were."""
    import shutil

    _, ds = syn
    kw = dict(checkpoint_every=5, val_every=5, log_every=1, progress_bar=False, tb_log_name="act")
    src, dst = tmp_path / "src", tmp_path / "dst"
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **TINY)
    p.learn(ds, 5, out_dir=src / "model", tensorboard_log=src / "runs", **kw)
    before = sorted(f.name for f in (src / "runs" / "act_1").iterdir())
    shutil.copytree(src, dst)
    again = ActionChunkPolicy.from_checkpoint(dst / "model", device="cpu")
    again.learn(ds, 10, out_dir=dst / "model", resume=True, tensorboard_log=dst / "runs", **kw)
    assert sorted(f.name for f in (src / "runs" / "act_1").iterdir()) == before
    assert max(e.step for e in _scalars(src / "runs" / "act_1").Scalars("loss/l1")) == 5
    assert again.train_result.run_dir == str(dst / "runs" / "act_1")
    assert max(e.step for e in _scalars(dst / "runs" / "act_1").Scalars("loss/l1")) == 10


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
    assert "\n" not in str(info.value) and "Lower lr" in str(info.value)  # one line, the fix
    saved = torch.load(checkpoint_path(tmp_path), weights_only=True)
    assert saved["step"] == 5
    assert all(torch.isfinite(v).all() for v in saved["model"].values() if v.is_floating_point())


def test_atomic_write_leaves_the_old_file_on_failure(tmp_path):
    from oneact_gym._io import atomic_write

    target = tmp_path / "last.pt"
    target.write_bytes(b"good")

    def crash(tmp):
        with open(tmp, "wb") as fh:
            fh.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(target, crash)
    assert target.read_bytes() == b"good" and sorted(tmp_path.iterdir()) == [target]


def test_atomic_write_text_replaces_the_file_and_leaves_no_temporary(tmp_path):
    import os

    from oneact_gym._io import atomic_write_text

    target = tmp_path / "sub" / "config.json"
    assert atomic_write_text(target, "{}\n") == target
    assert atomic_write_text(target, "δ = 0.05 m\n").read_text(encoding="utf-8") == "δ = 0.05 m\n"
    assert sorted(target.parent.iterdir()) == [target]
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's owner-only 0o600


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
    assert p.train_result.run_dir == str(run)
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
    assert math.isfinite(p.train_result.best_val_l1)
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


# ---------------------------------------------------------------- interruptions (issue #17)
STEPS = 20
EVERY = dict(checkpoint_every=5, val_every=4)
DROPOUT = {**TINY, "dropout": 0.1}  # dropout draws from the global RNG: its state must resume


def _same_weights(a, b) -> bool:
    sa, sb = a.model.state_dict(), b.model.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.fixture(scope="module")
def uninterrupted(syn):
    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **DROPOUT)
    return p.learn(ds, STEPS, **EVERY, **QUIET)


def _signal_at(step, signum, times=1):
    import os

    def cb(s):
        if s["step"] == step:
            for _ in range(times):
                os.kill(os.getpid(), signum)

    return cb


@pytest.fixture()
def sigint_default():
    """Python's own Ctrl-C handler for the test: a shell that starts pytest in the background
    (``nohup ... &``) hands it SIGINT ignored, and training leaves an ignored signal alone."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("k", [1, 8, 13])
def test_ctrl_c_saves_a_checkpoint_and_resume_gives_the_uninterrupted_weights(
    syn, uninterrupted, tmp_path, capsys, k, sigint_default
):
    import signal

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **DROPOUT)
    with pytest.raises(KeyboardInterrupt, match=f"SIGINT at step {k}"):
        p.learn(
            ds, STEPS, out_dir=tmp_path, callback=_signal_at(k, signal.SIGINT), **EVERY, **QUIET
        )
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored
    assert "--resume" in capsys.readouterr().err
    assert torch.load(checkpoint_path(tmp_path), weights_only=True)["step"] == k
    if k > 5:  # the periodic checkpoint before the interrupt is kept as prev.pt
        prev = torch.load(tmp_path / "checkpoints" / "prev.pt", weights_only=True)
        assert prev["step"] == 5 * (k // 5)
    again = ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu")
    assert again.num_timesteps == k
    again.learn(ds, STEPS, out_dir=tmp_path, resume=True, **EVERY, **QUIET)
    assert again.num_timesteps == STEPS and again.train_result.steps_this_call == STEPS - k
    assert _same_weights(again, uninterrupted), f"interrupted at step {k}"


def test_sigterm_saves_a_checkpoint_and_exits_143(syn, uninterrupted, tmp_path):
    import signal

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **DROPOUT)
    with pytest.raises(SystemExit) as info:
        p.learn(
            ds, STEPS, out_dir=tmp_path, callback=_signal_at(7, signal.SIGTERM), **EVERY, **QUIET
        )
    assert info.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    assert torch.load(checkpoint_path(tmp_path), weights_only=True)["step"] == 7
    again = ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu")
    again.learn(ds, STEPS, out_dir=tmp_path, resume=True, **EVERY, **QUIET)
    assert _same_weights(again, uninterrupted)


def test_a_second_ctrl_c_stops_at_once_without_saving(syn, tmp_path, sigint_default):
    import signal

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    with pytest.raises(KeyboardInterrupt, match="second SIGINT"):
        p.learn(
            ds, STEPS, out_dir=tmp_path, callback=_signal_at(7, signal.SIGINT, 2), **EVERY, **QUIET
        )
    assert torch.load(checkpoint_path(tmp_path), weights_only=True)["step"] == 5
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_sigterm_to_a_training_process_saves_its_checkpoint(tmp_path):
    """A real SIGTERM from outside, arriving at whatever point of a step the process is at."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    out = tmp_path / "out"
    out.mkdir()
    script = (
        "import json, pathlib, sys\n"
        "from oneact_gym.policies import ActionChunkPolicy\n"
        "data, out, tiny = sys.argv[1], pathlib.Path(sys.argv[2]), json.loads(sys.argv[3])\n"
        "p = ActionChunkPolicy.from_dataset(data, preset='cpu', device='cpu', **tiny)\n"
        "def tick(s):\n"
        "    if s['step'] == 20: (out / 'started').touch()\n"
        "p.learn(data, 10**7, out_dir=out, checkpoint_every=10**7, callback=tick,\n"
        "        progress_bar=False, tensorboard_log=None)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(data), str(out), json.dumps(TINY)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "started").exists() and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[1]
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "training stopped by SIGTERM" in err and "--resume" in err
    saved = torch.load(checkpoint_path(out), weights_only=True)
    assert saved["step"] >= 20
    assert ActionChunkPolicy.from_checkpoint(out, device="cpu").num_timesteps == saved["step"]


# ---------------------------------------------------------------- checkpoint files (issue #17)
def _corrupt(path, kind):
    data = path.read_bytes()
    path.write_bytes(
        {"truncated": data[: len(data) // 2], "garbage": b"\x93NUMPY" * 99, "empty": b""}[kind]
    )


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty"])
def test_unusable_last_checkpoint_falls_back_to_the_previous_one(
    syn, uninterrupted, tmp_path, kind
):
    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=1, **DROPOUT)
    with pytest.raises(KeyboardInterrupt):
        p.learn(ds, STEPS, out_dir=tmp_path, callback=_kill_at(13), **EVERY, **QUIET)
    _corrupt(checkpoint_path(tmp_path), kind)  # last.pt (step 10) broken, prev.pt is step 5
    with pytest.warns(RuntimeWarning, match="prev.pt"):
        again = ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu")
    assert again.num_timesteps == 5
    with pytest.warns(RuntimeWarning, match=r"previous checkpoint .*prev\.pt \(step 5\)"):
        again.learn(ds, STEPS, out_dir=tmp_path, resume=True, **EVERY, **QUIET)
    assert _same_weights(again, uninterrupted)
    # the broken last.pt was overwritten, never rotated over the good prev.pt
    prev = torch.load(tmp_path / "checkpoints" / "prev.pt", weights_only=True)
    assert prev["step"] == 15


def _kill_at(step):
    def cb(s):
        if s["step"] == step:
            raise KeyboardInterrupt("simulated kill")  # not a signal: nothing is saved

    return cb


@pytest.mark.parametrize("links", [True, False])
def test_save_checkpoint_never_leaves_last_missing(tmp_path, monkeypatch, links):
    import os

    from oneact_gym.policies.checkpoint import load_checkpoint, save_checkpoint

    def fake(step):
        return {k: step for k in ("config", "record", "model", "optimizer", "scheduler")} | {
            "step": step,
            "rng": {},
            "best_val": 0.0,
            "best_step": step,
            "train_ids": torch.arange(3),
            "val_ids": torch.arange(0),
            "dataset_fingerprint": "f",
        }

    last = checkpoint_path(tmp_path)
    save_checkpoint(tmp_path, fake(1))
    original = torch.save

    def checked_save(obj, f):  # while the new file is written, the old last.pt is complete
        assert torch.load(last, weights_only=True)["step"] == obj["step"] - 1
        original(obj, f)

    monkeypatch.setattr(torch, "save", checked_save)

    def no_links(*args):
        raise OSError("no hard links on this filesystem")

    if not links:  # prev.pt is then a copy
        monkeypatch.setattr(os, "link", no_links)
    for step in (2, 3):
        save_checkpoint(tmp_path, fake(step))
    assert load_checkpoint(tmp_path).step == 3
    assert torch.load(last.with_name("prev.pt"), weights_only=True)["step"] == 2
    assert sorted(p.name for p in last.parent.iterdir()) == ["last.pt", "prev.pt"]


def test_no_usable_checkpoint_is_one_clear_error(syn, tmp_path):
    from oneact_gym.policies import CheckpointError

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    p.learn(ds, 5, out_dir=tmp_path, checkpoint_every=5, **QUIET)  # last.pt only
    _corrupt(checkpoint_path(tmp_path), "truncated")
    with pytest.raises(CheckpointError, match="last.pt: unreadable") as info:
        ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu")
    assert "without resume" in str(info.value) and "\n" not in str(info.value)
    (tmp_path / "checkpoints" / "prev.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="prev.pt: empty file"):
        p.learn(ds, 10, out_dir=tmp_path, resume=True, **QUIET)


def test_resume_without_a_checkpoint_refuses_to_start_over(syn, tmp_path):
    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    with pytest.raises(FileNotFoundError, match="no training checkpoint to resume"):
        p.learn(ds, 5, out_dir=tmp_path / "fresh", resume=True, **QUIET)
    assert not (tmp_path / "fresh").exists()  # no best/, no checkpoint written
    with pytest.raises(ValueError, match="needs out_dir"):
        p.learn(ds, 5, resume=True, **QUIET)


def test_resumed_run_keeps_the_scalars_logged_at_its_checkpoint_step(syn, tmp_path):
    _, ds = syn
    cfg = dict(
        out_dir=tmp_path,
        checkpoint_every=5,
        val_every=5,
        log_every=5,
        progress_bar=False,
        tensorboard_log=tmp_path / "runs",
    )
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    with pytest.raises(KeyboardInterrupt):
        p.learn(ds, 10, callback=_kill_at(7), **cfg)  # killed after the checkpoint at step 5
    again = ActionChunkPolicy.from_checkpoint(tmp_path, device="cpu")
    again.learn(ds, 10, resume=True, **cfg)
    assert again.train_result.run_dir == str(tmp_path / "runs" / "act_1")
    acc = _scalars(tmp_path / "runs" / "act_1")
    assert [e.step for e in acc.Scalars("loss/l1")] == [5, 10]
    assert [e.step for e in acc.Scalars("val/l1")] == [5, 10]


# ---------------------------------------------------------------- what the loop returns and says
def test_learn_returns_self_with_a_train_result(syn, tmp_path):
    from oneact_gym.policies import TrainResult

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    assert p.train_result is None
    assert p.learn(ds, 6, out_dir=tmp_path, val_every=3, **QUIET) is p
    r = p.train_result
    assert isinstance(r, TrainResult) and p.num_timesteps == r.steps == r.steps_this_call == 6
    assert r.best_step in (3, 6) and math.isfinite(r.best_val_l1) and r.last_val_l1 >= r.best_val_l1
    assert r.last_eval_success_rate is None and r.run_dir is None and not r.stopped_early
    assert r.wall_time_s > 0 and r.checkpoint == str(checkpoint_path(tmp_path))
    assert p.train_summary == dataclasses.asdict(r)
    assert ActionChunkPolicy.load(tmp_path, device="cpu").num_timesteps == r.best_step


def test_a_callback_object_sees_the_state_and_stops_early(syn, tmp_path):
    from oneact_gym.policies import BaseCallback

    class StopAtFour(BaseCallback):
        def on_step(self):
            return self.state.step < 4

    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    seen: list[int] = []
    p.learn(
        ds, 20, out_dir=tmp_path, callback=[StopAtFour(), lambda s: seen.append(s["step"])], **QUIET
    )
    assert p.train_result.stopped_early and p.num_timesteps == 4 and seen == [1, 2, 3, 4]
    assert torch.load(checkpoint_path(tmp_path), weights_only=True)["step"] == 4
    with pytest.raises(TypeError, match="callback must be"):
        p.learn(ds, 2, callback=3, **QUIET)


def test_verbose_says_what_will_happen_and_what_it_measured(syn, capsys):
    _, ds = syn
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    p.learn(ds, 8, val_every=4, verbose=True, **QUIET)
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2, lines
    assert "inputs state + scene (6)" in lines[0] and "M parameters" in lines[0]
    assert "s/step -> ~" in lines[0] and "for 8 steps" in lines[0]
    assert lines[1].startswith("trained 8 steps in ") and "best val/l1" in lines[1]
    p.learn(ds, 3, **QUIET)  # verbose follows progress_bar: nothing printed
    assert capsys.readouterr().out == ""


def test_bad_settings_fail_before_the_data_is_read(syn, tmp_path):
    p = ActionChunkPolicy.from_dataset(syn[1], preset="cpu", device="cpu", **TINY)
    missing = tmp_path / "no_such_dataset"
    for bad, fix in (
        (dict(val_every=0), "val_every must be"),
        (dict(val_fraction=1.0), r"val_fraction must be in \[0, 1\)"),
        (dict(torch_threads=0), "torch_threads must be"),
    ):
        with pytest.raises(ValueError, match=fix):
            p.learn(missing, 5, **bad, **QUIET)


def test_trainer_modules_do_not_import_the_policy():
    import ast
    import importlib

    for name in ("training", "callbacks", "checkpoint", "train_state"):
        mod = importlib.import_module(f"oneact_gym.policies.{name}")
        tree = ast.parse(open(mod.__file__).read())
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)} | {
            a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names
        }
        assert not any("action_chunk_policy" in (m or "") for m in imported), name


def test_a_commands_threads_reach_training(syn):
    """``run --threads 2`` (``set_torch_threads(2)``) trains on two threads; without a request
    the state-input model trains on the default count, and the count is restored afterwards."""
    from oneact_gym.policies.devices import (
        default_train_threads,
        requested_threads,
        set_torch_threads,
    )
    from oneact_gym.policies.training import TrainSettings

    _, ds = syn
    policy = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=0, **TINY)
    seen: list[int] = []
    before = torch.get_num_threads()
    try:
        set_torch_threads(2, "cpu")
        assert requested_threads() == 2 and TrainSettings().threads_for(policy) == 2
        policy.learn(ds, 2, progress_bar=False, tensorboard_log=None,
                     callback=lambda info: seen.append(torch.get_num_threads()))  # fmt: skip
        set_torch_threads(None, "cpu")
        assert requested_threads() is None
        assert TrainSettings().threads_for(policy) == default_train_threads()
        assert TrainSettings(torch_threads=3).threads_for(policy) == 3
    finally:
        set_torch_threads(None, "cpu")
        torch.set_num_threads(before)
    assert seen == [2, 2]


def test_default_training_threads(monkeypatch):
    """Two threads where the process has two cores; OMP_NUM_THREADS (torchrun, Ray, Slurm)
    caps it; never more than two (the count is part of what makes the weights)."""
    from oneact_gym import _cpus
    from oneact_gym.policies import devices

    monkeypatch.setattr(devices, "usable_cpus", lambda: 16)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert devices.default_train_threads() == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert devices.default_train_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "8")
    assert devices.default_train_threads() == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "not a number")
    assert devices.default_train_threads() == 2
    monkeypatch.setattr(devices, "usable_cpus", lambda: 1)
    assert devices.default_train_threads() == 1
    assert _cpus.usable_cpus() >= 1


@pytest.mark.parametrize("first", ["oneact_gym", "torch"])
def test_a_script_importing_torch_first_trains_on_one_thread(first):
    """libgomp reads OMP_WAIT_POLICY when torch loads: after ``import torch; import oneact_gym``
    waiting threads spin, and two spinning trainings on a shared machine crawl at a quarter of
    one thread's speed, so such a process defaults to one thread."""
    import os
    import subprocess
    import sys

    from oneact_gym._cpus import usable_cpus

    other = "torch" if first == "oneact_gym" else "oneact_gym"
    code = (f"import {first}, {other}\n"
            "from oneact_gym import _omp\n"
            "from oneact_gym.policies.devices import default_train_threads\n"
            "print(_omp.THREADS_SLEEP, default_train_threads())")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, check=True).stdout.split()  # fmt: skip
    if first == "torch":
        assert out == ["False", "1"]
    else:
        assert out == ["True", str(min(2, usable_cpus()))]
    # the environment's own PASSIVE counts, whatever the import order
    env["OMP_WAIT_POLICY"] = "passive"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=120, check=True).stdout.split()  # fmt: skip
    assert out[0] == "True"
