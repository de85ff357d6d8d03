"""Your own task in the CLI (issue 27, 1): ``--import`` and the ``oneact_gym.tasks`` entry
points reach every command and its worker processes; the constructor contract is checked;
``check_task_env(deep=True)`` steps the env; a wrapper's members are explained, not ignored."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from oneact_gym import check_task_env
from oneact_gym.envs.protocol import TaskEnvError, check_task_constructor, task_env_problems
from oneact_gym.envs.task_check import deep_problems

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "custom_env.py"
OG = [sys.executable, "-m", "oneact_gym"]
#: a module of the user's that registers the example's task when imported
PLUGIN = f"import sys\nsys.path.insert(0, {str(EXAMPLE.parent)!r})\nimport custom_env  # noqa\n"


def _example():
    """examples/custom_env.py, imported as a module (which registers ``point_carry``)."""
    spec = importlib.util.spec_from_file_location("custom_env_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["custom_env_example"] = mod
    spec.loader.exec_module(mod)
    return mod


def _unregister(*names: str) -> None:
    """Take tasks registered by this module out again (other test modules list the registry)."""
    from oneact_gym.tasks import ENV_IDS, TASKS

    for name in names:
        spec = TASKS.pop(name, None)
        ENV_IDS.pop(name, None)
        if spec is not None:
            gym.registry.pop(spec.env_id, None)


ex = _example()
_unregister("point_carry")  # importing registered it; registered again while these tests run


@pytest.fixture(scope="module", autouse=True)
def point_carry_registered():
    ex.register()
    yield
    _unregister("point_carry", "no_kwargs_carry")


def _cli(*args: str, cwd: Path, env: dict | None = None, timeout: float = 300):
    return subprocess.run(
        [*OG, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
        env={**os.environ, **(env or {})},
    )  # fmt: skip


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("demo")
    env = gym.make(ex.SPEC.env_id, terminate_on_success=False)
    try:
        return Path(ex.record_demo(env).save(folder / "point_carry.json"))
    finally:
        env.close()


# ---------------------------------------------------------------------- the CLI
def test_import_takes_a_users_task_through_run_with_worker_processes(demo_file, tmp_path):
    args = ["run", "--task", "point_carry", "--demo", str(demo_file), "--demos", "4",
            "--steps", "3", "--episodes", "2", "--modes", "none,adaptive+reset",
            "--workers", "2", "--no-progress", "--out", str(tmp_path / "R")]  # fmt: skip
    r = _cli("--import", str(EXAMPLE), *args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2 workers" in r.stdout, r.stdout  # the spawned workers imported the module too
    data = json.loads((tmp_path / "R" / "results.json").read_text())
    assert data["task"] == "point_carry" and set(data["modes"]) == {"none", "adaptive+reset"}
    # without --import the task is unknown, on one line that says how to add it
    r = _cli(*args[:-1], str(tmp_path / "R2"), cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "unknown task 'point_carry'" in r.stderr and "--import MODULE" in r.stderr


def test_import_of_a_module_on_the_path_and_a_broken_one(tmp_path):
    (tmp_path / "my_tasks.py").write_text(PLUGIN)
    r = _cli("--import", "my_tasks", "augment", "--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "point_carry" in r.stdout  # --task's choices list the user's task
    (tmp_path / "broken.py").write_text("raise RuntimeError('no robot here')\n")
    r = _cli("--import", "broken", "augment", "--task", "push", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "oneact-gym: error: --import broken: RuntimeError: no robot here"
    ]


def test_an_entry_point_registers_a_task_for_every_command(demo_file, tmp_path):
    """A package installed with ``[project.entry-points."oneact_gym.tasks"]``: here a real
    ``.dist-info`` folder on ``PYTHONPATH``, as pip would write it."""
    site = tmp_path / "site"
    (site / "carry_plugin-0.1.dist-info").mkdir(parents=True)
    (site / "carry_plugin-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: carry-plugin\nVersion: 0.1\n"
    )
    (site / "carry_plugin-0.1.dist-info" / "entry_points.txt").write_text(
        "[oneact_gym.tasks]\ncarry = carry_plugin\n"
    )
    (site / "carry_plugin.py").write_text(PLUGIN)
    env = {"PYTHONPATH": str(site)}
    out = tmp_path / "D"
    r = _cli("augment", "--task", "point_carry", "--demo", str(demo_file), "--demos", "2",
             "--no-progress", "--out", str(out), cwd=tmp_path, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((out / "meta.json").read_text())["task"] == "point_carry"
    # a broken plugin is named with its package, on one line
    (site / "carry_plugin.py").write_text("import not_a_module_anywhere\n")
    r = _cli("augment", "--task", "push", "--demos", "1", "--out", str(tmp_path / "E"),
             cwd=tmp_path, env=env)  # fmt: skip
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "entry point carry = carry_plugin" in r.stderr and "carry-plugin" in r.stderr


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed")
def test_import_reaches_ray_tasks(demo_file, tmp_path):
    out = tmp_path / "D"
    r = _cli("--import", str(EXAMPLE), "augment", "--task", "point_carry", "--demo",
             str(demo_file), "--demos", "3", "--backend", "ray", "--workers", "2",
             "--no-progress", "--out", str(out), cwd=tmp_path, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert len(list(out.glob("episode_*.hdf5"))) == 3


# ---------------------------------------------------------------------- the constructor
def test_a_constructor_without_the_commands_arguments_is_one_line():
    import dataclasses

    from oneact_gym import register_task

    class NoKwargsEnv(ex.PointCarryEnv):
        def __init__(self, task: str = "no_kwargs_carry", terminate_on_success: bool = True):
            super().__init__(task=task, terminate_on_success=terminate_on_success)

    sys.modules[__name__].NoKwargsEnv = NoKwargsEnv  # importable as this module's attribute
    register_task(
        dataclasses.replace(
            ex.SPEC, name="no_kwargs_carry", env_id="TestOnly/NoKwargs-v0",
            entry_point=f"{__name__}:NoKwargsEnv",
        ),
        replace=True,
    )  # fmt: skip
    with pytest.raises(TaskEnvError) as info:
        check_task_constructor("no_kwargs_carry")
    msg = str(info.value)
    assert "\n" not in msg and "takes no obs_mode, image_size, k_pos" in msg
    assert "gym.make(id, obs_mode=..., image_size=..., terminate_on_success=..., k_pos=...)" in msg
    check_task_constructor("point_carry")  # the example takes them all
    check_task_constructor("push")


# ---------------------------------------------------------------------- deep=True
class _Drifting(ex.PointCarryEnv):
    """Forgets to reset a hidden state: its hand drifts more with every episode."""

    episodes = 0

    def reset(self, *, seed=None, options=None):
        type(self).episodes += 1
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self._ee = self._ee + 1e-4 * type(self).episodes
        return super().step(action)


class _IgnoresOptions(ex.PointCarryEnv):
    def reset(self, *, seed=None, options=None):
        return super().reset(seed=seed)


class _NoSuccessInfo(ex.PointCarryEnv):
    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        return obs, r, term, trunc, {}


def test_deep_check_passes_our_envs_and_the_example():
    for env_id in ("OneAct/Push-v0", ex.SPEC.env_id):
        env = gym.make(env_id, terminate_on_success=False)
        try:
            check_task_env(env, deep=True)
        finally:
            env.close()


@pytest.mark.parametrize(
    "cls, expect",
    [
        (_Drifting, "mm apart once another episode (seed 11) ran in between"),
        (_IgnoresOptions, "reset must place each body named in options"),
        (_NoSuccessInfo, "returned no info['is_success']"),
    ],
)
def test_deep_check_catches_what_the_shallow_one_cannot(cls, expect):
    env = gym.wrappers.TimeLimit(cls(), max_episode_steps=100)
    assert task_env_problems(env) == []  # every member is there
    problems = deep_problems(env)
    assert len(problems) == 1 and expect in problems[0], problems
    with pytest.raises(TaskEnvError, match="not a oneact-gym task env"):
        check_task_env(env, deep=True)


def test_a_drift_of_a_few_mm_is_reported_in_mm():
    _Drifting.episodes = 0
    problems = deep_problems(_Drifting())
    gap = float(problems[0].split("trajectories ")[1].split(" mm")[0])
    assert 0.01 < gap < 100.0, problems  # 2e-4 m a step more, partly corrected by the controller


# ---------------------------------------------------------------------- wrappers
class _AddsBodies(gym.Wrapper):
    """A user's adapter that puts a protocol method on the wrapper instead of the env."""

    def body_positions(self):
        return {"ee": np.zeros(3)}


class _Bare(gym.Env):
    observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (4,))})
    action_space = gym.spaces.Box(-1, 1, (4,))


def test_a_wrappers_members_are_explained_not_silently_ignored():
    problems = task_env_problems(_AddsBodies(_Bare()))
    assert all(p.startswith("_Bare (env.unwrapped, inside _AddsBodies) has no") for p in problems)
    (line,) = [p for p in problems if "body_positions" in p]
    assert "the wrapper _AddsBodies has it, but oneact-gym reads the protocol from " in line
    assert "define it on the env class itself" in line
    assert not any("the wrapper" in p for p in problems if "body_positions" not in p)


# ---------------------------------------------------------------------- panda-gym's own env
PANDA_GYM_EXAMPLE = EXAMPLE.parent / "panda_gym_task.py"


@pytest.mark.parametrize("task", ["panda_gym_pnp", "panda_gym_push"])
def test_panda_gyms_own_env_through_oneact_gym_run(task, tmp_path):
    """examples/panda_gym_task.py: PandaPickAndPlace-v3 / PandaPush-v3 (not ours) pass the deep
    check, record a demo, and go through `oneact-gym run` (small size; the defaults' figures
    are in docs/results.md)."""
    demo = tmp_path / f"{task}.json"
    r = subprocess.run(
        [sys.executable, str(PANDA_GYM_EXAMPLE), "--task", task, "--save-demo", str(demo)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    r = _cli("--import", str(PANDA_GYM_EXAMPLE), "run", "--task", task, "--demo", str(demo),
             "--demos", "4", "--steps", "3", "--episodes", "2", "--modes", "none",
             "--no-progress", "--out", str(tmp_path / "R"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    meta = json.loads((tmp_path / "R" / "dataset_meta.json").read_text())
    assert meta["task"] == task and meta["n_episodes"] == 4
    assert json.loads((tmp_path / "R" / "results.json").read_text())["modes"]["none"]


def test_panda_gyms_reset_alone_is_caught_by_the_deep_check():
    """What the example's reset adds is needed: panda-gym's own reset keeps the motors' last
    targets and the contact caches, and the deep check reports the drift."""
    spec = importlib.util.spec_from_file_location("panda_gym_task_example", PANDA_GYM_EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["panda_gym_task_example"] = mod
    spec.loader.exec_module(mod)

    class PlainReset(mod.PandaGymTaskEnv):
        def reset(self, *, seed=None, options=None):
            gym.Env.reset(self, seed=seed)
            self.inner.reset(seed=seed)
            return self._obs(), self._info()

    try:
        env = PlainReset(task="panda_gym_pnp")
        problems = deep_problems(env)
        env.close()
        assert any("mm apart once another episode" in p for p in problems), problems
    finally:
        _unregister("panda_gym_pnp", "panda_gym_push")
