"""evaluate_success: seeded, batched rollouts; Wilson intervals; diagnostics; video; TensorBoard."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from oneact_gym.wrappers import TemporalEnsembleWrapper

import oneact_gym  # noqa: F401
from oneact_gym.evaluation import (
    EvalResult,
    evaluate_success,
    log_to_tensorboard,
    stack_observations,
    wilson_interval,
)

ROOT = Path(__file__).resolve().parents[1]


def _chunker_class():
    path = ROOT / "examples" / "wrap_custom_chunk_policy.py"
    spec = importlib.util.spec_from_file_location("wrap_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ScriptedPushChunker


ScriptedPushChunker = _chunker_class()


class HoldStill:
    """A plain SB3-style policy: command the current EE position (never succeeds)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        s = np.asarray(observation["state"])
        return s.copy(), state


def test_wilson_known_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-3)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-3)
    lo, hi = wilson_interval(5, 10)
    assert lo + hi == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


@given(n=st.integers(1, 500), data=st.data())
def test_wilson_contains_point_estimate(n, data):
    k = data.draw(st.integers(0, n))
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_stack_observations_nested():
    obs = [{"state": np.zeros(4), "pixels": {"wrist": np.zeros((2, 2, 3))}} for _ in range(3)]
    batch = stack_observations(obs)
    assert batch["state"].shape == (3, 4) and batch["pixels"]["wrist"].shape == (3, 2, 2, 3)


def test_outcomes_do_not_depend_on_n_envs():
    def run(n_envs):
        pol = TemporalEnsembleWrapper(ScriptedPushChunker(), mode="adaptive+reset")
        return evaluate_success(pol, "OneAct/Push-v0", 4, seed=7, n_envs=n_envs, max_steps=60)

    a, b = run(1), run(3)
    assert a.seeds == b.seeds == [7, 8, 9, 10]
    assert a.successes == b.successes
    assert a.episode_lengths == b.episode_lengths
    assert a.resets_per_episode == b.resets_per_episode
    assert len(a.mean_k_position) == 4
    assert 0.0 <= a.success_rate <= 1.0
    assert a.ci95[0] <= a.success_rate <= a.ci95[1]


def test_scripted_chunker_succeeds_and_episode_ends_on_success():
    pol = TemporalEnsembleWrapper(ScriptedPushChunker(), mode="none")
    r = evaluate_success(pol, "OneAct/Push-v0", 2, seed=0, n_envs=2)
    assert r.n_successes == 2
    assert max(r.episode_lengths) < 100  # terminate_on_success ended them early


def test_plain_policy_without_diagnostics_and_max_steps():
    r = evaluate_success(HoldStill(), "OneAct/Push-v0", 3, seed=0, n_envs=2, max_steps=5)
    assert r.success_rate == 0.0 and r.episode_lengths == [5, 5, 5]
    assert r.resets_per_episode == [] and np.isnan(r.mean_resets)
    d = r.to_dict()
    assert d["mean_resets"] is None
    back = EvalResult.from_dict(d)
    assert back.successes == r.successes and back.ci95 == r.ci95


def test_accepts_env_instance_factory_and_sync_vector_env():
    env = gym.make("OneAct/Push-v0", terminate_on_success=True)
    r = evaluate_success(HoldStill(), env, 1, seed=0, max_steps=3)
    assert r.episode_lengths == [3]
    with pytest.raises(ValueError, match="factory"):
        evaluate_success(HoldStill(), env, 2, n_envs=2)
    env.close()
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("OneAct/Push-v0") for _ in range(2)])
    r = evaluate_success(HoldStill(), vec, 3, seed=0, max_steps=3)
    assert r.episode_lengths == [3, 3, 3]
    vec.close()
    with pytest.raises(TypeError, match="predict"):
        evaluate_success(object(), "OneAct/Push-v0", 1)


def test_video_has_both_cameras_side_by_side(tmp_path):
    import cv2

    pol = TemporalEnsembleWrapper(ScriptedPushChunker(), mode="fixed")
    r = evaluate_success(
        pol,
        "OneAct/Push-v0",
        2,
        seed=0,
        n_envs=2,
        max_steps=4,
        env_kwargs={"image_size": 32},
        video_dir=tmp_path,
        n_video_episodes=1,
    )
    assert r.videos == [str(tmp_path / "episode_0.mp4")]
    cap = cv2.VideoCapture(r.videos[0])
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape[1] == 2 * frame.shape[0]


def test_tensorboard_tags(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    pol = TemporalEnsembleWrapper(ScriptedPushChunker(), mode="adaptive+reset")
    evaluate_success(
        pol, "OneAct/Push-v0", 2, seed=0, n_envs=2, max_steps=20, tensorboard_log=tmp_path
    )
    runs = list(tmp_path.iterdir())
    assert [p.name for p in runs] == ["eval_1"]
    ea = EventAccumulator(str(runs[0]))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    assert {"eval/success_rate", "eval/episode_length", "ensemble/resets"} <= tags
    assert "ensemble/k_position" in tags
    assert {"smoothness/jerk_rms", "smoothness/atv", "smoothness/max_step_m"} <= tags
    r = EvalResult(1.0, 1, 1, (0.2, 1.0), [True], [10], [0])
    log_to_tensorboard(r, tmp_path, "eval", step=5)
    assert (tmp_path / "eval_2").is_dir()


def test_more_envs_than_episodes_and_one_episode_summary():
    envs = [gym.make("OneAct/Push-v0", terminate_on_success=True) for _ in range(3)]
    try:
        r = evaluate_success(HoldStill(), envs, 1, seed=0, max_steps=3)
    finally:
        for e in envs:
            e.close()
    assert r.episode_lengths == [3] and r.seeds == [0]
    assert "over 1 episode," in r.summary()
    with pytest.raises(ValueError, match="n_video_episodes"):
        evaluate_success(HoldStill(), "OneAct/Push-v0", 1, n_video_episodes=-1)
