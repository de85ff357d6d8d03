"""Shared fixtures: small envs and datasets built with the real simulator."""

from __future__ import annotations

import os

# the tests' models are tiny: one training thread each (a default of 2 would only add OpenMP
# overhead and oversubscribe the 2-core CI machine when tests start processes side by side);
# set before torch loads, and inherited by the commands the tests start
os.environ.setdefault("OMP_NUM_THREADS", "1")
# Ray starts its workers at niceness 15: beside the other pytest worker (pytest-xdist, -n auto)
# they would get almost no CPU and the Ray tests would take minutes instead of seconds
os.environ.setdefault("RAY_worker_niceness", "0")

import gymnasium as gym  # noqa: E402
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym


@pytest.fixture(scope="session")
def push_dataset(tmp_path_factory):
    """Six accepted push episodes (state + both cameras at 32 px), generated once per session."""
    out = tmp_path_factory.mktemp("push_ds")
    env = gym.make("OneAct/Push-v0", obs_mode="both", image_size=32)
    aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo("push"))
    report = aug.generate(6, out, seed=0, progress_bar=False)
    aug.close()
    assert report.n_episodes == 6
    return out
