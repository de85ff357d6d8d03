"""Bring your own env (#11): an env defined only in this file goes through the whole pipeline,
and an env that misses a piece of the protocol is refused in one line per piece."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from oneact_gym import TaskSpec, check_task_env, register_task
from oneact_gym.envs.controller import ProportionalController
from oneact_gym.envs.protocol import TaskEnvError
from oneact_gym.envs.spaces import observation_space

NAME, ENV_ID = "magnet_carry_test", "TestOnly/MagnetCarry-v0"


class MagnetCarryEnv(gym.Env):
    """A point hand with a magnet: it picks up a puck it touches with closed fingers and
    drops it when they open. Table top at z = 0, metres, 0.04 s steps."""

    obs_mode, cameras, image_size = "state", (), 0
    control_period_s = 0.04
    supports_worker_processes = True
    default_success_fn = None

    def __init__(self, task: str = NAME, k_pos: float = 15.0, terminate_on_success: bool = True):
        from oneact_gym.tasks import get_task

        self.task_spec = get_task(task)
        self.controller = ProportionalController(k_pos=k_pos, k_grip=3.0)
        self.terminate_on_success = terminate_on_success
        self.observation_space = observation_space(scene_dim=self.task_spec.scene_dim)
        self.action_space = gym.spaces.Box(
            np.array([-0.3, -0.3, 0.0, 0.0], np.float32),
            np.array([0.3, 0.3, 0.3, 0.08], np.float32),
        )
        self.ee, self.width, self.puck, self.goal, self.held = (np.zeros(3), 0.08, None, None, 0)

    def body_positions(self):
        return {"ee": self.ee.copy(), "object": self.puck.copy(), "target": self.goal.copy()}

    def goal_distances(self):
        return np.array([np.linalg.norm(self.puck - self.goal)])

    def finger_width(self):
        return float(self.width)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.puck = np.r_[self.np_random.uniform(-0.15, 0.0, 2), 0.02]
        self.goal = np.r_[self.np_random.uniform(0.05, 0.15, 2), 0.02]
        placed = self.task_spec.check_placement(options or {})
        self.puck, self.goal = placed.get("object", self.puck), placed.get("target", self.goal)
        self.ee, self.width, self.held = np.array([0.0, 0.0, 0.15]), 0.08, False
        return self._obs(), {"is_success": self._success()}

    def step(self, action):
        target = np.clip(action, self.action_space.low, self.action_space.high)
        u = self.controller.command(target, self.ee, self.width)
        self.ee = self.ee + 0.05 * u[:3]
        self.width = float(np.clip(self.width + 0.2 * u[3], 0.0, 0.08))
        self.held = (self.width < 0.045 and np.linalg.norm(self.ee - self.puck) < 0.02) or (
            self.held and self.width <= 0.05
        )
        self.puck = self.ee.copy() if self.held else np.r_[self.puck[:2], 0.02]
        ok = self._success()
        return self._obs(), float(ok) - 1.0, ok and self.terminate_on_success, False, {
            "is_success": ok
        }  # fmt: skip

    def _success(self):
        return bool(self.goal_distances()[0] < self.task_spec.success_threshold_m)

    def _obs(self):
        return {
            "state": np.r_[self.ee, self.width].astype(np.float32),
            "scene": self.task_spec.scene_vector(self.body_positions()),
        }


@pytest.fixture
def magnet_task():
    """Register the test-only task, and take it out of both registries afterwards."""
    from oneact_gym.tasks import ENV_IDS, TASKS

    spec = register_task(
        TaskSpec(
            name=NAME,
            env_id=ENV_ID,
            entry_point=f"{__name__}:MagnetCarryEnv",
            bodies=("object", "target"),
            objects=("object",),
            goals=("target",),
            success_threshold_m=0.03,
            record_steps=40,
            max_episode_steps=60,
        ),
        replace=True,
    )
    yield spec
    TASKS.pop(NAME, None)
    ENV_IDS.pop(NAME, None)
    gym.registry.pop(ENV_ID, None)


def _demo(env):
    from oneact_gym.demo.recording import DemoRecorder

    rec = DemoRecorder(env, source="test straight lines")
    rec.start(seed=0, options={"object": [-0.1, -0.05, 0.02], "target": [0.1, 0.08, 0.02]})
    base = env.unwrapped

    def go(goal, width, n):
        start = base.body_positions()["ee"]
        for tau in np.linspace(0, 1, n + 1)[1:]:
            rec.step(start + (np.asarray(goal, dtype=float) - start) * tau, width)

    puck, goal = base.puck.copy(), base.goal.copy()
    go(puck + [0, 0, 0.05], 0.08, 20)
    go(puck, 0.08, 10)
    rec.mark_anchor("object")
    go(puck, 0.0, 8)
    go(goal + [0, 0, 0.04], 0.0, 25)
    go(goal, 0.0, 10)
    rec.mark_anchor("target")
    go(goal, 0.08, 8)
    return rec.finish()


def test_an_env_from_this_file_through_augment_train_evaluate(magnet_task, tmp_path):
    from act_helpers import TINY
    from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper

    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy

    env = gym.make(ENV_ID, terminate_on_success=False)
    check_task_env(env)
    demo = _demo(env)
    assert demo.task == NAME and [a.body for a in demo.anchors] == ["object", "target"]
    aug = DemoAugmentationEnv(env, demo)
    report = aug.generate(4, tmp_path / "data", seed=0, max_attempts=12, progress_bar=False)
    assert report.n_episodes == 4 and report.acceptance_rate > 0.3
    policy = ActionChunkPolicy.from_dataset(tmp_path / "data", preset="cpu", device="cpu", **TINY)
    policy.learn(tmp_path / "data", total_steps=10, progress_bar=False, tensorboard_log=None)
    result = evaluate_success(
        TemporalEnsembleWrapper(policy, mode="adaptive+reset"), ENV_ID, n_episodes=3, seed=7
    )
    assert result.n_episodes == 3 and len(result.episode_lengths) == 3
    assert all(1 <= n <= magnet_task.max_episode_steps for n in result.episode_lengths)
    aug.close()


class _NoGoalDistances(MagnetCarryEnv):
    goal_distances = None  # the piece this env misses


def test_an_env_missing_a_piece_is_refused_in_one_line(magnet_task):
    from oneact_gym.wrappers import DemoAugmentationEnv

    from oneact_gym.demo.value import bundled_demo

    env = _NoGoalDistances()
    with pytest.raises(TaskEnvError) as caught:
        check_task_env(env)
    lines = str(caught.value).splitlines()[1:]
    assert lines == ["  _NoGoalDistances has no method goal_distances() -> per-object goal "
                     "distances in metres, or None"]  # fmt: skip
    with pytest.raises(TaskEnvError, match="has no method goal_distances") as refused:
        DemoAugmentationEnv(env, bundled_demo("push"))
    assert str(refused.value) == str(caught.value)

    class Bare(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (3,))
        action_space = gym.spaces.Box(-1, 1, (2,))

    problems = str(pytest.raises(TaskEnvError, check_task_env, Bare()).value).splitlines()[1:]
    assert any("'task_spec'" in p for p in problems) and any("Box of shape (4,)" in p for p in
                                                                 problems)  # fmt: skip
    assert len(problems) == len(set(problems)) >= 10  # one line per missing piece


def test_the_custom_env_example_runs(tmp_path):
    script = Path(__file__).resolve().parents[1] / "examples" / "custom_env.py"
    r = subprocess.run(
        [sys.executable, str(script), "--demos", "3", "--steps", "2", "--episodes", "2"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "3 episodes in" in r.stdout and "adaptive+reset:" in r.stdout
