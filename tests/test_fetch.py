"""gymnasium-robotics' Fetch tasks as oneact-gym task envs (oneact_gym/envs/fetch.py).

Everything here runs in seconds: a few steps, tiny datasets, a tiny model. The long runs
(100 demos, the full ``run``) are measured by the CLI and written up in docs/results.md.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import oneact_gym  # noqa: F401 - registers the envs
from oneact_gym.envs.protocol import check_task_env
from oneact_gym.tasks import TASKS

FETCH = {"fetch_push": "OneAct/FetchPush-v0", "fetch_pick_and_place": "OneAct/FetchPickAndPlace-v0"}


def _make(task: str, **kw):
    return gym.make(FETCH[task], **kw)


def test_the_installed_fetch_resets_and_steps():
    """Catches the next mujoco / gymnasium-robotics break (mujoco >= 3.12 fails at reset with
    gymnasium-robotics 1.4.2): both wrapped envs must reset, step and report a goal distance."""
    from oneact_gym.envs.fetch import fetch_backend

    assert fetch_backend().startswith("gymnasium-robotics ")
    for task in FETCH:
        env = _make(task)
        obs, info = env.reset(seed=0)
        for _ in range(3):
            obs, _, _, _, info = env.step(np.r_[obs["state"][:3], 0.05])
        assert np.isfinite(obs["state"]).all() and info["goal_distance"] > 0
        env.close()


@pytest.mark.parametrize("task", sorted(FETCH))
@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_check_env_and_check_task_env(task, obs_mode):
    from gymnasium.utils.env_checker import check_env

    env = _make(task, obs_mode=obs_mode, image_size=32)
    check_task_env(env)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    if obs_mode == "pixels":
        assert set(obs["pixels"]) == {"wrist", "iso"}
        assert all(img.shape == (32, 32, 3) and img.std() > 0 for img in obs["pixels"].values())
    env.close()


def test_same_seed_same_scene_and_placement_by_options():
    env = _make("fetch_pick_and_place")
    a, _ = env.reset(seed=11)
    for _ in range(5):
        env.step(env.action_space.sample())
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(a["scene"], b["scene"])
    np.testing.assert_array_equal(a["state"], b["state"])
    c, _ = env.reset(seed=12)
    assert not np.array_equal(a["scene"], c["scene"])
    place = {"object": [1.25, 0.70, 0.42489], "target": [1.40, 0.82, 0.55]}
    obs, _ = env.reset(seed=3, options=place)
    np.testing.assert_allclose(obs["scene"], np.r_[place["object"], place["target"]], atol=1e-4)
    with pytest.raises(ValueError, match="not bodies"):
        env.reset(options={"block": [1.3, 0.7, 0.42]})
    env.close()


def test_absolute_targets_through_the_proportional_controller():
    env = _make("fetch_pick_and_place", k_pos=15.0)
    obs, _ = env.reset(seed=2)
    goal = obs["state"][:3] + np.array([0.12, -0.05, 0.04])
    prev = obs["state"][:3]
    for _ in range(25):
        obs, _, _, _, _ = env.step(np.r_[goal, 0.08])
        # Fetch moves its mocap by at most 0.05 m per step (u clipped to [-1, 1])
        assert np.linalg.norm(obs["state"][:3] - prev) < 0.05 * np.sqrt(3) + 1e-3
        prev = obs["state"][:3]
    assert np.linalg.norm(obs["state"][:3] - goal) < 0.01
    assert 0.07 < obs["state"][3] < 0.09  # the fingers settle at the commanded width
    env.close()
    push = _make("fetch_push")
    obs, _ = push.reset(seed=2)
    for _ in range(5):
        obs, _, _, _, _ = push.step(np.r_[obs["state"][:3], 0.08])
    assert obs["state"][3] < 0.005  # FetchPush's gripper stays blocked (closed)
    push.close()


def test_success_is_fetchs_own_is_success():
    env = _make("fetch_push", terminate_on_success=True)
    obs, _ = env.reset(
        seed=0, options={"object": [1.30, 0.75, 0.42489], "target": [1.32, 0.75, 0.42489]}
    )
    base = env.unwrapped
    assert base.is_success() and obs["scene"][3] == pytest.approx(1.32, abs=1e-6)
    _, reward, terminated, _, info = env.step(np.r_[obs["state"][:3], 0.0])
    assert info["is_success"] and terminated and reward == 0.0
    d = base.goal_distances()[0]
    assert bool(base.fetch._is_success(base.body_positions()["object"], base.fetch.goal))
    assert d < TASKS["fetch_push"].success_threshold_m == base.fetch.distance_threshold
    env.close()


def test_bundled_fetch_demos_replay_and_generate(tmp_path):
    from oneact_gym.wrappers import DemoAugmentationEnv

    from oneact_gym.data.episodes import read_meta
    from oneact_gym.demo.value import bundled_demo

    for task in FETCH:
        demo = bundled_demo(task)
        assert demo.task == task and [a.body for a in demo.anchors] == ["object", "target"]
    aug = DemoAugmentationEnv(
        _make("fetch_pick_and_place", terminate_on_success=False),
        bundled_demo("fetch_pick_and_place"),
    )
    report = aug.generate(2, tmp_path / "pp", seed=0, max_attempts=6, progress_bar=False)
    aug.close()
    assert report.n_episodes == 2
    assert read_meta(tmp_path / "pp")["task"] == "fetch_pick_and_place"


def test_fetch_cameras_record_both_views(tmp_path):
    from oneact_gym.wrappers import DemoAugmentationEnv

    from oneact_gym.demo.value import bundled_demo

    env = _make("fetch_push", obs_mode="both", image_size=32, terminate_on_success=False)
    aug = DemoAugmentationEnv(env, bundled_demo("fetch_push"))
    _, _, episode = aug.replay(seed=4)
    aug.close()
    assert set(episode.images) == {"wrist", "iso"}
    assert episode.images["wrist"].shape == (50, 32, 32, 3)
    assert not np.array_equal(episode.images["wrist"][0], episode.images["wrist"][-1])


def test_train_ensemble_evaluate_with_video_on_fetch(tmp_path):
    pytest.importorskip("torch")
    from act_helpers import TINY
    from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper

    from oneact_gym.demo.value import bundled_demo
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy

    aug = DemoAugmentationEnv(
        _make("fetch_pick_and_place", terminate_on_success=False),
        bundled_demo("fetch_pick_and_place"),
    )
    aug.generate(3, tmp_path / "data", seed=0, max_attempts=8, progress_bar=False)
    aug.close()
    policy = ActionChunkPolicy.from_dataset(tmp_path / "data", preset="cpu", device="cpu", **TINY)
    policy.learn(tmp_path / "data", total_steps=5, progress_bar=False, tensorboard_log=None)
    wrapper = TemporalEnsembleWrapper(policy, mode="adaptive+reset")
    result = evaluate_success(
        wrapper,
        "OneAct/FetchPickAndPlace-v0",
        n_episodes=2,
        seed=200_000,
        max_steps=6,
        video_dir=tmp_path / "videos",
        n_video_episodes=1,
    )
    assert result.n_episodes == 2
    assert any((tmp_path / "videos").iterdir())
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    assert sb3
    venv = DummyVecEnv([lambda: gym.make("OneAct/FetchPickAndPlace-v0", max_episode_steps=4)])
    _, lengths = evaluate_policy(
        TemporalEnsembleWrapper(policy, mode="none"),
        venv,
        n_eval_episodes=2,
        return_episode_rewards=True,
    )
    assert lengths == [4, 4]
    venv.close()


def test_camera_images_then_torch_optim_in_one_process_does_not_crash():
    """Mesa's llvmpipe (EGL without a GPU) and triton each load an LLVM; triton loaded second
    segfaulted (measured). The renderer loads triton first; the child must exit cleanly and must
    not find MUJOCO_GL written into its environment by the parent's env module."""
    import os
    import subprocess
    import sys

    code = (
        "import os, gymnasium as gym, oneact_gym\n"
        "e = gym.make('OneAct/FetchPush-v0', obs_mode='pixels', image_size=16)\n"
        "e.reset(seed=0)\n"
        "import torch\n"
        "torch.optim.AdamW(torch.nn.Linear(2, 2).parameters())\n"
        "e.close()\n"
        "print('MUJOCO_GL' in os.environ)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-1500:]
    assert r.stdout.strip().splitlines()[-1] == "False"


def test_cameras_leave_the_physics_and_look_at_the_table():
    """Rendering must not change the simulation (gymnasium-robotics' own marker update runs
    mj_forward between steps), and the cameras' free-camera target must really be set (mujoco
    2.3.x under numpy 2 hands out MjvCamera.lookat with stride 0)."""
    from oneact_gym.envs.mujoco_render import struct_vector

    def roll(obs_mode):
        env = gym.make("OneAct/FetchPush-v0", obs_mode=obs_mode, image_size=32)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        states = []
        for _ in range(12):
            target = np.concatenate([obs["state"][:3] + rng.normal(0, 0.02, 3), [0.0]])
            obs, *_ = env.step(target.astype(np.float32))
            states.append(obs["state"].copy())
        env.close()
        return np.array(states), obs.get("pixels")

    headless, _ = roll("state")
    with_cameras, pixels = roll("both")
    np.testing.assert_array_equal(headless, with_cameras)
    assert all(img.std() > 10 for img in pixels.values())  # not a blank view
    import mujoco

    cam = mujoco.MjvCamera()
    struct_vector(cam.lookat)[:] = (1.0, 2.0, 3.0)
    np.testing.assert_array_equal(struct_vector(cam.lookat), [1.0, 2.0, 3.0])
