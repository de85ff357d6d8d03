"""The main job: one demonstration in, a trained and evaluated ACT policy out.

``run_pipeline(RunConfig(task="push", out="runs/push"))`` (``oneact-gym run --task push``) does

1. **augment** -- warp the demo onto ``n_demos`` new scenes and keep the successful replays
   (``OUT/data``; skipped when the folder already holds that many valid episodes; a folder made
   with another task, observation mode, image size, seed or demo is refused before any work);
2. **train** -- fit ACT on them (``OUT/model``, checkpoints in ``OUT/model/train``, TensorBoard
   in ``OUT/runs``; skipped when ``OUT/model`` holds a policy trained for the requested steps on
   this dataset, resumed from the last checkpoint otherwise);
3. **evaluate** -- every ensembling mode on the same seeded scenes (``OUT/eval/<mode>.json``,
   each cached under :func:`oneact_gym.experiments.stages.eval_cache_key`, the key ``bench`` uses
   too);
4. **report** -- ``results.json`` / ``results.csv`` / ``results.md``, ``success_by_mode.png``,
   ``videos/`` and ``config.json``, ``dataset_meta.json``.

The stages live in :mod:`oneact_gym.experiments.stages`. Every file is written atomically, so a
killed run
resumes where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from oneact_gym._io import atomic_write_text
from oneact_gym._outputs import writes_output
from oneact_gym._text import plural
from oneact_gym.evaluation.smoothness import (
    SMOOTHNESS_MD_HEADER,
    SMOOTHNESS_METRICS,
    smoothness_csv,
    smoothness_markdown,
)
from oneact_gym.execution.registry import check_modes, get_mode, parse_modes, registered_modes
from oneact_gym.experiments.stages import (
    EvalEnvs,
    check_dataset,
    check_device,
    ensure_dataset,
    ensure_policy,
    evaluate_variants,
    make_augmenter,
    read_json,
    weights_key,
    write_json,
)
from oneact_gym.policies.devices import set_torch_threads
from oneact_gym.tasks import EVAL_SEED, canonical_task_name

__all__ = [
    "ALL_MODES",
    "EVAL_SEED",
    "RunConfig",
    "parse_modes",
    "run_pipeline",
    "set_torch_threads",
    "summary_line",
]

ALL_MODES: tuple[str, ...] = registered_modes("ensembling")
"""``run``'s default modes: the paper's five (``none``, ``fixed``, ``adaptive``, ``reset``,
``adaptive+reset``), in report order; ``--modes all`` is every registered mode."""


@dataclass
class RunConfig:
    """Settings of ``oneact-gym run`` (sizes in episodes / gradient steps, times in seconds).

    Every field is checked at construction, before any work, with a message that names it.

    Attributes:
        task: a registered task (``"push"``, ``"pick_and_place"``, ``"stack"``, see
            :mod:`oneact_gym.tasks`).
        out: report folder.
        n_demos: augmented demos to train on.
        demo: demonstration file (``None``: the bundled demo of the task).
        obs: ``"state"`` (EE state + object/goal positions) or ``"pixels"`` (EE state + both
            cameras, the paper's configuration).
        preset: ACT preset (``None``: ``"cpu"`` for state; for pixels ``"paper"`` where CUDA is
            available, else ``"cpu-pixels"``: :func:`oneact_gym.policies.config.default_preset`).
        steps: training steps (``None``: the preset's default times the task's
            ``train_steps_scale`` or the task's own steps for the preset,
            :meth:`~oneact_gym.tasks.TaskSpec.default_train_steps`).
        modes: execution modes to evaluate (names of :mod:`oneact_gym.execution.registry`;
            a mode that needs a weak policy, ``bid``, gets the run's snapshot at 20 % of the
            steps).
        episodes: evaluation episodes per mode.
        eval_seed: seed of the first evaluation scene (:data:`oneact_gym.tasks.EVAL_SEED`).
        n_envs: envs stepped together during evaluation.
        seed: augmentation and training seed.
        workers: augmentation processes.
        image_size: camera image side [px] (pixels only; ``None``: the preset's, 64 for
            ``cpu-pixels``, else 96).
        k_pos: controller gain at evaluation [1/m] (``None``: the published 20).
        videos: episodes filmed per mode.
        max_steps: cap on evaluation episode length [steps] (``None``: the env's time limit).
        device: torch device: ``"auto"`` (CUDA if available), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"``.
        progress_bar: show progress bars.
        verbose: print one line per stage and per evaluated mode (``None``: the same as
            ``progress_bar``; the CLI keeps them with ``--no-progress`` so a log file of a long
            run shows where it is).
        extra_train_kwargs: keyword arguments passed on to ``ActionChunkPolicy.learn``.
        act_overrides: :class:`~oneact_gym.policies.ACTConfig` fields changed from the preset
            (``run --set KEY=VALUE``, e.g. ``pretrained_backbone=False`` offline).
        preset_reason: why ``preset`` was picked (set at construction; shown in the report).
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
    n_envs: int = 8
    seed: int = 0
    workers: int = 1
    image_size: int | None = None
    k_pos: float | None = None
    videos: int = 1
    max_steps: int | None = None
    device: str = "auto"
    progress_bar: bool = True
    verbose: bool | None = None
    extra_train_kwargs: dict[str, Any] = field(default_factory=dict)
    act_overrides: dict[str, Any] = field(default_factory=dict)
    preset_reason: str = ""

    def __post_init__(self) -> None:
        from oneact_gym.envs.controller import EVAL_K_POS
        from oneact_gym.policies.config import (
            PRESET_DEFAULT_STEPS,
            PRESET_IMAGE_SIZE,
            default_preset,
        )
        if self.verbose is None:
            self.verbose = self.progress_bar
        self.task = canonical_task_name(self.task)
        if self.obs not in ("state", "pixels"):
            raise ValueError(f"obs must be 'state' or 'pixels', got {self.obs!r}")
        self.modes = check_modes(tuple(self.modes))
        if self.preset is None:
            self.preset, self.preset_reason = default_preset(self.obs)
        elif not self.preset_reason:
            self.preset_reason = "named"
        if self.image_size is None:
            self.image_size = PRESET_IMAGE_SIZE.get(str(self.preset), 96)
        _check_ints(
            self, minimum=1, names=("n_demos", "episodes", "n_envs", "workers", "image_size")
        )
        _check_ints(self, minimum=0, names=("eval_seed", "seed", "videos"))
        if self.steps is not None:
            _check_ints(self, minimum=0, names=("steps",))
        if self.max_steps is not None:
            _check_ints(self, minimum=1, names=("max_steps",))
        if self.preset not in PRESET_DEFAULT_STEPS:
            raise ValueError(
                f"preset must be one of {sorted(PRESET_DEFAULT_STEPS)}, got {self.preset!r}"
            )
        if self.steps is None:
            from oneact_gym.tasks import get_task

            self.steps = get_task(self.task).default_train_steps(
                PRESET_DEFAULT_STEPS[self.preset], self.preset
            )
        if self.k_pos is None:
            self.k_pos = EVAL_K_POS
        if not (
            isinstance(self.k_pos, (int, float)) and math.isfinite(self.k_pos) and self.k_pos > 0
        ):
            raise ValueError(f"k_pos must be a finite gain > 0, got {self.k_pos!r}")
        check_device(self.device)
        self.act_overrides = dict(self.act_overrides)
        self.model_config()  # unknown or invalid --set fields fail here, before any work
        if self.demo is not None and not Path(self.demo).is_file():
            raise ValueError(
                f"demo {self.demo}: no such file; pass an existing demonstration file, or no "
                "demo for the task's bundled one"
            )

    def model_config(self) -> Any:
        """The :class:`~oneact_gym.policies.ACTConfig` this run trains (preset + overrides)."""
        from oneact_gym.envs.cameras import CAMERA_NAMES
        from oneact_gym.policies.config import make_config

        cameras = () if self.obs == "state" else CAMERA_NAMES
        return make_config(
            str(self.preset), cameras=cameras, image_size=self.image_size, **self.act_overrides
        )

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keyword arguments of the evaluation env."""
        from oneact_gym.evaluation.envs import eval_env_kwargs

        return eval_env_kwargs(self.obs, self.image_size, self.k_pos)


def _check_ints(obj: Any, *, minimum: int, names: Sequence[str]) -> None:
    """Every named field of ``obj`` is an integer >= ``minimum`` (the message names it)."""
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


# ---------------------------------------------------------------------- small helpers
def _log(msg: str, verbose: bool | None) -> None:
    if verbose:
        print(msg, flush=True)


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
        *SMOOTHNESS_METRICS,
    ]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    cols = ["mode", "success [%]", "95 % interval", "episodes", "mean length", "resets/ep",
            "mean k_pos", *SMOOTHNESS_MD_HEADER]  # fmt: skip
    md = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    for m, r in results.items():
        smooth = r.smoothness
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
                *smoothness_csv(smooth).values(),
            ]
        )
        k = f"{r.mean_k:.3g}" if math.isfinite(r.mean_k) else "-"  # plain chunking has no k
        md.append(
            f"| {m} | {100 * r.success_rate:.1f} | [{100 * r.ci95[0]:.1f}, "
            f"{100 * r.ci95[1]:.1f}] | {r.n_episodes} | {r.mean_episode_length:.1f} | "
            f"{r.mean_resets:.2f} | {k} | " + " | ".join(smoothness_markdown(smooth)) + " |"
        )
    return buf.getvalue(), "\n".join(md) + "\n"


# ---------------------------------------------------------------------- the stages
def _augment(cfg: RunConfig, out: Path, stages: dict[str, Any], augmenter: Any) -> Path:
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
        progress_bar=cfg.progress_bar,
        augmenter=augmenter,
    )
    if not info["skipped"]:
        stages["augment_s"] = info["wall_time_s"]
        _log(f"      {info['summary']}", cfg.verbose)
    else:
        have = plural(info["n_episodes"], "valid episode")
        _log(f"      skipped: {have} already there", cfg.verbose)
    return data_dir


def _train(
    cfg: RunConfig, out: Path, data_dir: Path, stages: dict[str, Any]
) -> tuple[Any, int, Any]:
    from oneact_gym.policies import ChunkDataset

    cameras = () if cfg.obs == "state" else None
    dataset = ChunkDataset.from_folder(data_dir, cameras=cameras, n_episodes=cfg.n_demos)
    model_dir = out / "model"
    _log(
        f"[2/4] train: ACT preset {cfg.preset} ({cfg.preset_reason}), {cfg.steps} steps "
        f"-> {model_dir}",
        cfg.verbose,
    )
    policy, info = ensure_policy(
        dataset,
        model_dir,
        int(cfg.steps),
        preset=str(cfg.preset),
        seed=cfg.seed,
        device=cfg.device,
        tensorboard_log=out / "runs",
        tb_log_name="act",
        progress_bar=cfg.progress_bar,
        dataset_key=f"{dataset.fingerprint()}:{cfg.n_demos}",
        act_overrides=cfg.act_overrides,
        # the cost line after the first steps (inputs, s/step, estimated total) stays in the log
        **{"verbose": cfg.verbose, **cfg.extra_train_kwargs},
    )
    if not info["skipped"]:
        stages["train_s"] = info["wall_time_s"]
    else:
        _log("      skipped: the trained policy is already there", cfg.verbose)
    return policy, int(info["steps"]), dataset


def _weak_policy(cfg: RunConfig, out: Path, dataset: Any) -> Any:
    """The weaker policy a mode like ``bid`` contrasts with: the same data and seed trained for
    :data:`~oneact_gym.experiments.bench.execution_models.EARLY_FRACTION` of the steps
    (``OUT/model_early``); ``None`` when no mode of the run needs one."""
    needs = [m for m in cfg.modes if get_mode(m).needs_weak_policy]
    if not needs:
        return None
    from oneact_gym.experiments.bench.execution_models import EARLY_FRACTION, early_steps

    steps = early_steps(int(cfg.steps), EARLY_FRACTION)
    _log(f"      weak policy for {', '.join(needs)}: {steps} steps -> model_early", cfg.verbose)
    weak, _ = ensure_policy(
        dataset, out / "model_early", steps, preset=str(cfg.preset), seed=cfg.seed,
        device=cfg.device, progress_bar=cfg.progress_bar,
        dataset_key=f"{dataset.fingerprint()}:{cfg.n_demos}", act_overrides=cfg.act_overrides,
    )  # fmt: skip
    return weak


def _evaluate(
    cfg: RunConfig,
    out: Path,
    policy: Any,
    trained_steps: int,
    stages: dict[str, Any],
    weak: Any = None,
) -> dict[str, Any]:
    _log(
        f"[3/4] evaluate: {plural(len(cfg.modes), 'mode')} x {plural(cfg.episodes, 'episode')} "
        f"(seeds {cfg.eval_seed}..{cfg.eval_seed + cfg.episodes - 1})",
        cfg.verbose,
    )
    ran: list[float] = []

    def report(mode: str, result: Any, cached: bool) -> None:
        if not cached:
            ran.append(result.wall_time_s)
        _log(f"      {mode:>15}: {result.summary()}{' (cached)' if cached else ''}", cfg.verbose)

    with EvalEnvs(cfg.task, min(cfg.n_envs, cfg.episodes), cfg.env_kwargs()) as envs:
        results = evaluate_variants(
            policy,
            {m: (m, {}) for m in cfg.modes},
            envs,
            out / "eval",
            weights=weights_key(out / "model"),
            episodes=cfg.episodes,
            eval_seed=cfg.eval_seed,
            max_steps=cfg.max_steps,
            videos=cfg.videos,
            video_dir=out / "videos",
            progress_bar=cfg.progress_bar,
            tensorboard_log=out / "runs",
            tb_step=trained_steps,
            on_result=report,
            weak_policy=weak,
            weak_weights=weights_key(out / "model_early") if weak is not None else "",
        )
    if ran:
        stages["evaluate_s"] = sum(ran)
    return results


def _report(
    cfg: RunConfig,
    out: Path,
    results: Mapping[str, Any],
    stages: Mapping[str, Any],
    times: dict[str, float],
    t0: float,
) -> dict[str, Any]:
    t_report = time.perf_counter()
    csv_text, md_rows = _mode_table(results)
    atomic_write_text(out / "results.csv", csv_text)
    _plot_modes(results, out / "success_by_mode.png", f"{cfg.task}, {plural(cfg.n_demos, 'demo')}")
    times["report"] = time.perf_counter() - t_report  # the tables and the plot
    wall = time.perf_counter() - t0
    cfg_dict = _config_dict(cfg)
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
                "smoothness": {k: _finite_or_none(v) for k, v in r.smoothness.items()},
            }
            for m, r in results.items()
        },
        "wall_time_s": wall,
        "time_s": dict(times),
        "stages": dict(stages),
        "config": cfg_dict,
    }
    md = (
        f"# oneact-gym run: {cfg.task}, {plural(cfg.n_demos, 'demo')}, {cfg.obs} input\n\n"
        f"ACT preset `{cfg.preset}` ({cfg.preset_reason}), {cfg.steps} training steps, "
        f"{plural(cfg.episodes, 'evaluation episode')} per mode "
        f"(scene seeds {cfg.eval_seed}..), K_pos {cfg.k_pos}.\n\n"
        f"{md_rows}\nWall time of this call: {wall:.0f} s ({time_breakdown(payload)}).\n"
    )
    atomic_write_text(out / "results.md", md)
    _model_card(cfg, out, payload)
    write_json(out / "results.json", payload)
    _log(f"[4/4] report: {out}/results.md", cfg.verbose)
    return payload


def _model_card(cfg: RunConfig, out: Path, payload: Mapping[str, Any]) -> None:
    """``OUT/model/README.md`` and ``OUT/README.md``: the policy's model card with the data and
    the success of every mode this run measured."""
    from oneact_gym.policies.model_card import MODEL_CARD_FILE, write_model_card

    demo = cfg.demo or f"the bundled {cfg.task} demo"
    data = f"{plural(cfg.n_demos, 'augmented demo')} of one demonstration ({demo}), {cfg.obs} input"
    card = write_model_card(out / "model", data=data, results=payload["modes"])
    atomic_write_text(out / MODEL_CARD_FILE, card.read_text())


def _config_dict(cfg: RunConfig) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    d["modes"] = list(cfg.modes)
    return d


@writes_output("config.out")  # one writer per run folder
def run_pipeline(config: RunConfig) -> dict[str, Any]:
    """Run (or resume) every stage of the main job; returns the ``results.json`` dict.

    ``results.json``: ``{"task", "n_demos", "modes": {mode: {"success_rate", "n_episodes",
    "ci95", "mean_episode_length", "mean_resets", "mean_k", "smoothness"}}, "wall_time_s", "time_s",
    "stages", "config"}``; ``wall_time_s`` is this call's wall time [s] (the end-to-end time on
    a fresh folder), ``time_s`` this call's time per stage [s] (``augment``, ``train``,
    ``evaluate``, ``report``; printed by :func:`time_breakdown`) and ``stages`` the time of each
    stage when it last ran.

    Raises:
        DatasetError: ``OUT/data`` holds a dataset made with another task, observation mode,
            image size, seed or demonstration (nothing is written then).
    """
    from oneact_gym.data import read_meta

    t0 = time.perf_counter()
    cfg = config
    out = Path(cfg.out)
    # one augmenter checks the folder and fills it (the env and the demo are built once)
    aug = make_augmenter(cfg.task, cfg.demo, cfg.obs, int(cfg.image_size))
    try:
        # before anything is written: config.json must never describe data that was not made
        check_dataset(cfg.task, out / "data", demo=cfg.demo, obs=cfg.obs,
                      image_size=cfg.image_size, seed=cfg.seed, augmenter=aug)  # fmt: skip
        model, trained = cfg.model_config(), (out / "model" / "policy.json").is_file()
        if model.cameras and model.pretrained_backbone and not trained:
            from oneact_gym.policies.act import check_pretrained_weights

            check_pretrained_weights()  # offline: fail now, not after the augmentation
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "config.json", _config_dict(cfg))
        stages: dict[str, Any] = read_json(out / "stages.json") or {}
        data_dir = _augment(cfg, out, stages, aug)
    finally:
        aug.close()
    write_json(out / "dataset_meta.json", read_meta(data_dir))
    write_json(out / "stages.json", stages)
    times = {"augment": time.perf_counter() - t0}  # this call's time per stage [s]
    t = time.perf_counter()
    policy, trained_steps, dataset = _train(cfg, out, data_dir, stages)
    write_json(out / "stages.json", stages)
    weak = _weak_policy(cfg, out, dataset)
    times["train"] = time.perf_counter() - t
    t = time.perf_counter()
    results = _evaluate(cfg, out, policy, trained_steps, stages, weak)
    write_json(out / "stages.json", stages)
    times["evaluate"] = time.perf_counter() - t
    return _report(cfg, out, results, stages, times, t0)


def _finite_or_none(x: float) -> float | None:
    return x if x == x and abs(x) != float("inf") else None


def time_breakdown(payload: Mapping[str, Any]) -> str:
    """``"augment 17 s, train 450 s, evaluate 36 s, report 1 s"``: this call's time per stage
    (a stage found done by an earlier call costs only its check)."""
    times = payload.get("time_s") or {}
    return ", ".join(f"{name} {seconds:.0f} s" for name, seconds in times.items())


def summary_line(payload: Mapping[str, Any]) -> str:
    """The one-line summary printed at the end of ``oneact-gym run``."""
    parts = [f"{m} {100 * r['success_rate']:.0f} %" for m, r in payload["modes"].items()]
    episodes = plural(next(iter(payload["modes"].values()))["n_episodes"], "episode")
    return (
        f"oneact-gym run {payload['task']}: {plural(payload['n_demos'], 'demo')}, "
        f"{', '.join(parts)} ({episodes} each); wall time {payload['wall_time_s']:.0f} s"
    )
