"""The Panda envs' camera layout: an iso view framed on the workspace, goal markers that do not
look like their objects, and the layout as a dataset identity key."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.augment.generation import DatasetError, check_dataset_matches
from oneact_gym.envs import ENV_IDS
from oneact_gym.envs._quiet import pybullet as p
from oneact_gym.envs.cameras import CAMERAS, GOAL_COLORS, camera_layout


def _pixel(spec, point, size: int) -> tuple[float, float]:
    """Column and row [px] of the world ``point`` [m] in a fixed camera's image."""
    view = np.array(p.computeViewMatrix(spec.eye, spec.target, spec.up)).reshape(4, 4).T
    proj = np.array(p.computeProjectionMatrixFOV(spec.fov_deg, 1.0, spec.near, spec.far))
    clip = proj.reshape(4, 4).T @ view @ np.array([*point, 1.0])
    ndc = clip[:3] / clip[3]
    return (ndc[0] + 1) / 2 * size, (1 - ndc[1]) / 2 * size


def test_iso_view_frames_the_workspace():
    iso = CAMERAS["iso"]
    # panda-gym samples objects and goals in +-0.15 m; +-0.17 m holds a 4 cm block's edges
    table = np.array([_pixel(iso, (x, y, z), 64) for x in (-0.17, 0.17) for y in (-0.17, 0.17)
                      for z in (0.0, 0.04)])  # fmt: skip
    hand = np.array([_pixel(iso, (x, y, 0.25), 64) for x in (-0.15, 0.15) for y in (-0.15, 0.15)])
    for px in (table, hand):
        assert px.min() > 0 and px.max() < 64  # objects, goals and the hand above them in view
    assert np.ptp(table[:, 0]) > 40 and np.ptp(table[:, 1]) > 35  # the first view: 35 x 20 px


@pytest.mark.parametrize("task", ["push", "stack"])
def test_goal_markers_are_drawn_in_their_own_colours(task):
    env = gym.make(ENV_IDS[task], obs_mode="pixels", image_size=64)
    try:
        obs, _ = env.reset(seed=0)
        sim = env.unwrapped.sim
        targets = [b for b in GOAL_COLORS if b in sim._bodies_idx]
        assert targets == (["target1", "target2"] if task == "stack" else ["target"])
        for body in targets:
            rgba = sim.physics_client.getVisualShapeData(sim._bodies_idx[body])[0][7]
            np.testing.assert_allclose(rgba[:3], GOAL_COLORS[body])
            assert 0 < rgba[3] < 1  # still panda-gym's translucent ghost in the GUI
        iso = obs["pixels"]["iso"].astype(int)
        red = (iso[..., 0] > 120) & (iso[..., 1] < 60) & (iso[..., 2] < 60)
        assert red.sum() >= 4  # the goal is a red patch of a few pixels, not the object's green
        # ...and it is where the goal is: the patch's centre within 3 px of the projection
        goal = env.unwrapped.sim.get_base_position(targets[0])
        col, row = _pixel(CAMERAS["iso"], goal, 64)
        rows, cols = np.nonzero(red)
        if task == "push":  # stack's two targets sit on each other: the red one is partly hidden
            assert abs(cols.mean() - col) < 3 and abs(rows.mean() - row) < 3
    finally:
        env.close()


def test_camera_layout_is_a_dataset_identity_key(tmp_path):
    env = gym.make(ENV_IDS["push"], obs_mode="pixels", image_size=32)
    aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo("push"))
    try:
        meta = aug.dataset_meta(0)
        assert meta["camera_layout"] == json.loads(json.dumps(camera_layout(("wrist", "iso"))))
        out = tmp_path / "data"
        out.mkdir()
        old = dict(meta, camera_layout=None)  # a pixel dataset made before the key existed
        (out / "meta.json").write_text(json.dumps(old))
        with pytest.raises(DatasetError, match="camera_layout"):
            check_dataset_matches(out, meta)
        (out / "meta.json").write_text(json.dumps(json.loads(json.dumps(meta))))
        check_dataset_matches(out, meta)  # the same layout read back from JSON matches
    finally:
        aug.close()
    state = DemoAugmentationEnv(gym.make(ENV_IDS["push"]), oneact_gym.bundled_demo("push"))
    try:
        assert state.dataset_meta(0)["camera_layout"] is None  # state datasets: unaffected
    finally:
        state.close()
