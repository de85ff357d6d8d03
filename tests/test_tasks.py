"""The task registry: one registration gives the env id, the CLI choices and the scene layout."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from oneact_gym.tasks import (
    ENV_IDS,
    EVAL_SEED,
    TASKS,
    canonical_task_name,
    get_task,
    register_task,
    task_names,
)


def test_builtin_tasks_are_registered_with_gymnasium():
    assert task_names()[:3] == ("push", "pick_and_place", "stack")
    for name, spec in TASKS.items():
        assert ENV_IDS[name] == spec.env_id and spec.env_id in gym.registry
        assert gym.registry[spec.env_id].max_episode_steps == spec.max_episode_steps
    assert EVAL_SEED == 200_000


def test_names_are_canonicalised_and_unknown_ones_listed():
    assert canonical_task_name("Pick-And-Place") == "pick_and_place"
    assert get_task("pick and place") is TASKS["pick_and_place"]
    with pytest.raises(ValueError, match=r"unknown task 'fly'.*push"):
        get_task("fly")


def test_scene_vector_follows_the_body_order():
    spec = TASKS["stack"]
    pos = {b: np.full(3, i, dtype=np.float64) for i, b in enumerate(reversed(spec.bodies))}
    vec = spec.scene_vector(pos)
    assert vec.dtype == np.float32 and vec.shape == (spec.scene_dim,) == (12,)
    assert vec.reshape(4, 3)[:, 0].tolist() == [3.0, 2.0, 1.0, 0.0]
    with pytest.raises(KeyError, match="object1"):
        spec.scene_vector({"target1": np.zeros(3)})


def test_env_scene_matches_the_registry_layout():
    env = gym.make("OneAct/Stack-v0")
    obs, _ = env.reset(seed=3)
    base = env.unwrapped
    assert np.array_equal(obs["scene"], base.task_spec.scene_vector(base.body_positions()))
    env.close()


def test_invalid_specs_and_duplicates_are_refused():
    push = TASKS["push"]
    with pytest.raises(ValueError, match="not bodies"):
        dataclasses.replace(push, name="bad", objects=("cup",))
    with pytest.raises(ValueError, match="module:callable"):
        dataclasses.replace(push, name="bad", entry_point="no_colon")
    with pytest.raises(ValueError, match="already registered"):
        register_task(push)
    with pytest.raises(ValueError, match="already the id of task 'push'"):
        register_task(dataclasses.replace(push, name="push_again"))


def test_a_user_task_is_one_registration():
    spec = dataclasses.replace(
        TASKS["push"], name="user_push", env_id="UserTask/Push-v0", bundled_demo=None
    )
    try:
        register_task(spec)
        assert "user_push" in task_names() and ENV_IDS["user_push"] == "UserTask/Push-v0"
        # the Panda env builds only its own tasks and says so
        with pytest.raises(ValueError, match="OneActTaskEnv builds"):
            gym.make("UserTask/Push-v0")
    finally:
        TASKS.pop("user_push", None)
        ENV_IDS.pop("user_push", None)
        gym.registry.pop("UserTask/Push-v0", None)


def test_default_training_steps_scale_per_task():
    from oneact_gym.experiments.run import RunConfig
    from oneact_gym.policies.config import PRESET_DEFAULT_STEPS

    cpu = PRESET_DEFAULT_STEPS["cpu"]
    assert get_task("fetch_push").default_train_steps(2000) == 4000
    assert get_task("push").default_train_steps(2000) == 2000
    assert RunConfig(task="fetch_push").steps == 2 * cpu
    assert RunConfig(task="fetch_push", steps=10).steps == 10
    assert RunConfig(task="fetch_pick_and_place").steps == cpu
    with pytest.raises(ValueError, match="train_steps_scale must be > 0"):
        dataclasses.replace(get_task("push"), train_steps_scale=0)


def test_a_task_s_own_steps_per_preset_win_over_the_scale():
    """stack names its measured steps for the cpu presets: ``run``, ``train`` and ``bench``
    (PRESET_BENCH_STEPS) train what it names; other presets keep default x scale."""
    from oneact_gym.experiments.bench.grid import PRESET_BENCH_STEPS
    from oneact_gym.experiments.run import RunConfig
    from oneact_gym.policies.config import PRESET_DEFAULT_STEPS

    stack = get_task("stack")
    assert stack.default_train_steps(750, "cpu") == 3000
    assert stack.default_train_steps(25000, "paper") == 25000
    assert stack.default_train_steps(750) == 750  # no preset named: the scale
    assert RunConfig(task="stack").steps == 3000
    assert RunConfig(task="push").steps == PRESET_DEFAULT_STEPS["cpu"]
    assert PRESET_BENCH_STEPS["cpu"]["stack"] == RunConfig(task="stack").steps
    assert PRESET_BENCH_STEPS["cpu-pixels"]["stack"] == stack.train_steps["cpu-pixels"]
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="train_steps must be integers >= 1"):
            dataclasses.replace(get_task("push"), train_steps={"cpu": bad})
