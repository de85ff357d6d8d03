"""``bench --backend ray``: every (task, demos, seed) model of the grid and its cells as one Ray
task with declared resources, results into the bench's own resumable cache.

The driver augments each task's dataset (Ray replay actors when ``workers > 1``), puts the
dataset files in the object store once, and submits one task per model that is not complete in
the cache. A task unpacks the dataset into a temporary folder, trains and evaluates exactly as
the local bench does (:func:`oneact_gym.experiments.bench.grid._run_model`) and returns the files
it made --
the final policy, its stage record, the cell results, the TensorBoard run -- as bytes; the driver
writes them under ``OUT`` with the one crash-safe writer as each task finishes. No shared file
system is needed. A killed driver loses only the models in flight: the rerun submits the rest,
and several drivers may fill one grid (a model's files are the same whoever computes them).
:func:`oneact_gym.experiments.bench.grid.run_benchmark` then reads the whole grid from the cache.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from oneact_gym._io import atomic_write
from oneact_gym.experiments.bench.grid import BenchConfig, _run_model, task_dataset
from oneact_gym.experiments.stages import (
    EvalEnvs,
    eval_cache_key,
    policy_stage_key,
    read_json,
    settings_hash,
    weights_key,
)
from oneact_gym.parallel.backend import import_ray

__all__ = ["collect_model_tasks", "fill_grid", "model_resources", "model_threads",
           "pending_models", "returned_files"]

#: folders of a model's training run not sent back: the checkpoints only resume an unfinished
#: training, and a model that comes back is finished
_NOT_RETURNED = ("checkpoints",)


def model_resources(config: BenchConfig, threads: int | None = None) -> dict[str, float]:
    """What one model task asks Ray for: a CPU per training thread (``threads``, the driver's
    ``--threads``; one when ``None``), plus one GPU when ``config.device`` is CUDA."""
    return {"num_cpus": threads or 1, "num_gpus": 1 if config.device.startswith("cuda") else 0}


def _model_complete(
    config: BenchConfig,
    out: Path,
    task: str,
    tag: str,
    dataset_key: str,
    seed: int,
    variants: Mapping[str, tuple[str, Mapping[str, Any]]],
) -> bool:
    """Whether ``out`` holds this model (same data, steps, preset, seed) and all its cells."""
    model_dir = out / "models" / task / tag
    steps = int(config.steps.get(task, 3000))
    want = policy_stage_key(dataset_key, steps, str(config.preset), seed, config.act_overrides)
    if read_json(model_dir / "stage.json") != want or not (model_dir / "policy.json").is_file():
        return False
    weights = weights_key(model_dir)
    for name, (mode, params) in variants.items():
        settings = eval_cache_key(
            weights=weights,
            mode=mode,
            params=params,
            episodes=config.episodes,
            eval_seed=config.eval_seed,
            env_kwargs=config.env_kwargs(),
            max_steps=config.max_steps,
        )
        cached = read_json(out / "cells" / task / tag / f"{name.replace('+', '_')}.json")
        if not (isinstance(cached, dict) and cached.get("key") == settings_hash(settings)):
            return False
    if "bc" in config.baselines:
        from oneact_gym.experiments.bench.grid import BC_VARIANT

        return (out / "cells" / task / tag / f"{BC_VARIANT}.json").is_file()
    return True


def pending_models(config: BenchConfig, out: Path, task: str) -> list[tuple[int, int]]:
    """The ``(demos, seed)`` models of ``task`` not complete in ``out`` (dataset made)."""
    from oneact_gym.policies import ChunkDataset

    variants = config.variant_table()
    cameras = () if config.obs == "state" else None
    todo = []
    for n_demos in config.demos:
        ds = ChunkDataset.from_folder(out / "data" / task, cameras=cameras, n_episodes=n_demos)
        key = f"{ds.fingerprint()}:{n_demos}"
        for seed in config.seeds:
            if not _model_complete(config, out, task, f"d{n_demos}_s{seed}", key, seed, variants):
                todo.append((n_demos, seed))
    return todo


def model_threads(config: BenchConfig) -> int | None:
    """The training threads a model task gets: the count a local bench trains with, given
    explicitly (Ray sets ``OMP_NUM_THREADS`` in its workers, which would cap the default there
    and change the weights); ``None`` where the local default is not a CPU count."""
    from oneact_gym.policies.devices import default_train_threads, requested_threads

    threads = requested_threads()
    if threads is None and config.obs == "state" and not config.device.startswith("cuda"):
        threads = default_train_threads()
    return threads


def returned_files(out: Path) -> dict[str, bytes]:
    """The files of a scratch folder a model task sends back: all but the dataset and the
    training checkpoints."""
    files = {}
    for rel, blob in _folder_files(out).items():
        parts = rel.split("/")
        if parts[0] == "data" or any(p in _NOT_RETURNED for p in parts):
            continue
        files[rel] = blob
    return files


def finished_models(out: Path, task: str, n_demos: int, seed: int) -> dict[str, bytes]:
    """The files of the (task, demos, seed) model folders already in ``out`` (the model, its
    early snapshot, its variants ``d<N>_s<seed>+...``), keyed as under ``out``, without training
    checkpoints; a task writes them into its scratch folder, where the stage check takes each
    one that is complete and current instead of training it again."""
    root = out / "models" / task
    name = f"d{n_demos}_s{seed}"
    if not root.is_dir():
        return {}
    files = {}
    for folder in sorted(root.iterdir()):
        if folder.is_dir() and (folder.name == name or folder.name.startswith(name + "+")):
            for rel, blob in _folder_files(folder).items():
                if not any(p in _NOT_RETURNED for p in rel.split("/")):
                    files[f"models/{task}/{folder.name}/{rel}"] = blob
    return files


def _folder_files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` -> its bytes, keyed by the path relative to ``root``."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.name.endswith(".tmp")
    }


def _model_task(
    config: BenchConfig,
    task: str,
    n_demos: int,
    seed: int,
    data: dict[str, bytes],
    threads: int | None,
    models: dict[str, bytes] | None = None,
) -> dict[str, bytes]:
    """Body of one model task: train + evaluate in a scratch folder, return the files made.
    ``threads``: the driver's ``--threads`` (``None``: none given), so that a model trains on
    the same thread count, hence to the same weights, as the local bench. ``models``: the
    driver's finished model files (:func:`finished_models`)."""

    def work(out: Path, envs: EvalEnvs) -> None:
        _run_model(config, out, task, n_demos, seed, config.variant_table(), envs, _quiet, False)

    return in_scratch(config, task, data, threads, models, work)


def in_scratch(
    config: BenchConfig,
    task: str,
    data: dict[str, bytes],
    threads: int | None,
    models: dict[str, bytes] | None,
    work: Callable[[Path, EvalEnvs], None],
) -> dict[str, bytes]:
    """What every Ray model task does around its ``work(out, envs)``: the driver's task modules
    and thread count, a scratch folder holding the dataset and the driver's finished
    ``models``, the task's evaluation envs; returns the files made or changed (the
    :func:`returned_files` not sent in ``models``)."""
    from oneact_gym.policies.devices import set_torch_threads
    from oneact_gym.tasks import load_user_tasks

    load_user_tasks()  # the driver's --import modules and task entry points
    set_torch_threads(threads, config.device)
    sent = models or {}
    with tempfile.TemporaryDirectory(prefix="oneact-ray-") as tmp:
        out = Path(tmp)
        for rel, blob in data.items():
            _write_bytes(out / "data" / task / rel, blob)
        for rel, blob in sent.items():
            _write_bytes(out / rel, blob)
        with EvalEnvs(task, min(config.n_envs, config.episodes), config.env_kwargs()) as envs:
            work(out, envs)
        return {k: v for k, v in returned_files(out).items() if sent.get(k) != v}


def _write_bytes(path: Path, blob: bytes) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(blob))


def _quiet(msg: str) -> None:
    del msg


def fill_grid(
    config: BenchConfig,
    out: str | Path,
    *,
    progress_bar: bool = True,
    say: Callable[[str], None] = print,
) -> dict[str, int]:
    """Compute every model and cell of the grid missing from ``out`` on the connected Ray
    cluster (call inside ``use_backend("ray")``); returns ``{"submitted", "done"}`` models.

    Raises:
        ImportError: Ray is not installed (one line with the install hint).
    """
    out = Path(out)
    pending = lambda task: pending_models(config, out, task)  # noqa: E731
    return fill_models(_model_task, config, config, out, pending, "bench", progress_bar, say)


def fill_models(
    task_fn: Callable[..., dict[str, bytes]],
    job: Any,
    config: BenchConfig,
    out: Path,
    pending: Callable[[str], Sequence[tuple[int, int]]],
    label: str,
    progress_bar: bool,
    say: Callable[[str], None],
) -> dict[str, int]:
    """One Ray task ``task_fn(job, task, n_demos, seed, data_ref, threads, models)`` per model
    that ``pending(task)`` lists (each task's dataset augmented here once and put in the object
    store; ``models``: :func:`finished_models`, so a task whose model is done only evaluates),
    their files written under ``out`` as they finish (:func:`collect_model_tasks`);
    returns ``{"submitted", "done"}`` models. ``label``: the log lines' prefix."""
    ray = import_ray()
    threads = model_threads(config)
    remote = ray.remote(task_fn).options(**model_resources(config, threads), max_retries=0)
    refs: dict[Any, tuple[str, int, int]] = {}
    for task in config.tasks:
        data_dir, _ = task_dataset(config, out, task, progress_bar)
        todo = pending(task)
        if not todo:
            continue
        data_ref = ray.put(_folder_files(data_dir))
        for n_demos, seed in todo:
            models = finished_models(out, task, n_demos, seed)
            refs[remote.remote(job, task, n_demos, seed, data_ref, threads, models)] = (
                task, n_demos, seed)  # fmt: skip
    say(f"[{label}] ray: {len(refs)} model task(s) submitted")
    done = collect_model_tasks(ray, refs, out, say, progress_bar, f"{label} models (ray)")
    return {"submitted": len(refs), "done": done}


def collect_model_tasks(
    ray: Any,
    refs: Mapping[Any, tuple[str, int, int]],
    out: Path,
    say: Callable[[str], None],
    progress_bar: bool,
    desc: str,
) -> int:
    """Write each finished model task's files under ``out`` as it comes back (the models'
    ``stage.json`` last: a driver killed in between retrains rather than trusts); returns the
    number done. The tasks still running when this raises are cancelled."""
    bar = None
    if progress_bar and refs:
        from oneact_gym._progress import progress

        bar = progress(total=len(refs), desc=desc, unit="model")
    done, waiting = 0, list(refs)
    try:
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            task, n_demos, seed = refs[ready[0]]
            files = ray.get(ready[0])
            # every model's stage record after its files, the main model's last
            main_stage = f"models/{task}/d{n_demos}_s{seed}/stage.json"
            for rel in sorted(files, key=lambda r: (r.endswith("stage.json"), r == main_stage)):
                _write_bytes(out / rel, files[rel])
            done += 1
            say(f"[bench] ray: {task} d{n_demos}_s{seed} done ({done}/{len(refs)})")
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        for ref in waiting:
            ray.cancel(ref, force=True)
    return done
