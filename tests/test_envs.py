"""The Panda tasks: spaces, check_env, seeding, explicit placement, success, cameras."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import oneact_gym  # noqa: F401
from oneact_gym.envs import ENV_IDS, TASKS
from oneact_gym.envs.controller import ProportionalController


@pytest.mark.parametrize("env_id", list(ENV_IDS.values()))
@pytest.mark.parametrize("obs_mode", ["state", "pixels", "both"])
def test_check_env(env_id, obs_mode):
    env = gym.make(env_id, obs_mode=obs_mode, image_size=32)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_registered_horizons():
    assert gym.spec("OneAct/Push-v0").max_episode_steps == 100
    assert gym.spec("OneAct/PickAndPlace-v0").max_episode_steps == 100
    assert gym.spec("OneAct/Stack-v0").max_episode_steps == 200


def test_spaces_and_keys():
    env = gym.make("OneAct/Stack-v0", obs_mode="both", image_size=40)
    obs, info = env.reset(seed=3)
    assert obs["state"].shape == (4,) and obs["state"].dtype == np.float32
    assert obs["scene"].shape == (12,)
    assert set(obs["pixels"]) == {"wrist", "iso"}
    assert obs["pixels"]["iso"].shape == (40, 40, 3) and obs["pixels"]["iso"].dtype == np.uint8
    assert env.action_space.shape == (4,)
    assert "is_success" in info
    env.close()


def test_same_seed_same_scene_and_images():
    a = gym.make("OneAct/Push-v0", obs_mode="both", image_size=32)
    b = gym.make("OneAct/Push-v0", obs_mode="both", image_size=32)
    oa, _ = a.reset(seed=11)
    a.step(a.action_space.sample())
    a.reset(seed=5)
    oa2, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    for o in (oa2, ob):
        np.testing.assert_array_equal(oa["scene"], o["scene"])
        np.testing.assert_array_equal(oa["pixels"]["wrist"], o["pixels"]["wrist"])
        np.testing.assert_array_equal(oa["pixels"]["iso"], o["pixels"]["iso"])
    oc, _ = a.reset(seed=12)
    assert not np.array_equal(oa["scene"], oc["scene"])


def _green(img):
    img = img.astype(int)
    return ((img[..., 1] > 150) & (img[..., 0] < 100) & (img[..., 2] < 100)).mean()


def test_wrist_camera_moves_with_the_hand_iso_does_not():
    env = gym.make("OneAct/Push-v0", obs_mode="pixels", image_size=48, terminate_on_success=False)
    options = {"object": [0.12, 0.12, 0.02], "target": [-0.12, -0.12, 0.02]}
    obs, _ = env.reset(seed=0, options=options)
    far = obs["pixels"]
    for _ in range(25):  # hover 8 cm above the (green) block
        obs, *_ = env.step(np.array([0.12, 0.12, 0.10, 0.08], dtype=np.float32))
    above = obs["pixels"]
    assert _green(above["wrist"]) > _green(far["wrist"]) + 0.02
    # the iso view changes only where the arm moved
    changed = np.abs(above["iso"].astype(int) - far["iso"]).sum(-1) > 0
    assert changed.mean() < 0.5
    env.close()


def test_reset_options_place_bodies_and_success():
    env = gym.make("OneAct/Push-v0")
    obj = [0.05, 0.05, 0.02]
    _, info = env.reset(seed=0, options={"object": obj, "target": [0.07, 0.05, 0.02]})
    pos = env.unwrapped.body_positions()
    np.testing.assert_allclose(pos["object"], obj, atol=2e-3)
    assert info["is_success"]  # 2 cm apart < 5 cm threshold
    _, info = env.reset(seed=0, options={"object": obj, "target": [0.15, -0.1, 0.02]})
    assert not info["is_success"]
    with pytest.raises(ValueError, match="not bodies"):
        env.reset(options={"object1": obj})
    env.close()


def test_controller_tracks_absolute_target_and_gripper():
    env = gym.make("OneAct/Push-v0", terminate_on_success=False)
    env.reset(seed=0)
    target = np.array([0.1, -0.1, 0.15, 0.02], dtype=np.float32)
    for _ in range(40):
        obs, *_ = env.step(target)
    np.testing.assert_allclose(obs["state"][:3], target[:3], atol=5e-3)
    assert abs(obs["state"][3] - 0.02) < 5e-3
    env.close()


def test_actions_clipped_to_workspace_and_nan_rejected():
    env = gym.make("OneAct/Push-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5, -5, 9, 1], dtype=np.float32))
    np.testing.assert_allclose(info["target"], env.unwrapped.action_space.high * [1, -1, 1, 1])
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))
    env.close()


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="obs_mode"):
        gym.make("OneAct/Push-v0", obs_mode="rgb")
    with pytest.raises(ValueError, match="unknown cameras"):
        gym.make("OneAct/Push-v0", obs_mode="pixels", cameras=("top",))
    with pytest.raises(ValueError, match="at least one camera"):
        gym.make("OneAct/Push-v0", obs_mode="pixels", cameras=())
    with pytest.raises(ValueError, match="k_pos"):
        ProportionalController(k_pos=0)


def test_stack_scene_is_at_rest_and_separated():
    env = gym.make("OneAct/Stack-v0")
    for seed in range(5):
        env.reset(seed=seed)
        pos = env.unwrapped.body_positions()
        assert abs(pos["object2"][2] - 0.02) < 2e-3  # on the table, not falling
        np.testing.assert_allclose(pos["target2"] - pos["target1"], [0, 0, 0.04], atol=1e-6)
        assert np.linalg.norm(pos["object1"][:2] - pos["object2"][:2]) >= 0.08
    assert TASKS["stack"].success_threshold_m == 0.04
    env.close()
