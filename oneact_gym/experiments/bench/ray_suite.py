"""``bench --suite execution --backend ray``: each (task, demos, seed) model of the execution
suite and all its cells (rules x conditions) as one Ray task, results into the suite's cache.

The same shape as the Table 1 grid on Ray (:mod:`~oneact_gym.experiments.bench.ray_bench`): the
driver augments each task's dataset, puts its files in the object store once and submits one
task per model whose cells are not all in the cache; a task unpacks the dataset into a scratch
folder, runs :func:`~oneact_gym.experiments.bench.execution_suite.run_model_cells` exactly as
the local suite does (the model, its early snapshot for ``bid``, every cell) and returns the
files it made, which the driver writes under ``OUT`` with the one crash-safe writer.
:func:`~oneact_gym.experiments.bench.execution_suite.run_execution_suite` then reads every cell
from the cache and writes the reports, so a Ray run writes the same ``execution_results.csv`` as
a local one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from oneact_gym.experiments.bench.execution_models import early_steps
from oneact_gym.experiments.bench.execution_suite import (
    ExecutionSuite,
    cell_plan,
    model_keys,
    policy_variants,
    run_model_cells,
)
from oneact_gym.experiments.bench.ray_bench import (
    _quiet,
    fill_models,
    in_scratch,
)
from oneact_gym.experiments.stages import (
    EvalEnvs,
    policy_stage_key,
    read_json,
    settings_hash,
)

__all__ = ["fill_suite", "pending_suite_models"]


def _complete(suite: ExecutionSuite, out: Path, task: str, n_demos: int, seed: int,
              dataset_key: str) -> bool:  # fmt: skip
    """Whether ``out`` holds this model, its early snapshot and every cell of the suite."""
    cfg = suite.bench
    model_dir = out / "models" / task / f"d{n_demos}_s{seed}"
    steps = int(cfg.steps.get(task, 3000))
    models = [(model_dir, steps, cfg.act_overrides),
              (model_dir / "early", early_steps(steps), cfg.act_overrides)]  # fmt: skip
    models += [(model_dir.with_name(model_dir.name + tag), steps, {**cfg.act_overrides, **conf})
               for tag, conf in policy_variants(suite).items()]  # fmt: skip
    for folder, n, overrides in models:
        want = policy_stage_key(dataset_key, n, str(cfg.preset), seed, overrides)
        if read_json(folder / "stage.json") != want or not (folder / "policy.json").is_file():
            return False
    keys = model_keys(suite, model_dir)
    cell_dir = out / "execution" / task / f"d{n_demos}_s{seed}"
    for pert, size in suite.conditions():
        for *_, rel, settings in cell_plan(suite, keys, pert, size):
            cached = read_json(cell_dir / rel)
            if not (isinstance(cached, dict) and cached.get("key") == settings_hash(settings)):
                return False
    return True


def pending_suite_models(suite: ExecutionSuite, out: Path, task: str) -> list[tuple[int, int]]:
    """The ``(demos, seed)`` models of ``task`` whose suite cells are not all in ``out``."""
    from oneact_gym.policies import ChunkDataset

    cfg = suite.bench
    cameras = () if cfg.obs == "state" else None
    todo = []
    for n_demos in cfg.demos:
        ds = ChunkDataset.from_folder(out / "data" / task, cameras=cameras, n_episodes=n_demos)
        key = f"{ds.fingerprint()}:{n_demos}"
        for seed in cfg.seeds:
            if not _complete(suite, out, task, n_demos, seed, key):
                todo.append((n_demos, seed))
    return todo


def _suite_model_task(
    suite: ExecutionSuite,
    task: str,
    n_demos: int,
    seed: int,
    data: dict[str, bytes],
    threads: int | None,
    models: dict[str, bytes] | None = None,
) -> dict[str, bytes]:
    """Body of one Ray task: the model and its cells in a scratch folder, the files made
    (``models``: the driver's finished model files, used where current, as locally)."""

    def work(out: Path, envs: EvalEnvs) -> None:
        run_model_cells(suite, out, task, n_demos, seed, envs, _quiet, False)

    return in_scratch(suite.bench, task, data, threads, models, work)


def fill_suite(
    suite: ExecutionSuite,
    out: str | Path,
    *,
    progress_bar: bool = True,
    say: Callable[[str], None] = print,
) -> dict[str, int]:
    """Compute every model and cell of ``suite`` missing from ``out`` on the connected Ray
    cluster (inside ``use_backend("ray")``); returns ``{"submitted", "done"}`` models.

    Raises:
        ImportError: Ray is not installed (one line with the install hint).
    """
    out = Path(out)
    pending = lambda task: pending_suite_models(suite, out, task)  # noqa: E731
    return fill_models(_suite_model_task, suite, suite.bench, out, pending, "execution",
                       progress_bar, say)  # fmt: skip
