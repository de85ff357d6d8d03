"""Every example script runs at smoke size (the way a new user would start them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script: str, *args: str, cwd: Path, timeout: int = 300) -> str:
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


def test_augment_one_demo(tmp_path):
    out = _run("augment_one_demo.py", "--demos", "2", "--out", "d", cwd=tmp_path)
    assert "2 episodes in d" in out and "validate: 2 valid episodes" in out


def test_train_and_watch(tmp_path):
    out = _run(
        "train_and_watch.py",
        *("--demos", "2", "--data", "d", "--steps", "2", "--episodes", "2", "--max-steps", "5"),
        cwd=tmp_path,
    )
    assert "adaptive+reset:" in out and "tensorboard --logdir" in out
    assert any(p.name.startswith("act_push_") for p in (tmp_path / "runs").iterdir())


def test_wrap_custom_chunk_policy(tmp_path):
    out = _run("wrap_custom_chunk_policy.py", "--episodes", "2", cwd=tmp_path)
    assert "evaluate_success, mode adaptive+reset:" in out


def test_wrap_custom_chunk_policy_with_sb3_evaluate_policy():
    pytest.importorskip("stable_baselines3")
    sys.path.insert(0, str(EXAMPLES))
    try:
        import wrap_custom_chunk_policy as example
    finally:
        sys.path.pop(0)
    import gymnasium as gym
    from oneact_gym.wrappers import TemporalEnsembleWrapper
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make("OneAct/Push-v0", terminate_on_success=True)
    policy = TemporalEnsembleWrapper(example.ScriptedPushChunker(), mode="adaptive+reset")
    rewards, lengths = evaluate_policy(policy, env, n_eval_episodes=2, return_episode_rewards=True)
    env.close()
    assert len(rewards) == 2 and all(1 <= n <= 100 for n in lengths)


def test_small_benchmark(tmp_path):
    out = _run("small_benchmark.py", "--tiny", "--out", "b", cwd=tmp_path)
    assert "# oneact-gym bench" in out
    assert (tmp_path / "b" / "success_vs_demos.png").is_file()
