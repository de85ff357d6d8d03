"""The resumable stages shared by ``oneact-gym run`` and ``oneact-gym bench``.

* :func:`ensure_dataset` -- augment a demonstration into a dataset folder, or reuse the folder
  when it already holds enough valid episodes made with the same settings (task, observation
  mode, cameras, image size, seed, demonstration); a folder made with other settings is refused
  before any work, with the fix in the message.
* :func:`ensure_policy` -- train ACT on a dataset, or load the policy a previous call trained on
  the same data with the same steps, preset and seed; resume from the last checkpoint otherwise.
* :func:`evaluate_variants` -- evaluate one policy under several ensembling variants ``(mode,
  params)`` on the same seeded scenes, each result cached in its own JSON file under
  :func:`eval_cache_key`, the one cache key of every evaluation.

Every file is written atomically (:mod:`oneact_gym._io`), so a killed stage resumes where it
stopped and never leaves a half-written file that a later call would trust.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from oneact_gym._io import atomic_write_text
from oneact_gym.evaluation.envs import EvalEnvs
from oneact_gym.policies.devices import check_device
from oneact_gym.policies.factory import weights_key
from oneact_gym.tasks import EVAL_SEED, TASKS

__all__ = [
    "EvalEnvs",
    "check_dataset",
    "make_augmenter",
    "check_device",
    "ensure_dataset",
    "ensure_policy",
    "eval_cache_key",
    "policy_stage_key",
    "evaluate_cached",
    "evaluate_variants",
    "read_json",
    "settings_hash",
    "weights_key",
    "write_json",
]


# ---------------------------------------------------------------------- small helpers
def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """The JSON value in ``path``, or ``None`` when the file is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


# ---------------------------------------------------------------------- augment
def _demonstration(task: str, demo: str | os.PathLike | None) -> Any:
    from oneact_gym.demo.value import Demonstration, bundled_demo

    if demo is None:
        return bundled_demo(task)
    if not Path(demo).is_file():
        raise FileNotFoundError(
            f"demo {demo}: no such file; pass an existing demonstration file, or no demo for "
            "the task's bundled one"
        )
    d = Demonstration.load(demo)
    if d.task != task:
        raise ValueError(
            f"demo {demo} records task {d.task!r} but the task is {task!r}: use task "
            f"{d.task!r} or a {task} demonstration"
        )
    return d


def make_augmenter(
    task: str, demo: str | os.PathLike | None = None, obs: str = "state", image_size: int = 96
) -> Any:
    """The augmentation wrapper ``run`` / ``bench`` record a dataset with (pixels -> both); the
    caller closes it. Build it once and hand it to :func:`check_dataset` and
    :func:`ensure_dataset`."""
    import gymnasium as gym

    from oneact_gym.envs.protocol import check_task_constructor
    from oneact_gym.wrappers.demo_augmentation import DemoAugmentationEnv

    check_task_constructor(task)  # one line, before any env is built
    d = _demonstration(task, demo)
    env = gym.make(
        TASKS[task].env_id,
        obs_mode="state" if obs == "state" else "both",
        image_size=image_size,
        terminate_on_success=False,
    )
    try:
        return DemoAugmentationEnv(env, d)
    except BaseException:
        env.close()
        raise


def _check_matches(aug: Any, out_dir: Path, seed: int) -> None:
    """Raise ``DatasetError`` when ``out_dir`` holds a dataset ``aug`` would not have made."""
    from oneact_gym.augment.generation import check_dataset_matches

    check_dataset_matches(out_dir, aug.dataset_meta(seed))


def check_dataset(
    task: str,
    out_dir: str | os.PathLike,
    *,
    demo: str | os.PathLike | None = None,
    obs: str = "state",
    image_size: int = 96,
    seed: int = 0,
    augmenter: Any = None,
) -> None:
    """Refuse a dataset folder that :func:`ensure_dataset` with these arguments could not reuse.

    A missing or empty folder passes. Raises ``DatasetError`` (one line: the setting that
    differs and the fix) when ``out_dir`` was made for another task, observation mode,
    cameras, image size, seed or demonstration. ``augmenter``: the one of
    :func:`make_augmenter` to use (left open), else one is built and closed here.
    """
    aug = augmenter if augmenter is not None else make_augmenter(task, demo, obs, image_size)
    try:
        _check_matches(aug, Path(out_dir), seed)
    finally:
        if augmenter is None:
            aug.close()


def ensure_dataset(
    task: str,
    out_dir: str | os.PathLike,
    n_demos: int,
    *,
    demo: str | os.PathLike | None = None,
    obs: str = "state",
    image_size: int = 96,
    seed: int = 0,
    workers: int = 1,
    progress_bar: bool = True,
    augmenter: Any = None,
) -> dict[str, Any]:
    """Make sure ``out_dir`` holds at least ``n_demos`` valid episodes of ``task``.

    Checks first that the folder was made with the same settings (see :func:`check_dataset`);
    skips the augmentation when the folder already holds ``n_demos`` valid episodes; otherwise
    tops it up (the augmenter resumes after the last complete episode and redoes a truncated
    one). ``obs="pixels"`` records both the state and the cameras (``obs_mode="both"``).

    ``augmenter``: the one of :func:`make_augmenter` to use (left open), else one is built and
    closed here.

    Returns:
        ``{"n_episodes", "skipped", "wall_time_s", "summary"}`` (seconds).

    Raises:
        DatasetError: the folder holds a dataset made with other settings.
        RuntimeError: the augmenter gave up before ``n_demos`` episodes.
    """
    from oneact_gym.data import validate_dataset

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    aug = augmenter if augmenter is not None else make_augmenter(task, demo, obs, image_size)
    try:
        _check_matches(aug, out_dir, seed)
        if (out_dir / "meta.json").is_file():
            n_valid, problem = validate_dataset(out_dir)
            if problem is None and n_valid >= n_demos:
                return {"n_episodes": n_valid, "skipped": True, "wall_time_s": 0.0, "summary": ""}
        report = aug.generate(
            n_demos, out_dir, seed=seed, workers=workers, progress_bar=progress_bar
        )
    finally:
        if augmenter is None:
            aug.close()
    if report.n_episodes < n_demos:
        raise RuntimeError(
            f"augmentation kept only {report.n_episodes} of {n_demos} episodes after "
            f"{report.attempts} replays: check the demo or run 'oneact-gym augment' with "
            "--max-attempts"
        )
    return {
        "n_episodes": report.n_episodes,
        "skipped": False,
        "wall_time_s": time.perf_counter() - t0,
        "summary": report.summary(),
    }


# ---------------------------------------------------------------------- train
def policy_stage_key(
    dataset_key: str,
    steps: int,
    preset: str,
    seed: int,
    act_overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """What ``model_dir/stage.json`` records of a trained policy (:func:`ensure_policy`): the
    data, steps, preset and seed, and the ACTConfig overrides only when there are some (so
    models trained without them keep their key)."""
    key: dict[str, Any] = {
        "dataset": dataset_key, "steps": int(steps), "preset": preset, "seed": int(seed)
    }  # fmt: skip
    if act_overrides:
        key["act_overrides"] = dict(act_overrides)
    return key


def built_as(config: Any, preset: str, overrides: Mapping[str, Any]) -> bool:
    """Whether ``config`` (a saved policy's or checkpoint's) is what ``preset`` with
    ``overrides`` builds today, on the same cameras and image size: a stage trained before a
    preset changed (the ``cpu-pixels`` backbone, #24) is not taken for the new one."""
    from oneact_gym.policies.config import make_config

    try:
        now = make_config(preset, cameras=config.cameras, image_size=config.image_size,
                          **dict(overrides))  # fmt: skip
    except ValueError:
        return False
    return now.to_dict() == config.to_dict()


def ensure_policy(
    dataset: Any,
    model_dir: str | os.PathLike,
    steps: int,
    *,
    preset: str = "cpu",
    seed: int = 0,
    device: str = "auto",
    tensorboard_log: str | os.PathLike | None = None,
    tb_log_name: str = "act",
    progress_bar: bool = True,
    dataset_key: str = "",
    act_overrides: Mapping[str, Any] | None = None,
    **train_kwargs: Any,
) -> tuple[Any, dict[str, Any]]:
    """A policy trained for ``steps`` on ``dataset``, from ``model_dir`` when already there.

    ``model_dir/policy.json`` + ``weights.pt`` is the final policy and ``model_dir/stage.json``
    records what it was trained on (``dataset_key``, ``steps``, ``preset``, ``seed``); a match
    skips training. Otherwise training resumes from ``model_dir/train/checkpoints/last.pt`` when
    that checkpoint was made on the same data with the same preset and seed (the steps may
    differ), and starts over when not. Returns ``(policy, info)`` with ``info = {"skipped",
    "wall_time_s", "steps"}``. ``act_overrides`` are :class:`~oneact_gym.policies.ACTConfig`
    fields changed from the preset; they join the stage key only when given, so models trained
    without them keep their key.
    """
    from oneact_gym.policies import ActionChunkPolicy

    model_dir = Path(model_dir)
    overrides = dict(act_overrides or {})
    want = policy_stage_key(dataset_key, steps, preset, seed, overrides)
    stage = read_json(model_dir / "stage.json")
    if stage == want and (model_dir / "policy.json").is_file():
        try:
            saved = ActionChunkPolicy.load(model_dir, device=device)
        except (FileNotFoundError, ValueError):
            saved = None  # incomplete or corrupt: train again
        if saved is not None and built_as(saved.config, preset, overrides):
            return saved, {"skipped": True, "wall_time_s": 0.0, "steps": int(steps)}
    t0 = time.perf_counter()
    train_dir = model_dir / "train"
    ckpt = train_dir / "checkpoints" / "last.pt"
    old = read_json(train_dir / "stage.json")
    # only the steps may differ: a checkpoint of another preset or seed would go on training
    # under its own settings while stage.json claimed the new ones
    same = isinstance(old, dict) and all(
        old.get(k) == want.get(k) for k in ("dataset", "preset", "seed", "act_overrides")
    )
    policy = None
    if ckpt.is_file() and same:
        policy = ActionChunkPolicy.from_checkpoint(train_dir, device=device)
        if not built_as(policy.config, preset, overrides):
            policy = None  # the preset has changed since that run: it would train the old one
    resume = policy is not None
    if policy is None:
        policy = ActionChunkPolicy.from_dataset(
            dataset, preset=preset, seed=seed, device=device, **overrides
        )
        write_json(train_dir / "stage.json", want)
    policy.learn(
        dataset,
        total_steps=int(steps),
        progress_bar=progress_bar,
        tensorboard_log=tensorboard_log,
        tb_log_name=tb_log_name,
        out_dir=train_dir,
        resume=resume,
        seed=seed,
        **train_kwargs,
    )
    policy.save(model_dir)
    write_json(model_dir / "stage.json", want)
    return policy, {"skipped": False, "wall_time_s": time.perf_counter() - t0, "steps": steps}


# ---------------------------------------------------------------------- evaluate
def settings_hash(settings: Mapping[str, Any]) -> str:
    """The short hash a cached result is filed under: 16 hex digits of the settings' JSON."""
    text = json.dumps(dict(settings), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def eval_cache_key(
    *,
    weights: str,
    mode: str,
    params: Mapping[str, Any],
    episodes: int,
    eval_seed: int,
    env_kwargs: Mapping[str, Any],
    max_steps: int | None,
    videos: int = 0,
) -> dict[str, Any]:
    """Everything an evaluation's result depends on: the one cache key of ``run`` and ``bench``.

    ``weights`` is :func:`weights_key` of the policy, ``mode`` / ``params`` the ensembling
    variant, ``env_kwargs`` the evaluation env's ``gym.make`` arguments. ``videos`` enters the
    key only when positive, so a result computed without videos (every bench cell) keeps its
    key.
    """
    key: dict[str, Any] = {
        "weights": weights,
        "mode": mode,
        "params": dict(params),
        "episodes": int(episodes),
        "eval_seed": int(eval_seed),
        "env": dict(env_kwargs),
        "max_steps": max_steps,
    }
    if videos > 0:
        key["videos"] = int(videos)
    return key


def evaluate_cached(
    cache_path: str | os.PathLike,
    settings: Mapping[str, Any],
    evaluate: Callable[[], Any],
) -> tuple[Any, bool]:
    """``evaluate()`` unless ``cache_path`` holds a result computed under the same ``settings``.

    The file holds ``{"key": settings_hash(settings), "settings", "result"}``. Returns
    ``(EvalResult, from_cache)``.
    """
    from oneact_gym.evaluation.rollouts import EvalResult

    cache_path = Path(cache_path)
    k = settings_hash(settings)
    cached = read_json(cache_path)
    if isinstance(cached, dict) and cached.get("key") == k and "result" in cached:
        try:
            return EvalResult.from_dict(cached["result"]), True
        except (KeyError, TypeError):
            pass  # an older or damaged file: evaluate again
    result = evaluate()
    write_json(cache_path, {"key": k, "settings": dict(settings), "result": result.to_dict()})
    return result, False


def evaluate_variants(
    policy: Any,
    variants: Mapping[str, tuple[str, Mapping[str, Any]]],
    envs: EvalEnvs,
    cache_dir: str | os.PathLike,
    *,
    weights: str,
    episodes: int,
    eval_seed: int = EVAL_SEED,
    max_steps: int | None = None,
    videos: int = 0,
    video_dir: str | os.PathLike | None = None,
    progress_bar: bool = False,
    tensorboard_log: str | os.PathLike | None = None,
    tb_step: int = 0,
    on_result: Callable[[str, Any, bool], None] | None = None,
    weak_policy: Any = None,
    weak_weights: str = "",
) -> dict[str, Any]:
    """Evaluate ``policy`` under every variant on the same seeded scenes, each one cached.

    Args:
        policy: a chunk policy (``predict_chunk``), executed per variant by
            ``make_executor(mode, policy, **params)`` (:mod:`oneact_gym.execution.registry`).
        variants: name -> ``(mode, params)`` (``mode`` a registered execution mode, ``params``
            over its own); the result of ``name`` is cached in
            ``cache_dir/<name>.json`` (``+`` written ``_``) under :func:`eval_cache_key`.
        envs: the envs to step (built only if some variant is not cached).
        cache_dir: folder of the cache files.
        weights: :func:`weights_key` of the policy.
        episodes: episodes per variant; episode ``i`` resets with seed ``eval_seed + i``.
        eval_seed: first scene seed (default :data:`oneact_gym.tasks.EVAL_SEED`).
        max_steps: cap on episode length [steps] (``None``: the env's time limit).
        videos: episodes filmed per variant, as ``video_dir/<name>_<i>.mp4``.
        video_dir: folder of the videos (needed when ``videos > 0``).
        progress_bar: a tqdm bar per variant.
        tensorboard_log: TensorBoard root for the scalars of each evaluation that ran (run
            ``eval_<name>_<n>``, at step ``tb_step``); ``None`` logs nothing.
        tb_step: global step of those scalars (the policy's training steps).
        on_result: called as ``on_result(name, result, from_cache)`` after each variant (for a
            log line while a long evaluation runs).
        weak_policy: the weaker policy of modes that need one (``bid``).
        weak_weights: its :func:`weights_key` (part of those modes' cache keys).

    Returns:
        name -> :class:`~oneact_gym.evaluation.rollouts.EvalResult`, in the order of ``variants``.
    """
    from oneact_gym.evaluation.rollouts import evaluate_success, log_to_tensorboard
    from oneact_gym.execution.registry import get_mode, make_executor

    if videos > 0 and video_dir is None:
        raise ValueError("videos > 0 needs a video_dir to write them to")
    remote = _evaluate_on_ray(policy, variants, envs, cache_dir, weights, episodes, eval_seed,
                              max_steps, videos)  # fmt: skip
    results: dict[str, Any] = {}
    for name, (mode, params) in variants.items():
        stem = name.replace("+", "_")
        weak = get_mode(mode).needs_weak_policy
        settings = eval_cache_key(
            weights=weights,
            mode=mode,
            params={**params, "weak_weights": weak_weights} if weak else params,
            episodes=episodes,
            eval_seed=eval_seed,
            env_kwargs=envs.env_kwargs,
            max_steps=max_steps,
            videos=videos,
        )

        def evaluate(name: str = name, mode: str = mode, params: Mapping = params) -> Any:
            if name in remote:
                return remote[name]
            return evaluate_success(
                make_executor(mode, policy, weak_policy=weak_policy, **params),
                envs.get(),
                episodes,
                seed=eval_seed,
                max_steps=max_steps,
                video_dir=video_dir if videos > 0 else None,
                n_video_episodes=videos,
                video_prefix=name.replace("+", "_"),
                progress_bar=progress_bar,
                desc=f"eval {name}",
            )

        result, cached = evaluate_cached(Path(cache_dir) / f"{stem}.json", settings, evaluate)
        if not cached and tensorboard_log is not None:
            log_to_tensorboard(result, tensorboard_log, f"eval_{stem}", tb_step)
        results[name] = result
        if on_result is not None:
            on_result(name, result, cached)
    return results


def _evaluate_on_ray(
    policy: Any,
    variants: Mapping[str, tuple[str, Mapping[str, Any]]],
    envs: EvalEnvs,
    cache_dir: str | os.PathLike,
    weights: str,
    episodes: int,
    eval_seed: int,
    max_steps: int | None,
    videos: int,
) -> dict[str, Any]:
    """Inside ``use_backend("ray")`` (:mod:`oneact_gym.parallel`): the variants not cached yet,
    evaluated one Ray task each, name -> EvalResult; ``{}`` on the local backend, with videos
    (they are written where the driver runs), or with fewer than two variants to evaluate."""
    from oneact_gym.parallel.backend import active

    if active() is None or videos > 0:
        return {}
    from oneact_gym.execution.registry import get_mode

    todo = {}
    for name, (mode, params) in variants.items():
        if get_mode(mode).needs_weak_policy:
            continue  # evaluated on the driver, beside its weak policy
        settings = eval_cache_key(weights=weights, mode=mode, params=params, episodes=episodes,
                                  eval_seed=eval_seed, env_kwargs=envs.env_kwargs,
                                  max_steps=max_steps)  # fmt: skip
        cached = read_json(Path(cache_dir) / f"{name.replace('+', '_')}.json")
        if not (isinstance(cached, dict) and cached.get("key") == settings_hash(settings)):
            todo[name] = (mode, params)
    if len(todo) < 2:
        return {}
    from oneact_gym.evaluation.ray_eval import evaluate_remote

    return evaluate_remote(policy, todo, task=envs.task, n_envs=envs.n_envs,
                           env_kwargs=envs.env_kwargs, episodes=episodes, eval_seed=eval_seed,
                           max_steps=max_steps)  # fmt: skip
