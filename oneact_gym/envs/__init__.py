"""Environments: the simulated Panda tasks (and, in ``franka``, the hardware env).

``import oneact_gym`` registers ``OneAct/Push-v0``, ``OneAct/PickAndPlace-v0`` and
``OneAct/Stack-v0`` with gymnasium; each takes :class:`OneActTaskEnv`'s keyword arguments.
"""

from __future__ import annotations

import gymnasium as gym

from oneact_gym.envs.controller import ProportionalController
from oneact_gym.envs.tasks import TASKS, OneActTaskEnv, TaskSpec

__all__ = [
    "ENV_IDS",
    "FRANKA_SIMULATED_ID",
    "FrankaEnv",
    "OneActTaskEnv",
    "ProportionalController",
    "TASKS",
    "TaskSpec",
    "register_envs",
]

#: task name -> registered gymnasium id
ENV_IDS = {
    "push": "OneAct/Push-v0",
    "pick_and_place": "OneAct/PickAndPlace-v0",
    "stack": "OneAct/Stack-v0",
}

#: the hardware env on its simulated backend (kwargs: ``task``, ``obs_mode``, ...)
FRANKA_SIMULATED_ID = "OneAct/FrankaSimulated-v0"


def __getattr__(name: str):
    # FrankaEnv is imported on first use only (it never imports panda-py itself either)
    if name == "FrankaEnv":
        from oneact_gym.envs.franka import FrankaEnv

        return FrankaEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register_envs() -> None:
    """Register the OneAct ids with gymnasium (idempotent)."""
    for task, env_id in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="oneact_gym.envs.tasks:OneActTaskEnv",
            kwargs={"task": task},
            max_episode_steps=TASKS[task].max_episode_steps,
        )
    if FRANKA_SIMULATED_ID not in gym.registry:
        gym.register(
            id=FRANKA_SIMULATED_ID,
            entry_point="oneact_gym.envs.franka:make_simulated",
            kwargs={"task": "push", "obs_mode": "state"},
        )
