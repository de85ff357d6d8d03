"""DemoAugmentationEnv: the plan, generate, determinism across workers, crash-safe resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.data import DatasetError, read_episode, read_meta, validate_dataset


def _aug(task="push", env_id="OneAct/Push-v0", **kw):
    return DemoAugmentationEnv(gym.make(env_id, **kw), oneact_gym.bundled_demo(task))


def test_plan_starts_at_the_hand_and_is_exposed_as_expert():
    aug = _aug()
    obs, info = aug.reset(seed=3)
    plan = info["plan"]
    assert plan.shape == (50, 4)
    np.testing.assert_allclose(plan[0, :3], obs["state"][:3], atol=2e-3)
    np.testing.assert_array_equal(info["expert_action"], plan[0])
    _, _, _, _, info = aug.step(plan[0])
    np.testing.assert_array_equal(info["expert_action"], plan[1])
    # the plan's end holds the last point (end_wait_portion of the replay)
    np.testing.assert_array_equal(plan[-1], plan[-5])
    aug.close()


@pytest.mark.parametrize(
    ("task", "env_id"),
    [
        ("push", "OneAct/Push-v0"),
        ("pick_and_place", "OneAct/PickAndPlace-v0"),
        ("stack", "OneAct/Stack-v0"),
    ],
)
def test_replay_solves_most_scenes(task, env_id):
    aug = _aug(task, env_id)
    ok = [aug.replay(seed)[0] for seed in range(6)]
    assert sum(ok) >= 4, ok
    aug.close()


def test_generate_writes_valid_act_style_episodes(push_dataset):
    n, problem = validate_dataset(push_dataset)
    assert (n, problem) == (6, None)
    meta = read_meta(push_dataset)
    assert meta["task"] == "push" and meta["cameras"] == ["wrist", "iso"]
    assert meta["n_episodes"] == 6 and meta["attempts"] >= 6
    ep = read_episode(push_dataset / "episode_0.hdf5")
    assert ep.qpos.shape == (50, 4) and ep.action.shape == (50, 4) and ep.scene.shape == (50, 6)
    assert ep.images["wrist"].shape == (50, 32, 32, 3)
    assert ep.attrs["success"] and ep.attrs["final_error_m"] < 0.02
    assert ep.attrs["demo_hash"] == oneact_gym.bundled_demo("push").hash()


def test_accepted_set_does_not_depend_on_workers(tmp_path):
    aug = _aug(obs_mode="state")
    r1 = aug.generate(4, tmp_path / "w1", seed=5, workers=1, progress_bar=False)
    r2 = aug.generate(4, tmp_path / "w2", seed=5, workers=2, progress_bar=False)
    assert r1.n_episodes == r2.n_episodes == 4
    for i in range(4):
        a = read_episode(tmp_path / "w1" / f"episode_{i}.hdf5")
        b = read_episode(tmp_path / "w2" / f"episode_{i}.hdf5")
        assert a.attrs["seed"] == b.attrs["seed"]
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.qpos, b.qpos)
    aug.close()


def test_rerun_tops_up_and_rejects_other_settings(tmp_path):
    aug = _aug(obs_mode="state")
    aug.generate(2, tmp_path, seed=1, progress_bar=False)
    report = aug.generate(3, tmp_path, seed=1, progress_bar=False)
    assert report.resumed_from == 2 and report.n_episodes == 3
    assert validate_dataset(tmp_path) == (3, None)
    with pytest.raises(DatasetError, match="seed"):
        aug.generate(4, tmp_path, seed=2, progress_bar=False)
    aug.close()


def test_demo_task_must_match_env():
    with pytest.raises(ValueError, match="task"):
        DemoAugmentationEnv(gym.make("OneAct/Stack-v0"), oneact_gym.bundled_demo("push"))


def test_killed_run_resumes_to_exactly_n(tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "oneact_gym.cli", "augment", "--task", "push", "--demos", "5"]
    cmd += ["--out", str(out), "--obs", "both", "--image-size", "32", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out / "episode_1.hdf5").exists():
        assert proc.poll() is None, "augment finished before it could be killed"
        assert time.time() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before, problem = validate_dataset(out)
    assert problem is None or "n_episodes" in problem or n_before >= 2
    assert 2 <= n_before < 5
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert validate_dataset(out) == (5, None)
    assert not list(out.glob(".episode_*"))
    # identical to an uninterrupted run
    ref = tmp_path / "ref"
    aug = _aug(obs_mode="both", image_size=32)
    aug.generate(5, ref, seed=0, progress_bar=False)
    for i in range(5):
        a, b = read_episode(out / f"episode_{i}.hdf5"), read_episode(ref / f"episode_{i}.hdf5")
        assert a.attrs["attempt"] == b.attrs["attempt"]
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.images["iso"], b.images["iso"])
    aug.close()
