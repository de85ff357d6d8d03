"""The main job: one demonstration in, a trained and evaluated ACT policy out.

``run_pipeline(RunConfig(task="push", out="runs/push"))`` (``oneact-gym run --task push``) does

1. **augment** -- warp the demo onto ``n_demos`` new scenes and keep the successful replays
   (``OUT/data``; skipped when the folder already holds that many valid episodes);
2. **train** -- fit ACT on them (``OUT/model``, checkpoints in ``OUT/train``, TensorBoard in
   ``OUT/runs``; skipped when ``OUT/model`` holds a policy trained for the requested steps on
   this dataset, resumed from the last checkpoint otherwise);
3. **evaluate** -- every ensembling mode on the same seeded scenes (``OUT/eval/<mode>.json``,
   each cached under a key of model weights + evaluation settings);
4. **report** -- ``results.json`` / ``results.csv`` / ``results.md``, ``success_by_mode.png``,
   ``videos/`` and ``config.json``, ``dataset_meta.json``.

Every file is written atomically, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ALL_MODES",
    "set_torch_threads",
    "RunConfig",
    "atomic_write_text",
    "ensure_dataset",
    "ensure_policy",
    "evaluate_cached",
    "run_pipeline",
]

ALL_MODES: tuple[str, ...] = ("none", "fixed", "adaptive", "reset", "adaptive+reset")
"""The ensembling presets of :data:`oneact_gym.wrappers.ENSEMBLE_MODES`, in report order."""

EVAL_SEED = 100_000
"""First evaluation scene seed: far from the augmentation seeds, so no test scene was trained on."""


@dataclass
class RunConfig:
    """Settings of ``oneact-gym run`` (sizes in episodes / gradient steps, times in seconds).

    Attributes:
        task: ``"push"``, ``"pick_and_place"`` or ``"stack"``.
        out: report folder.
        n_demos: augmented demos to train on.
        demo: demonstration file (``None``: the bundled demo of the task).
        obs: ``"state"`` (EE state + object/goal positions) or ``"pixels"`` (EE state + both
            cameras, the paper's configuration).
        preset: ACT preset (``None``: ``"cpu"`` for state, ``"paper"`` for pixels).
        steps: training steps (``None``: the preset's default).
        modes: ensembling modes to evaluate.
        episodes: evaluation episodes per mode.
        eval_seed: seed of the first evaluation scene.
        n_envs: envs stepped together during evaluation.
        seed: augmentation and training seed.
        workers: augmentation processes.
        image_size: camera image side [px] (pixels only).
        k_pos: controller gain at evaluation [1/m] (``None``: the published 20).
        videos: episodes filmed per mode.
        max_steps: cap on evaluation episode length [steps] (``None``: the env's time limit).
        device: torch device (``"auto"``: CUDA if available).
        progress_bar: show progress bars.
        verbose: print one line per stage and per evaluated mode (``None``: the same as
            ``progress_bar``; the CLI keeps them with ``--no-progress`` so a log file of a long
            run shows where it is).
    """

    task: str = "push"
    out: str = "oneact_run"
    n_demos: int = 100
    demo: str | None = None
    obs: str = "state"
    preset: str | None = None
    steps: int | None = None
    modes: tuple[str, ...] = ALL_MODES
    episodes: int = 50
    eval_seed: int = EVAL_SEED
    n_envs: int = 4
    seed: int = 0
    workers: int = 1
    image_size: int = 96
    k_pos: float | None = None
    videos: int = 1
    max_steps: int | None = None
    device: str = "auto"
    progress_bar: bool = True
    verbose: bool | None = None
    extra_train_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from oneact_gym.envs import ENV_IDS
        from oneact_gym.wrappers import ENSEMBLE_MODES

        if self.verbose is None:
            self.verbose = self.progress_bar

        if self.task not in ENV_IDS:
            raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {self.task!r}")
        if self.obs not in ("state", "pixels"):
            raise ValueError(f"obs must be 'state' or 'pixels', got {self.obs!r}")
        unknown = [m for m in self.modes if m not in ENSEMBLE_MODES]
        if unknown or not self.modes:
            raise ValueError(f"modes must be among {list(ENSEMBLE_MODES)}, got {list(self.modes)}")
        for name in ("n_demos", "episodes", "n_envs", "workers", "image_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps is not None and self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")
        self.modes = tuple(self.modes)
        if self.preset is None:
            self.preset = "cpu" if self.obs == "state" else "paper"
        if self.steps is None:
            from oneact_gym.policies import PRESET_DEFAULT_STEPS

            self.steps = PRESET_DEFAULT_STEPS[self.preset]
        if self.k_pos is None:
            from oneact_gym.envs.controller import EVAL_K_POS

            self.k_pos = EVAL_K_POS

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keyword arguments of the evaluation env."""
        kw: dict[str, Any] = {"obs_mode": self.obs, "k_pos": self.k_pos}
        if self.obs != "state":
            kw["image_size"] = self.image_size
        return kw


# ---------------------------------------------------------------------- small helpers
def set_torch_threads(threads: int | None, device: str = "auto") -> None:
    """Set torch's intra-op threads; ``None`` means 1 on a CPU-only run, else torch's default.

    Why 1: on a 2-core machine shared with other jobs, torch's default (one thread per core)
    made an ACT ``cpu``-preset training step ~15x slower (measured: ~4 s/step vs 0.23 s/step with
    one thread), because its worker threads spin-wait for cores that other processes hold.
    """
    import torch

    if threads is None:
        if device not in ("auto", "cpu") or torch.cuda.is_available():
            return
        threads = 1
    torch.set_num_threads(max(1, int(threads)))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def _write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _key(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _log(msg: str, verbose: bool) -> None:
    if verbose:
        print(msg, flush=True)


# ---------------------------------------------------------------------- stages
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
) -> dict[str, Any]:
    """Make sure ``out_dir`` holds at least ``n_demos`` valid episodes of ``task``.

    Skips the augmentation when it already does; otherwise tops the folder up (the augmenter
    resumes from the valid episodes present). Returns ``{"n_episodes", "skipped", "wall_time_s",
    "summary"}``. Raises ``RuntimeError`` when the augmenter gives up before ``n_demos``.
    """
    import gymnasium as gym

    import oneact_gym
    from oneact_gym.data import validate_dataset
    from oneact_gym.envs import ENV_IDS
    from oneact_gym.wrappers import DemoAugmentationEnv

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    if (out_dir / "meta.json").is_file():
        n_valid, problem = validate_dataset(out_dir)
        if problem is None and n_valid >= n_demos:
            return {"n_episodes": n_valid, "skipped": True, "wall_time_s": 0.0, "summary": ""}
    if demo is not None:
        if not Path(demo).is_file():
            raise FileNotFoundError(f"demo {demo}: no such file")
        d = oneact_gym.Demonstration.load(demo)
        if d.task != task:
            raise ValueError(f"demo {demo} records task {d.task!r} but the task is {task!r}")
    else:
        d = oneact_gym.bundled_demo(task)
    env = gym.make(
        ENV_IDS[task],
        obs_mode="state" if obs == "state" else "both",
        image_size=image_size,
        terminate_on_success=False,
    )
    aug = DemoAugmentationEnv(env, d)
    try:
        report = aug.generate(
            n_demos, out_dir, seed=seed, workers=workers, progress_bar=progress_bar
        )
    finally:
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


def load_dataset_subset(path: str | os.PathLike, n_episodes: int | None, cameras: Any = None):
    """The first ``n_episodes`` episodes of a dataset folder as a ``ChunkDataset`` (all when
    ``None``); ``cameras=()`` skips the images (state input)."""
    from oneact_gym.data import list_episodes, read_episode, read_meta
    from oneact_gym.policies import ChunkDataset

    path = Path(path)
    meta = read_meta(path)
    files = list_episodes(path)
    if n_episodes is not None:
        if len(files) < n_episodes:
            raise ValueError(f"{path}: has {len(files)} episodes, {n_episodes} requested")
        files = files[:n_episodes]
    if cameras is None:
        cameras = tuple(meta.get("cameras", []) or ())
    episodes = [read_episode(f, load_images=bool(cameras)) for f in files]
    return ChunkDataset(
        episodes, cameras=tuple(cameras), task=meta.get("task"), source=f"{path}[:{len(files)}]"
    )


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
    **train_kwargs: Any,
) -> tuple[Any, dict[str, Any]]:
    """A policy trained for ``steps`` on ``dataset``, from ``model_dir`` when already there.

    ``model_dir/policy.json`` + ``weights.pt`` is the final policy and ``model_dir/stage.json``
    records what it was trained on (``dataset_key``, ``steps``, ``preset``, ``seed``); a match
    skips training. Otherwise training resumes from ``model_dir/train/checkpoints/last.pt`` when
    present. Returns ``(policy, info)`` with ``info = {"skipped", "wall_time_s", "steps"}``.
    """
    from oneact_gym.policies import ActionChunkPolicy

    model_dir = Path(model_dir)
    want = {"dataset": dataset_key, "steps": int(steps), "preset": preset, "seed": int(seed)}
    stage = _read_json(model_dir / "stage.json")
    if stage == want and (model_dir / "policy.json").is_file():
        try:
            return ActionChunkPolicy.load(model_dir, device=device), {
                "skipped": True,
                "wall_time_s": 0.0,
                "steps": int(steps),
            }
        except (FileNotFoundError, ValueError):
            pass  # incomplete or corrupt: train again
    t0 = time.perf_counter()
    train_dir = model_dir / "train"
    ckpt = train_dir / "checkpoints" / "last.pt"
    old_stage = _read_json(train_dir / "stage.json")
    resume = ckpt.is_file() and old_stage is not None and old_stage.get("dataset") == dataset_key
    if resume:
        policy = ActionChunkPolicy.from_checkpoint(train_dir, device=device)
    else:
        policy = ActionChunkPolicy.from_dataset(dataset, preset=preset, seed=seed, device=device)
        _write_json(train_dir / "stage.json", want)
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
    _write_json(model_dir / "stage.json", want)
    return policy, {"skipped": False, "wall_time_s": time.perf_counter() - t0, "steps": steps}


def weights_key(model_dir: str | os.PathLike) -> str:
    """Short hash identifying a saved policy's weights."""
    record = _read_json(Path(model_dir) / "policy.json") or {}
    return str(record.get("weights_sha256", ""))[:16]


def evaluate_cached(
    policy: Any,
    cache_path: str | os.PathLike,
    key: Mapping[str, Any],
    evaluate: Callable[[Any], Any],
) -> tuple[Any, bool]:
    """``evaluate(policy)`` unless ``cache_path`` holds a result computed under the same ``key``.

    Returns ``(EvalResult, from_cache)``.
    """
    from oneact_gym.evaluation import EvalResult

    cache_path = Path(cache_path)
    k = _key(key)
    cached = _read_json(cache_path)
    if isinstance(cached, dict) and cached.get("key") == k and "result" in cached:
        try:
            return EvalResult.from_dict(cached["result"]), True
        except (KeyError, TypeError):
            pass
    result = evaluate(policy)
    _write_json(cache_path, {"key": k, "settings": dict(key), "result": result.to_dict()})
    return result, False


# ---------------------------------------------------------------------- report
def _plot_modes(results: Mapping[str, Any], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    rates = [100 * results[m].success_rate for m in names]
    lo = [100 * (results[m].success_rate - results[m].ci95[0]) for m in names]
    hi = [100 * (results[m].ci95[1] - results[m].success_rate) for m in names]
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 2, 3.5))
    ax.bar(names, rates, yerr=[lo, hi], capsize=4, color="#4c72b0")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate [%] (95 % Wilson)")
    ax.set_title(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _mode_table(results: Mapping[str, Any]) -> tuple[str, str]:
    header = [
        "mode",
        "success_rate",
        "ci95_lo",
        "ci95_hi",
        "n_episodes",
        "mean_length",
        "resets_per_episode",
        "mean_k_position",
    ]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    md = [
        "| mode | success [%] | 95 % interval | episodes | mean length | resets/ep | mean k_pos |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, r in results.items():
        w.writerow(
            [
                m,
                f"{r.success_rate:.4f}",
                f"{r.ci95[0]:.4f}",
                f"{r.ci95[1]:.4f}",
                r.n_episodes,
                f"{r.mean_episode_length:.1f}",
                f"{r.mean_resets:.3f}",
                f"{r.mean_k:.4g}",
            ]
        )
        k = f"{r.mean_k:.3g}" if math.isfinite(r.mean_k) else "-"  # plain chunking has no k
        md.append(
            f"| {m} | {100 * r.success_rate:.1f} | [{100 * r.ci95[0]:.1f}, "
            f"{100 * r.ci95[1]:.1f}] | {r.n_episodes} | {r.mean_episode_length:.1f} | "
            f"{r.mean_resets:.2f} | {k} |"
        )
    return buf.getvalue(), "\n".join(md) + "\n"


def _evaluate_modes(
    cfg: RunConfig,
    policy: Any,
    out: Path,
    wkey: str,
    trained_steps: int,
    envs: list[Any],
    results: dict[str, Any],
) -> float:
    """Evaluate every mode of ``cfg`` into ``results`` (cached per mode); returns the seconds
    spent on the evaluations that were not cached."""
    import gymnasium as gym

    from oneact_gym.envs import ENV_IDS
    from oneact_gym.evaluation import evaluate_success, log_to_tensorboard
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    progress = cfg.progress_bar
    eval_s = 0.0
    for mode in cfg.modes:
        key = {
            "weights": wkey,
            "mode": mode,
            "episodes": cfg.episodes,
            "eval_seed": cfg.eval_seed,
            "env": cfg.env_kwargs(),
            "videos": cfg.videos,
            "max_steps": cfg.max_steps,
        }

        def evaluate(p: Any, mode: str = mode) -> Any:
            wrapped = TemporalEnsembleWrapper(p, mode=mode)
            if not envs:  # built once, shared by every mode (a PyBullet env costs ~0.5 s)
                kw = {"terminate_on_success": True, **cfg.env_kwargs()}
                n = min(cfg.n_envs, cfg.episodes)
                envs.extend(gym.make(ENV_IDS[cfg.task], **kw) for _ in range(n))
            return evaluate_success(
                wrapped,
                envs,
                cfg.episodes,
                seed=cfg.eval_seed,
                max_steps=cfg.max_steps,
                video_dir=out / "videos",
                n_video_episodes=cfg.videos,
                video_prefix=mode.replace("+", "_"),
                progress_bar=progress,
                desc=f"eval {mode}",
            )

        cache = out / "eval" / f"{mode.replace('+', '_')}.json"
        res, cached = evaluate_cached(policy, cache, key, evaluate)
        if not cached:
            eval_s += res.wall_time_s
            log_to_tensorboard(res, out / "runs", f"eval_{mode.replace('+', '_')}", trained_steps)
        results[mode] = res
        _log(f"      {mode:>15}: {res.summary()}{' (cached)' if cached else ''}", cfg.verbose)
    return eval_s


def run_pipeline(config: RunConfig) -> dict[str, Any]:
    """Run (or resume) every stage of the main job; returns the ``results.json`` dict.

    ``results.json``: ``{"task", "n_demos", "modes": {mode: {"success_rate", "n_episodes",
    "ci95", "mean_episode_length", "mean_resets", "mean_k"}}, "wall_time_s", "stages",
    "config"}``; ``wall_time_s`` is this call's wall time [s] (the end-to-end time on a fresh
    folder) and ``stages`` the time of each stage when it last ran.
    """
    from oneact_gym.data import read_meta

    t0 = time.perf_counter()
    cfg = config
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = cfg.progress_bar
    cfg_dict = dataclasses.asdict(cfg)
    cfg_dict["modes"] = list(cfg.modes)
    _write_json(out / "config.json", cfg_dict)
    stages: dict[str, Any] = _read_json(out / "stages.json") or {}

    # 1. augment
    data_dir = out / "data"
    _log(f"[1/4] augment: {cfg.n_demos} {cfg.task} demos -> {data_dir}", cfg.verbose)
    info = ensure_dataset(
        cfg.task,
        data_dir,
        cfg.n_demos,
        demo=cfg.demo,
        obs=cfg.obs,
        image_size=cfg.image_size,
        seed=cfg.seed,
        workers=cfg.workers,
        progress_bar=progress,
    )
    if not info["skipped"]:
        stages["augment_s"] = info["wall_time_s"]
        _log(f"      {info['summary']}", cfg.verbose)
    else:
        _log(f"      skipped: {info['n_episodes']} valid episodes already there", cfg.verbose)
    meta = read_meta(data_dir)
    _write_json(out / "dataset_meta.json", meta)
    _write_json(out / "stages.json", stages)

    # 2. train
    cameras = () if cfg.obs == "state" else None
    dataset = load_dataset_subset(data_dir, cfg.n_demos, cameras=cameras)
    model_dir = out / "model"
    _log(f"[2/4] train: ACT preset {cfg.preset}, {cfg.steps} steps -> {model_dir}", cfg.verbose)
    policy, tinfo = ensure_policy(
        dataset,
        model_dir,
        int(cfg.steps),
        preset=str(cfg.preset),
        seed=cfg.seed,
        device=cfg.device,
        tensorboard_log=out / "runs",
        tb_log_name="act",
        progress_bar=progress,
        dataset_key=f"{dataset.fingerprint()}:{cfg.n_demos}",
        **cfg.extra_train_kwargs,
    )
    del dataset
    if not tinfo["skipped"]:
        stages["train_s"] = tinfo["wall_time_s"]
    else:
        _log("      skipped: the trained policy is already there", cfg.verbose)
    _write_json(out / "stages.json", stages)

    # 3. evaluate
    _log(
        f"[3/4] evaluate: {len(cfg.modes)} modes x {cfg.episodes} episodes "
        f"(seeds {cfg.eval_seed}..{cfg.eval_seed + cfg.episodes - 1})",
        cfg.verbose,
    )
    wkey = weights_key(model_dir)
    results: dict[str, Any] = {}
    envs: list[Any] = []
    try:
        eval_s = _evaluate_modes(cfg, policy, out, wkey, int(tinfo["steps"]), envs, results)
    finally:
        for e in envs:
            e.close()
    if eval_s:
        stages["evaluate_s"] = eval_s
    _write_json(out / "stages.json", stages)

    # 4. report
    wall = time.perf_counter() - t0
    payload = {
        "task": cfg.task,
        "n_demos": cfg.n_demos,
        "obs": cfg.obs,
        "modes": {
            m: {
                "success_rate": r.success_rate,
                "n_episodes": r.n_episodes,
                "ci95": list(r.ci95),
                "mean_episode_length": r.mean_episode_length,
                "mean_resets": _finite_or_none(r.mean_resets),
                "mean_k": _finite_or_none(r.mean_k),
            }
            for m, r in results.items()
        },
        "wall_time_s": wall,
        "stages": stages,
        "config": cfg_dict,
    }
    csv_text, md_rows = _mode_table(results)
    atomic_write_text(out / "results.csv", csv_text)
    md = (
        f"# oneact-gym run: {cfg.task}, {cfg.n_demos} demos, {cfg.obs} input\n\n"
        f"ACT preset `{cfg.preset}`, {cfg.steps} training steps, {cfg.episodes} evaluation "
        f"episodes per mode (scene seeds {cfg.eval_seed}..), K_pos {cfg.k_pos}.\n\n"
        f"{md_rows}\nWall time of this call: {wall:.0f} s.\n"
    )
    atomic_write_text(out / "results.md", md)
    _plot_modes(results, out / "success_by_mode.png", f"{cfg.task}, {cfg.n_demos} demos")
    _write_json(out / "results.json", payload)
    _log(f"[4/4] report: {out}/results.md", cfg.verbose)
    return payload


def _finite_or_none(x: float) -> float | None:
    return x if x == x and abs(x) != float("inf") else None


def summary_line(payload: Mapping[str, Any]) -> str:
    """The one-line summary printed at the end of ``oneact-gym run``."""
    parts = [f"{m} {100 * r['success_rate']:.0f} %" for m, r in payload["modes"].items()]
    return (
        f"oneact-gym run {payload['task']}: {payload['n_demos']} demos, "
        f"{', '.join(parts)} ({next(iter(payload['modes'].values()))['n_episodes']} episodes "
        f"each); wall time {payload['wall_time_s']:.0f} s"
    )


def parse_modes(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"none,fixed"`` or ``"all"`` -> a tuple of modes."""
    if isinstance(text, str):
        if text.strip() == "all":
            return ALL_MODES
        return tuple(m.strip() for m in text.split(",") if m.strip())
    return tuple(text)
