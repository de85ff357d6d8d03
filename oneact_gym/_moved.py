"""Import paths of earlier releases, kept for one release with a ``DeprecationWarning``.

The package was regrouped by concept (``docs/architecture.md``): ``oneact_gym.pipeline`` is now
``oneact_gym.experiments.run``, ``oneact_gym.wrappers.ensembler`` is
``oneact_gym.execution.ensembler``, and so on (:data:`MOVED_MODULES`). Rather than leave a stub
file at every old place, ``import oneact_gym`` installs one finder: importing an old module path
warns once, names the new one, and binds the old name to the new module object (the same
module, so ``isinstance`` checks and monkeypatching keep working).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType
from typing import Any

__all__ = ["MOVED_MODULES", "install"]

MOVED_MODULES: dict[str, str] = {
    "oneact_gym.demonstration": "oneact_gym.demo.value",
    "oneact_gym.demo_files": "oneact_gym.demo.formats",
    "oneact_gym.demo_checks": "oneact_gym.demo.checks",
    "oneact_gym.demo_tools": "oneact_gym.demo.tools",
    "oneact_gym.recording": "oneact_gym.demo.recording",
    "oneact_gym.demos": "oneact_gym.demo",
    "oneact_gym.demos.scripted_operator": "oneact_gym.teleop.scripted_operator",
    "oneact_gym.warp": "oneact_gym.augment.warp",
    "oneact_gym.data.generation": "oneact_gym.augment.generation",
    "oneact_gym.data.replay_pool": "oneact_gym.augment.replay_pool",
    "oneact_gym.parallel.ray_replays": "oneact_gym.augment.ray_replays",
    "oneact_gym.parallel.ray_eval": "oneact_gym.evaluation.ray_eval",
    "oneact_gym.parallel.ray_bench": "oneact_gym.experiments.bench.ray_bench",
    "oneact_gym.wrappers.ensemble_modes": "oneact_gym.execution.presets",
    "oneact_gym.wrappers.ensembler": "oneact_gym.execution.ensembler",
    "oneact_gym.wrappers.execution_rules": "oneact_gym.execution.rules",
    "oneact_gym.wrappers.consensus": "oneact_gym.execution.consensus",
    "oneact_gym.wrappers.stream_rule": "oneact_gym.execution.base",
    "oneact_gym.stages": "oneact_gym.experiments.stages",
    "oneact_gym.pipeline": "oneact_gym.experiments.run",
    "oneact_gym.baselines": "oneact_gym.experiments.baselines",
    "oneact_gym.benchmark": "oneact_gym.experiments.bench.grid",
    "oneact_gym.bench_cells": "oneact_gym.experiments.bench.cells",
    "oneact_gym.bench_policies": "oneact_gym.experiments.bench.saved_policies",
    "oneact_gym.execution_suite": "oneact_gym.experiments.bench.execution_suite",
    "oneact_gym.execution_models": "oneact_gym.experiments.bench.execution_models",
}
"""Old module path -> the module that holds its public names now."""


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{self.old} moved to {self.new}: import from there "
            "(the old path goes away in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(self.new)
        self._spec = module.__spec__  # importlib sets __spec__ to the alias's: put it back after
        return module

    def exec_module(self, module: ModuleType) -> None:
        # the module is the new one, already executed: give it back its own spec (and so its
        # __path__, for a package) and bind the old name to it
        module.__spec__ = self._spec
        if self._spec.submodule_search_locations is not None:
            module.__path__ = list(self._spec.submodule_search_locations)
        sys.modules[self.old] = module


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        new = MOVED_MODULES.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(fullname, new))


def install() -> None:
    """Put the finder of the old import paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
