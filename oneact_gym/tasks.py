"""The task registry: every fact about a task, written once.

A task is one :class:`TaskSpec` passed to :func:`register_task`. Everything that needs to know
about tasks reads it from here: the gymnasium ids (registered on ``import oneact_gym``), the
CLI's ``--task`` choices, the benchmark grid, demo import (anchor bodies), the scene-vector
layout of the envs and the dataset, and the bundled demonstrations.

Adding a task = one :func:`register_task` call (below, or in your own package before you use
the task) plus its env class, which implements :class:`oneact_gym.envs.protocol.TaskEnv`.
Your own tasks reach the CLI, its worker processes and Ray tasks through an entry point of the
group :data:`ENTRY_POINT_GROUP` (an installed package) or ``oneact-gym --import MODULE``
(a module or ``.py`` file of your own): :func:`load_user_tasks`.

Units: metres and control steps.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

__all__ = [
    "ENTRY_POINT_GROUP",
    "ENV_IDS",
    "EVAL_SEED",
    "IMPORT_ENV",
    "TASKS",
    "TaskSpec",
    "canonical_task_name",
    "get_task",
    "import_task_module",
    "load_user_tasks",
    "register_envs",
    "register_task",
    "task_names",
]

EVAL_SEED = 200_000
"""First evaluation scene seed of ``run``, ``bench`` and :func:`~oneact_gym.evaluation.rollouts.
evaluate_success` callers: episode ``i`` of an evaluation resets with ``EVAL_SEED + i``.
Augmentation scenes use 32-bit seeds hashed from (seed, attempt), so an evaluation scene is a
training scene with probability ~1e-8 per pair. The ``cpu`` grid in ``docs/results.md`` and the
README's main job both evaluate on scenes 200000..200049."""


@dataclass(frozen=True)
class TaskSpec:
    """Static facts about one task.

    Attributes:
        name: task key ("push", "pick_and_place", "stack"); also the CLI's ``--task`` value.
        env_id: gymnasium id of the task's env (``gym.make(env_id, ...)``).
        entry_point: ``"module:callable"`` that builds the env (gymnasium's string entry point).
        bodies: anchor bodies in demo order (the warp maps onto their live positions); also the
            order of the ``scene`` vector, 3 entries ``[x, y, z]`` [m] per body.
        objects: movable blocks; ``goals[i]`` is the goal of ``objects[i]``.
        goals: goal markers (ghost bodies).
        success_threshold_m: evaluation success distance per block [m] (the paper's).
        record_steps: replay length used when recording augmented demos [control steps].
        max_episode_steps: default evaluation horizon [control steps] (twice the recording
            length for the Panda tasks).
        bundled_demo: file name of the demonstration shipped in ``oneact_gym/demos`` (``None``:
            none shipped; bring your own with ``--demo``).
        env_kwargs: keyword arguments the registered env id passes to ``entry_point``.
        description: one line for ``--help`` and docs.
        push_segments: anchor bodies whose incoming segment is a push: the warp turns it rigidly
            and stretches it only along its direction
            (:func:`oneact_gym.augment.warp.push_warp_points`)
            instead of the paper's uniform scale, so the hand's contact offset behind the block
            and its heights keep their recorded size (``()``: the paper's warp everywhere).
        train_steps_scale: the preset's default training steps are multiplied by this for the
            task when ``run`` / ``train`` / ``bench`` get no ``--steps`` (a harder task trains
            longer).
        train_steps: measured training steps of this task per ACT preset name; a preset named
            here takes these steps instead of its default times :attr:`train_steps_scale`.
    """

    name: str
    env_id: str
    entry_point: str
    bodies: tuple[str, ...]
    objects: tuple[str, ...]
    goals: tuple[str, ...]
    success_threshold_m: float
    record_steps: int
    max_episode_steps: int
    bundled_demo: str | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    push_segments: tuple[str, ...] = ()
    train_steps_scale: float = 1.0
    train_steps: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ValueError(f"TaskSpec.name must be an identifier, got {self.name!r}")
        if not self.bodies or len(set(self.bodies)) != len(self.bodies):
            raise ValueError(f"TaskSpec({self.name!r}).bodies must be distinct, got {self.bodies}")
        missing = [b for b in (*self.objects, *self.goals) if b not in self.bodies]
        if missing:
            raise ValueError(f"TaskSpec({self.name!r}): objects/goals {missing} are not bodies")
        if len(self.objects) != len(self.goals):
            raise ValueError(f"TaskSpec({self.name!r}): one goal per object")
        if not self.success_threshold_m > 0:
            raise ValueError(f"TaskSpec({self.name!r}).success_threshold_m must be > 0 metres")
        if self.record_steps < 2 or self.max_episode_steps < 1:
            raise ValueError(f"TaskSpec({self.name!r}): record_steps >= 2, max_episode_steps >= 1")
        if not (isinstance(self.train_steps_scale, int | float) and self.train_steps_scale > 0):
            raise ValueError(f"TaskSpec({self.name!r}).train_steps_scale must be > 0")
        bad = {
            k: v
            for k, v in dict(self.train_steps).items()
            if isinstance(v, bool) or not isinstance(v, int) or v < 1
        }
        if bad:
            raise ValueError(f"TaskSpec({self.name!r}).train_steps must be integers >= 1: {bad}")
        if any(b not in self.bodies for b in self.push_segments):
            raise ValueError(f"TaskSpec({self.name!r}).push_segments must name bodies")
        if ":" not in self.entry_point:
            raise ValueError(f"TaskSpec({self.name!r}).entry_point must be 'module:callable'")

    @property
    def anchors(self) -> tuple[str, ...]:
        """The bodies a demonstration anchors to, in the order the hand reaches them."""
        return self.bodies

    def default_train_steps(self, preset_steps: int, preset: str | None = None) -> int:
        """Training steps for this task when none are given: :attr:`train_steps` of ``preset``
        where it names the preset, else ``preset_steps`` (the preset's default) times
        :attr:`train_steps_scale`, rounded."""
        if preset is not None and preset in self.train_steps:
            return int(self.train_steps[preset])
        return max(1, round(preset_steps * self.train_steps_scale))

    @property
    def scene_dim(self) -> int:
        """Length of the ``scene`` vector: 3 per body."""
        return 3 * len(self.bodies)

    def scene_vector(self, positions: Mapping[str, Any]) -> np.ndarray:
        """The ``scene`` observation, ``(scene_dim,)`` float32 [m], from body -> ``[x, y, z]``.

        The one place that defines the layout: every body of :attr:`bodies`, in order.
        """
        missing = [b for b in self.bodies if b not in positions]
        if missing:
            raise KeyError(f"task {self.name!r}: no position for bodies {missing}")
        return np.concatenate(
            [np.asarray(positions[b], dtype=np.float64).reshape(3) for b in self.bodies]
        ).astype(np.float32)

    def check_placement(self, options: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Validate ``reset(options=...)``: anchor body -> finite ``[x, y, z]`` [m].

        Raises:
            ValueError: a key that is not one of :attr:`bodies`, or a bad position.
        """
        unknown = [k for k in options if k not in self.bodies]
        if unknown:
            raise ValueError(
                f"reset options {unknown} are not bodies of task {self.name!r}: "
                f"use {list(self.bodies)}"
            )
        out = {}
        for body, xyz in options.items():
            xyz = np.asarray(xyz, dtype=np.float64)
            if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
                raise ValueError(f"reset option {body!r} must be a finite [x, y, z] in metres")
            out[body] = xyz
        return out


#: task name -> :class:`TaskSpec`, in registration order
TASKS: dict[str, TaskSpec] = {}
#: task name -> registered gymnasium id (kept in step with :data:`TASKS`)
ENV_IDS: dict[str, str] = {}


def register_task(spec: TaskSpec, *, replace: bool = False) -> TaskSpec:
    """Add ``spec`` to the registry and register its gymnasium id.

    Raises:
        ValueError: the name or env id is taken (pass ``replace=True`` to redefine a task).
    """
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register_task expects a TaskSpec, got {type(spec).__name__}")
    if not replace:
        if spec.name in TASKS:
            raise ValueError(f"task {spec.name!r} is already registered (replace=True redefines)")
        taken = [n for n, s in TASKS.items() if s.env_id == spec.env_id]
        if taken:
            raise ValueError(f"env id {spec.env_id!r} is already the id of task {taken[0]!r}")
    TASKS[spec.name] = spec
    ENV_IDS[spec.name] = spec.env_id
    _register_env(spec, replace=replace)
    return spec


def _register_env(spec: TaskSpec, replace: bool) -> None:
    import gymnasium as gym

    if spec.env_id in gym.registry:
        if not replace:
            return
        del gym.registry[spec.env_id]
    gym.register(
        id=spec.env_id,
        entry_point=spec.entry_point,
        kwargs={"task": spec.name, **dict(spec.env_kwargs)},
        max_episode_steps=spec.max_episode_steps,
    )


def task_names() -> tuple[str, ...]:
    """Registered task names, in registration order (the CLI's ``--task`` choices)."""
    return tuple(TASKS)


def canonical_task_name(name: Any) -> str:
    """Map ``"pick-and-place"``, ``"Pick_And_Place"``, ... onto a registered name (an unknown
    name first loads the user's tasks: :func:`load_user_tasks`).

    Raises:
        ValueError: not a string, or no such task (the message lists the registered ones).
    """
    if not isinstance(name, str):
        raise ValueError(f"task: expected a string, got {name!r}; use one of {task_names()}")
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    if key not in TASKS:
        load_user_tasks()
    if key not in TASKS:
        raise ValueError(
            f"task: unknown task {name!r}; use one of {task_names()} (a task of your own: "
            f"oneact-gym --import MODULE, or an entry point of group {ENTRY_POINT_GROUP!r}; "
            "docs/custom_env.md)"
        )
    return key


#: entry-point group of task plugins: each entry point names a module that registers its tasks
#: when imported (or a callable, called once). In a package's ``pyproject.toml``:
#: ``[project.entry-points."oneact_gym.tasks"]`` / ``my_tasks = "my_package.tasks"``.
ENTRY_POINT_GROUP = "oneact_gym.tasks"
#: modules and ``.py`` files named with ``oneact-gym --import`` (``os.pathsep``-separated);
#: set by the CLI so that its worker processes and Ray tasks import them too
IMPORT_ENV = "ONEACT_GYM_IMPORT"
_LOADED: dict[str, ModuleType] = {}
_ENTRY_POINTS_LOADED = False


def _module_key(name: str) -> str:
    """A ``.py`` file as its absolute path (the same file from any folder), a module as named."""
    return str(Path(name).resolve()) if name.endswith(".py") else name


def import_task_module(name: str) -> ModuleType:
    """Import a module that registers tasks: a dotted name (the current folder is on the path,
    as for ``python -m``), or the path of a ``.py`` file (imported under its file name, with its
    folder put on ``sys.path`` so that an ``entry_point="file_name:Class"`` resolves).

    Raises:
        ValueError: the module cannot be found or raised while importing (one line, the cause).
    """
    key = _module_key(name)
    if key in _LOADED:
        return _LOADED[key]
    try:
        if name.endswith(".py"):
            path = Path(key)
            if not path.is_file():
                raise FileNotFoundError(f"no such file: {path}")
            folder = str(path.parent)
            if folder not in sys.path:
                sys.path.insert(0, folder)
            module = sys.modules.get(path.stem)
            if module is None or Path(getattr(module, "__file__", "") or "").resolve() != path:
                spec = importlib.util.spec_from_file_location(path.stem, path)
                assert spec is not None and spec.loader is not None
                module = importlib.util.module_from_spec(spec)
                sys.modules[path.stem] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    sys.modules.pop(path.stem, None)
                    raise
        else:
            if "" not in sys.path and os.getcwd() not in sys.path:
                sys.path.insert(0, os.getcwd())
            module = importlib.import_module(name)
    except Exception as exc:  # the user's code: any failure is reported, on one line
        raise ValueError(
            f"--import {name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        ) from exc
    _LOADED[key] = module
    return module


def load_user_tasks(modules: tuple[str, ...] | list[str] = ()) -> None:
    """Register the user's tasks: import ``modules``, those listed in ``$ONEACT_GYM_IMPORT``
    (the CLI's ``--import``) and every entry point of :data:`ENTRY_POINT_GROUP`, once each.

    ``modules`` are added to ``$ONEACT_GYM_IMPORT`` so that worker processes and Ray tasks
    started afterwards import them too.

    Raises:
        ValueError: a module or entry point failed to import (named, with its error).
    """
    global _ENTRY_POINTS_LOADED
    listed = [m for m in os.environ.get(IMPORT_ENV, "").split(os.pathsep) if m]
    for name in modules:
        entry = _module_key(name)
        if entry not in listed:
            listed.append(entry)
    if listed:
        os.environ[IMPORT_ENV] = os.pathsep.join(listed)
    for name in listed:
        import_task_module(name)
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            loaded = ep.load()
            if callable(loaded) and not isinstance(loaded, ModuleType):
                loaded()
        except Exception as exc:
            dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
            raise ValueError(
                f"entry point {ep.name} = {ep.value} (group {ENTRY_POINT_GROUP}, package "
                f"{dist}) failed: {type(exc).__name__}: {exc}; fix or uninstall that package"
            ) from exc


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` of a registered task (spelling variants accepted)."""
    return TASKS[canonical_task_name(name)]


#: gymnasium id of the hardware env on its simulated backend (kwargs: ``task``, ``obs_mode``, ...)
FRANKA_SIMULATED_ID = "OneAct/FrankaSimulated-v0"


def register_envs() -> None:
    """Register the built-in tasks and the simulated Franka id with gymnasium (idempotent)."""
    import gymnasium as gym

    for spec in _BUILTIN:
        if spec.name not in TASKS:
            register_task(spec)
        else:
            _register_env(TASKS[spec.name], replace=False)
    if FRANKA_SIMULATED_ID not in gym.registry:
        gym.register(
            id=FRANKA_SIMULATED_ID,
            entry_point="oneact_gym.envs.franka_sim:make_simulated",
            kwargs={"task": "push", "obs_mode": "state"},
        )


_PANDA = "oneact_gym.envs.panda:OneActTaskEnv"
_PUSH = TaskSpec(
    name="push",
    env_id="OneAct/Push-v0",
    entry_point=_PANDA,
    bodies=("object", "target"),
    objects=("object",),
    goals=("target",),
    success_threshold_m=0.05,
    record_steps=50,
    max_episode_steps=100,
    bundled_demo="push.json",
    description="Panda (PyBullet) pushes / carries a block onto a goal on the table",
)
_BUILTIN: tuple[TaskSpec, ...] = (
    _PUSH,
    # the same bodies, thresholds and lengths as push; only the goal may be in the air
    dataclasses.replace(
        _PUSH,
        name="pick_and_place",
        env_id="OneAct/PickAndPlace-v0",
        bundled_demo="pick_and_place.json",
        description="Panda (PyBullet) picks a block and places it on a goal in the air",
    ),
    TaskSpec(
        name="stack",
        env_id="OneAct/Stack-v0",
        entry_point=_PANDA,
        bodies=("object1", "target1", "object2", "target2"),
        objects=("object1", "object2"),
        goals=("target1", "target2"),
        success_threshold_m=0.04,
        record_steps=100,
        max_episode_steps=200,
        bundled_demo="stack.json",
        description="Panda (PyBullet) stacks two blocks on their goals",
        # cpu: at 1500 steps every ensembled cell at 400 demos fell 34-48 points against the old
        # recipe, at 3000 they are 88-100 % (docs/results.md, "The cpu Table 1 grid with the new
        # recipe"); cpu-pixels: twice the push steps (#13)
        train_steps={"cpu": 3000, "cpu-pixels": 12000},
    ),
)


def _drop_robotics_import_notice() -> None:
    """gymnasium-robotics prints a notice about its Adroit envs (not ours) to stderr when it is
    imported, and gymnasium 0.29 imports it inside ``import gymnasium`` (plugin entry points).
    Dropping the notice before gymnasium is first imported keeps the CLI's errors one line."""
    try:
        from farama_notifications import notifications
    except ImportError:  # pragma: no cover - a gymnasium dependency
        return
    notifications.pop("gymnasium_robotics", None)


_drop_robotics_import_notice()

# gymnasium-robotics' Fetch tasks (MuJoCo), wrapped by oneact_gym.envs.fetch. Fetch's own
# episodes are 50 steps; as for the Panda tasks we record 50 and evaluate for twice that.
_FETCH_PUSH = TaskSpec(
    name="fetch_push",
    env_id="OneAct/FetchPush-v0",
    entry_point="oneact_gym.envs.fetch:OneActFetchEnv",
    bodies=("object", "target"),
    objects=("object",),
    goals=("target",),
    success_threshold_m=0.05,  # gymnasium-robotics' distance_threshold
    record_steps=50,
    max_episode_steps=100,
    bundled_demo="fetch_push.json",
    description="Fetch (gymnasium-robotics, MuJoCo) pushes a block with a closed gripper",
    push_segments=("target",),
    # plain chunking reached 82 % at the cpu preset's 2000 steps and 94 % at 4000 (docs/results.md)
    train_steps_scale=2.0,
)
_BUILTIN = (
    *_BUILTIN,
    _FETCH_PUSH,
    dataclasses.replace(
        _FETCH_PUSH,
        name="fetch_pick_and_place",
        env_id="OneAct/FetchPickAndPlace-v0",
        bundled_demo="fetch_pick_and_place.json",
        description="Fetch (gymnasium-robotics, MuJoCo) picks a block and places it on a goal",
        push_segments=(),
        train_steps_scale=1.0,
    ),
)
