"""The models of the execution suite: the trained policy and the weaker policy ``bid`` contrasts.

One ACT model per (task, demos, seed), in the Table 1 grid's layout
(``OUT/models/<task>/d<N>_s<seed>``, trained through
:func:`oneact_gym.experiments.stages.ensure_policy` with
the grid's keys, so a bench folder shared with ``bench --suite table1`` trains each model once).
Bidirectional Decoding's forward contrast needs a weaker policy of the same run: the run's
snapshot at ``early_fraction`` of its steps, saved during training into ``<model>/early``. A model
trained before (without the snapshot) gets it by training the same data with the same seed for
that many steps: with the constant learning rate of the presets this replays the run's first
steps.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from oneact_gym.experiments.stages import (
    ensure_policy,
    policy_stage_key,
    read_json,
    write_json,
)

__all__ = ["EARLY_FRACTION", "early_steps", "ensure_models"]

EARLY_FRACTION: float = 0.2
"""Where in the run the weak policy of ``bid`` is taken: 20 % of the training steps."""


def early_steps(steps: int, fraction: float = EARLY_FRACTION) -> int:
    """Steps of the weak policy: ``fraction`` of ``steps``, at least 1."""
    return max(1, int(round(steps * fraction)))


def ensure_models(
    task: str,
    data_dir: Path,
    model_dir: Path,
    n_demos: int,
    steps: int,
    *,
    preset: str,
    seed: int,
    obs: str,
    device: str = "auto",
    tensorboard_log: Path | None = None,
    progress_bar: bool = False,
    early_fraction: float = EARLY_FRACTION,
    say: Callable[[str], None] = print,
    act_overrides: dict[str, Any] | None = None,
) -> tuple[Any, Any]:
    """``(policy, weak_policy)`` of one (task, demos, seed), trained or loaded from ``model_dir``.

    ``weak_policy`` is the same run at ``early_fraction`` of its ``steps`` (``model_dir/early``).
    ``act_overrides``: ACTConfig fields changed from the preset (the bench's, part of the keys).
    """
    from oneact_gym.policies import ActionChunkPolicy

    ds, dataset_key = _dataset(data_dir, n_demos, obs)
    early_dir = model_dir / "early"
    early = early_steps(steps, early_fraction)
    overrides = dict(act_overrides or {})
    want_early = policy_stage_key(dataset_key, early, preset, seed, overrides)

    def snapshot(info: dict[str, Any]) -> None:
        if int(info["step"]) == early:
            info["policy"].save(early_dir, trained_steps=early)
            write_json(early_dir / "stage.json", want_early)

    tag = model_dir.name
    policy = _ensure_model(
        task, ds, dataset_key, model_dir, steps, preset=preset, seed=seed, device=device,
        overrides=overrides, tensorboard_log=tensorboard_log, progress_bar=progress_bar,
        say=say, callback=snapshot,
    )  # fmt: skip
    if read_json(early_dir / "stage.json") == want_early and (early_dir / "policy.json").is_file():
        weak = ActionChunkPolicy.load(early_dir, device=device)
    else:
        weak, winfo = ensure_policy(
            ds,
            early_dir,
            early,
            preset=preset,
            seed=seed,
            device=device,
            tensorboard_log=None,
            progress_bar=progress_bar,
            dataset_key=dataset_key,
            act_overrides=overrides,
        )
        say(
            f"[execution] {task} {tag}: weak model ({early} steps) trained in "
            f"{winfo['wall_time_s']:.0f} s"
        )
    return policy, weak


def ensure_variant_model(
    task: str,
    data_dir: Path,
    model_dir: Path,
    n_demos: int,
    steps: int,
    *,
    preset: str,
    seed: int,
    obs: str,
    device: str = "auto",
    act_overrides: dict[str, Any],
    tensorboard_log: Path | None = None,
    progress_bar: bool = False,
    say: Callable[[str], None] = print,
) -> Any:
    """The policy of one (task, demos, seed) trained with ``act_overrides`` (a mode's
    ``policy_config`` over the bench's own: ``rtc``'s prefix input), trained or loaded from
    ``model_dir``; same data, steps and seed as the plain model beside it."""
    ds, dataset_key = _dataset(data_dir, n_demos, obs)
    return _ensure_model(
        task, ds, dataset_key, model_dir, steps, preset=preset, seed=seed, device=device,
        overrides=dict(act_overrides), tensorboard_log=tensorboard_log,
        progress_bar=progress_bar, say=say,
    )  # fmt: skip


def _dataset(data_dir: Path, n_demos: int, obs: str) -> tuple[Any, str]:
    """The first ``n_demos`` episodes of ``data_dir`` (cameras unless ``obs`` is state) and the
    dataset part of the models' stage keys."""
    from oneact_gym.policies import ChunkDataset

    cameras = () if obs == "state" else None
    ds = ChunkDataset.from_folder(data_dir, cameras=cameras, n_episodes=n_demos)
    return ds, f"{ds.fingerprint()}:{n_demos}"


def _ensure_model(
    task: str,
    ds: Any,
    dataset_key: str,
    model_dir: Path,
    steps: int,
    *,
    preset: str,
    seed: int,
    device: str,
    overrides: dict[str, Any],
    tensorboard_log: Path | None,
    progress_bar: bool,
    say: Callable[[str], None],
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> Any:
    """One suite model trained (or loaded) at ``model_dir``, its cache line said."""
    policy, info = ensure_policy(
        ds, model_dir, steps, preset=preset, seed=seed, device=device,
        tensorboard_log=tensorboard_log, tb_log_name=f"{task}_{model_dir.name}",
        progress_bar=progress_bar, dataset_key=dataset_key, act_overrides=overrides,
        callback=callback,
    )  # fmt: skip
    trained = "cached" if info["skipped"] else f"trained in {info['wall_time_s']:.0f} s"
    say(f"[execution] {task} {model_dir.name}: model {trained}")
    return policy
