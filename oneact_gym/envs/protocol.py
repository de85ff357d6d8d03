"""The task-env protocol: what augmentation, evaluation and the pipeline need from an env.

Any gymnasium env whose ``env.unwrapped`` provides the members of :class:`TaskEnv` works with
:class:`~oneact_gym.wrappers.DemoAugmentationEnv`, :func:`~oneact_gym.evaluation.rollouts.
evaluate_success`, ``oneact-gym run`` and ``bench``. The built-in ones are
:class:`~oneact_gym.envs.panda.OneActTaskEnv` (PyBullet) and :class:`~oneact_gym.envs.franka.
FrankaEnv` (hardware). :func:`check_task_env` says, one line per piece, what an env lacks.

Beyond these members the env keeps the gymnasium contract: ``reset(seed=..., options=...)``
seeds its scene from ``seed`` alone and places bodies from ``options`` (body -> ``[x, y, z]``,
validated by :meth:`~oneact_gym.tasks.TaskSpec.check_placement`); ``step(action)`` takes the
absolute target of :mod:`oneact_gym.envs.spaces`; ``info["is_success"]`` says whether every
object is within the task's threshold of its goal; ``step`` keeps working after a step that
returned ``terminated=True`` (augmentation records a whole plan and ignores ``terminated``,
rather than switching the env's ``terminate_on_success`` off). Worker processes of augmentation
rebuild the env with ``gym.make(env.spec)``, so an env meant for ``workers > 1`` comes from
``gym.make`` with picklable keyword arguments.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from oneact_gym.envs.spaces import OBS_MODES
from oneact_gym.envs.task_check import (
    CONSTRUCTOR_KWARGS,
    TaskEnvError,
    check_task_constructor,
    constructor_problems,
    deep_problems,
)

if TYPE_CHECKING:
    import gymnasium as gym

    from oneact_gym.envs.controller import ProportionalController
    from oneact_gym.tasks import TaskSpec

__all__ = [
    "CONSTRUCTOR_KWARGS",
    "MovableBodies",
    "TaskEnv",
    "TaskEnvError",
    "check_task_constructor",
    "check_task_env",
    "constructor_problems",
    "task_env_problems",
]


@runtime_checkable
class TaskEnv(Protocol):
    """What ``env.unwrapped`` of a oneact-gym task env provides.

    Attributes:
        task_spec: the registered :class:`~oneact_gym.tasks.TaskSpec` of the task.
        obs_mode: ``"state"``, ``"pixels"`` or ``"both"`` (:data:`~oneact_gym.envs.spaces.
            OBS_MODES`).
        cameras: names of the cameras in ``obs["pixels"]`` (empty for ``"state"``).
        image_size: side of the camera images [px].
        control_period_s: duration of one ``step`` [s].
        controller: the proportional controller turning targets into commands (its gains are
            recorded with every dataset).
        supports_worker_processes: ``False`` for an env that drives one real robot (augmentation
            then refuses ``workers > 1``).
        default_success_fn: ``None``, or the acceptance rule augmentation uses by default
            (``fn(env, episode) -> bool | None``; the hardware env asks its operator).
    """

    task_spec: TaskSpec
    obs_mode: str
    cameras: tuple[str, ...]
    image_size: int
    control_period_s: float
    controller: ProportionalController
    supports_worker_processes: bool
    default_success_fn: Callable[[gym.Env, Any], bool | None] | None
    observation_space: spaces.Space
    action_space: spaces.Space

    def body_positions(self) -> dict[str, np.ndarray]:
        """Live ``[x, y, z]`` [m] of ``"ee"`` and every body of ``task_spec.bodies``."""
        ...

    def goal_distances(self) -> np.ndarray | None:
        """Distance [m] of each object to its goal (``None`` where the env cannot measure it)."""
        ...


@runtime_checkable
class MovableBodies(Protocol):
    """Optional: an env that can move a task object mid-episode (the ``displace`` perturbation of
    :mod:`oneact_gym.wrappers.perturbations` needs it; :class:`~oneact_gym.envs.panda.
    OneActTaskEnv` has it, a real robot cannot)."""

    def move_body(self, name: str, xyz: Any) -> dict[str, Any]:
        """Put object ``name`` at ``xyz`` [m], at rest; return the new observation."""
        ...


_ATTRS = (
    ("task_spec", "a oneact_gym.tasks.TaskSpec of a registered task"),
    ("obs_mode", f"one of {OBS_MODES}"),
    ("cameras", "a tuple of camera names"),
    ("image_size", "the camera image side in pixels"),
    ("control_period_s", "the duration of one step in seconds"),
    ("controller", "the ProportionalController (k_pos, k_grip)"),
    ("supports_worker_processes", "False for an env that drives one real robot"),
    ("default_success_fn", "None or fn(env, episode) -> bool | None"),
)
_METHODS = (
    ("body_positions", "() -> {'ee': xyz, body: xyz, ...} in metres"),
    ("goal_distances", "() -> per-object goal distances in metres, or None"),
)


def _wrapper_chain(env: Any) -> list[Any]:
    """The ``gym.Wrapper`` objects around ``env.unwrapped``, outermost first."""
    chain = []
    while hasattr(env, "env") and getattr(env, "unwrapped", env) is not env:
        chain.append(env)
        env = env.env
    return chain


def _on(wrappers: list[Any], member: str) -> str:
    """``"; the wrapper W has it, but ..."`` where a wrapper (not the env) defines ``member``."""
    holders = [type(w).__name__ for w in wrappers if member in vars(type(w)) or member in vars(w)]
    if not holders:
        return ""
    return (
        f"; the wrapper {holders[0]} has it, but oneact-gym reads the protocol from "
        "env.unwrapped (augmentation, evaluation and the worker processes rebuild the env "
        "without your wrappers): define it on the env class itself"
    )


def task_env_problems(env: Any) -> list[str]:
    """Every way ``env.unwrapped`` falls short of :class:`TaskEnv`, one line each (empty: ok)."""
    from oneact_gym.tasks import TaskSpec

    base = getattr(env, "unwrapped", env)
    wrappers = _wrapper_chain(env)
    name = type(base).__name__
    if wrappers:  # say which object is read, and why a wrapper's members do not count
        name += f" (env.unwrapped, inside {' > '.join(type(w).__name__ for w in wrappers)})"
    problems = []
    for attr, what in _ATTRS:
        if not hasattr(base, attr):
            problems.append(f"{name} has no attribute {attr!r} ({what}){_on(wrappers, attr)}")
    for meth, what in _METHODS:
        if not callable(getattr(base, meth, None)):
            problems.append(f"{name} has no method {meth}{what}{_on(wrappers, meth)}")
    spec = getattr(base, "task_spec", None)
    if spec is not None and not isinstance(spec, TaskSpec):
        problems.append(f"{name}.task_spec is a {type(spec).__name__}, not a TaskSpec")
    mode = getattr(base, "obs_mode", None)
    if mode is not None and mode not in OBS_MODES:
        problems.append(f"{name}.obs_mode is {mode!r}, not one of {OBS_MODES}")
    space = getattr(base, "observation_space", None)
    if not isinstance(space, spaces.Dict) or "state" not in space.spaces:
        problems.append(f"{name}.observation_space is not a Dict space with a 'state' key")
    elif isinstance(spec, TaskSpec) and "scene" in space.spaces:
        if tuple(space["scene"].shape) != (spec.scene_dim,):
            problems.append(
                f"{name}.observation_space['scene'] has shape {space['scene'].shape}, the task "
                f"{spec.name!r} has {spec.scene_dim} (3 per body of {spec.bodies})"
            )
    act = getattr(base, "action_space", None)
    if not isinstance(act, spaces.Box) or act.shape != (4,):
        problems.append(f"{name}.action_space is not a Box of shape (4,) ([x, y, z, width] m)")
    return problems


def check_task_env(env: Any, deep: bool = False) -> None:
    """Raise :class:`TaskEnvError` naming every missing piece of the :class:`TaskEnv` protocol.

    Accepts the env as ``gym.make`` returns it (the check reads ``env.unwrapped``), in the
    spirit of gymnasium's ``check_env``. With ``deep`` it also steps the env
    (:func:`oneact_gym.envs.task_check.deep_problems`): the constructor takes the keyword
    arguments the commands pass (:data:`CONSTRUCTOR_KWARGS`), ``reset(seed)`` gives the same
    trajectory with other episodes run in between, ``reset(options=)`` places the bodies, and
    every step's ``info`` has ``is_success``. The env is left reset.
    """
    problems = task_env_problems(env)
    if deep and not problems:
        problems = deep_problems(env)
    if problems:
        raise TaskEnvError(
            "not a oneact-gym task env (see oneact_gym.envs.protocol.TaskEnv):\n  "
            + "\n  ".join(problems)
        )
