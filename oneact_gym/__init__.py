"""oneact-gym: teach a robot arm a manipulation task from one demonstration.

Importing the package registers the gymnasium ids of every task in :mod:`oneact_gym.tasks`
(``OneAct/Push-v0``, ``OneAct/PickAndPlace-v0``, ``OneAct/Stack-v0``). The public names below
are imported lazily (PEP 562): ``import oneact_gym`` does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

# _omp sets OMP_WAIT_POLICY=PASSIVE before anything here can load torch (libgomp reads it
# once): waiting OpenMP threads sleep instead of spinning, so that two trainings on two
# threads each on a shared machine run at 0.8x, not 0.25x (docs/results.md, "Threads")
from oneact_gym import (
    _moved,
    _omp,  # noqa: F401
)
from oneact_gym._gl_preload import preload_triton_for_egl
from oneact_gym._lazy import lazy_exports
from oneact_gym._version import __version__
from oneact_gym.tasks import register_envs

#: public name -> module that defines it
_WHERE: dict[str, str] = {
    "Demonstration": "oneact_gym.demo.value",
    "bundled_demo": "oneact_gym.demo.value",
    "DemoAugmentationEnv": "oneact_gym.wrappers",
    "TemporalEnsembleWrapper": "oneact_gym.wrappers",
    "TemporalEnsembler": "oneact_gym.execution.ensembler",
    "ActionChunkPolicy": "oneact_gym.policies",
    "evaluate_success": "oneact_gym.evaluation.rollouts",
    "FrankaEnv": "oneact_gym.envs.franka",
    "TaskSpec": "oneact_gym.tasks",
    "register_task": "oneact_gym.tasks",
    "check_task_env": "oneact_gym.envs.protocol",
}

__all__ = [
    "ActionChunkPolicy",
    "DemoAugmentationEnv",
    "Demonstration",
    "FrankaEnv",
    "TaskSpec",
    "TemporalEnsembleWrapper",
    "TemporalEnsembler",
    "__version__",
    "bundled_demo",
    "check_task_env",
    "evaluate_success",
    "register_task",
]

if TYPE_CHECKING:
    from oneact_gym.demo.value import Demonstration, bundled_demo
    from oneact_gym.envs.franka import FrankaEnv
    from oneact_gym.envs.protocol import check_task_env
    from oneact_gym.evaluation.rollouts import evaluate_success
    from oneact_gym.execution.ensembler import TemporalEnsembler
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.tasks import TaskSpec, register_task
    from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper


__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)

_moved.install()  # the import paths of earlier releases, with a DeprecationWarning
preload_triton_for_egl()  # before gymnasium imports mujoco: see oneact_gym/_gl_preload.py
register_envs()
