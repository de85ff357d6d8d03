"""The coarse arm meshes of the camera envs: same physics as the detailed ones, seeded images."""

from __future__ import annotations

import tempfile

import gymnasium as gym
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.envs import ENV_IDS
from oneact_gym.envs.cameras import coarse_panda_urdf_text, panda_meshes


def _replay(obs_mode: str, meshes: str, seed: int = 3, image_size: int = 32):
    env = gym.make(ENV_IDS["push"], obs_mode=obs_mode, image_size=image_size, robot_meshes=meshes)
    aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo("push"))
    try:
        return aug.replay(seed)
    finally:
        aug.close()


def test_coarse_urdf_swaps_only_the_visual_meshes(tmp_path, monkeypatch):
    text = coarse_panda_urdf_text()
    assert "meshes/visual/" not in text and "package://" not in text
    assert text.count("<collision>") > 0 and "meshes/collision/link6.obj" in text
    # the file PyBullet reads lives only while the arm loads: nothing is left in the temp folder
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    env = gym.make(ENV_IDS["push"], obs_mode="pixels", image_size=32, robot_meshes="coarse")
    env.reset(seed=0)
    env.close()
    assert list(tmp_path.iterdir()) == []


def test_physics_is_the_same_with_either_mesh():
    a = _replay("state", "coarse")
    b = _replay("state", "detailed")
    assert a[0] == b[0] and a[1] == b[1]
    for key in ("qpos", "action", "scene"):
        np.testing.assert_array_equal(getattr(a[2], key), getattr(b[2], key))


def test_coarse_pixel_replays_are_seeded():
    a = _replay("both", "coarse")
    b = _replay("both", "coarse")
    state = _replay("state", "coarse")
    np.testing.assert_array_equal(a[2].qpos, state[2].qpos)  # rendering leaves physics alone
    for cam in ("wrist", "iso"):
        assert a[2].images[cam].shape == (len(a[2].qpos), 32, 32, 3)
        np.testing.assert_array_equal(a[2].images[cam], b[2].images[cam])


def test_detailed_and_coarse_images_differ_and_names_are_checked():
    envs = {
        m: gym.make(ENV_IDS["push"], obs_mode="pixels", image_size=32, robot_meshes=m)
        for m in ("coarse", "detailed")
    }
    try:
        obs = {m: e.reset(seed=0)[0]["pixels"]["iso"] for m, e in envs.items()}
        np.testing.assert_array_equal(
            envs["coarse"].reset(seed=0)[0]["pixels"]["iso"], obs["coarse"]
        )
        assert not np.array_equal(obs["coarse"], obs["detailed"])
        assert envs["coarse"].unwrapped.robot_meshes == "coarse"
    finally:
        for e in envs.values():
            e.close()
    with pytest.raises(ValueError, match="robot_meshes must be one of"):
        with panda_meshes(object(), "smooth"):
            pass
