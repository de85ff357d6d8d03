"""The training loop of :class:`~oneact_gym.policies.ActionChunkPolicy`.

One gradient step = one batch of ``batch_size`` episodes, one random start step each (see
:mod:`oneact_gym.policies.dataset`). Around the steps:

* validation L1 on held-out episodes with z = 0 (the inference path) every ``val_every`` steps;
  the best one is saved as a policy folder ``<out_dir>/best`` (what ``ActionChunkPolicy.load
  (out_dir)`` loads);
* a checkpoint ``<out_dir>/checkpoints/last.pt`` every ``checkpoint_every`` steps and at the end:
  model, optimiser, scheduler, step, split, best validation score and every RNG state, written to
  a temporary file and renamed, so a run killed at any moment resumes (``resume=True``) at the
  saved step and draws the same next batch;
* TensorBoard scalars ``loss/l1``, ``loss/kl``, ``loss/total``, ``val/l1``, ``lr``,
  ``grad_norm``, ``samples_per_s`` and, with an eval env, ``eval/success_rate``; the
  hyper-parameters once; one batch's camera images.

A non-finite loss or gradient stops training with :class:`NonFiniteLossError`, naming the step,
before anything is written over the last good checkpoint.
"""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from oneact_gym.policies.action_chunk_policy import _atomic_write_bytes
from oneact_gym.policies.dataset import ChunkDataset

if TYPE_CHECKING:
    import gymnasium as gym

    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy

__all__ = [
    "CHECKPOINT_VERSION",
    "NonFiniteLossError",
    "checkpoint_path",
    "next_run_dir",
    "rollout_success_rate",
    "train",
]

CHECKPOINT_VERSION = 1


class NonFiniteLossError(RuntimeError):
    """The loss or the gradient norm became NaN/inf; training stopped."""


def checkpoint_path(out_dir: str | os.PathLike) -> Path:
    """``<out_dir>/checkpoints/last.pt``."""
    return Path(out_dir) / "checkpoints" / "last.pt"


def next_run_dir(root: str | os.PathLike, name: str) -> Path:
    """``root/<name>_<n>`` with ``n`` one more than the largest existing (SB3's habit)."""
    root = Path(root)
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)$")
    n = 0
    if root.is_dir():
        for p in root.iterdir():
            m = pattern.match(p.name)
            if m and p.is_dir():
                n = max(n, int(m.group(1)))
    return root / f"{name}_{n + 1}"


def rollout_success_rate(
    policy: ActionChunkPolicy,
    env: gym.Env,
    n_episodes: int = 10,
    seed: int = 1000,
    replan_every: int | None = None,
    max_steps: int = 10_000,
) -> float:
    """Success rate of plain chunking: query a chunk, execute ``replan_every`` (default H) of its
    actions open-loop, query again. Episode ``i`` resets with ``seed + i``; success is
    ``info["is_success"]`` at any step. A single (non-vector) env.

    The full evaluation (ensembling modes, many envs) lives in the evaluation module; this loop
    is what training uses for ``eval/success_rate``.
    """
    every = replan_every or policy.chunk_size
    if not 1 <= every <= policy.chunk_size:
        raise ValueError(f"replan_every must be in 1..{policy.chunk_size}, got {every}")
    wins = 0
    for i in range(n_episodes):
        obs, info = env.reset(seed=seed + i)
        success = bool(info.get("is_success", False))
        chunk = None
        for t in range(max_steps):
            if t % every == 0:
                chunk = policy.predict_chunk(obs)[0]
            obs, _, terminated, truncated, info = env.step(chunk[t % every])
            success = success or bool(info.get("is_success", False))
            if terminated or truncated:
                break
        wins += int(success)
    return wins / max(n_episodes, 1)


def _lr_lambda(schedule: str, warmup: int, total: int) -> Callable[[int], float]:
    def f(step: int) -> float:
        if warmup and step < warmup:
            return (step + 1) / warmup
        if schedule == "cosine":
            span = max(total - warmup, 1)
            frac = min(max(step - warmup, 0) / span, 1.0)
            return 0.5 * (1.0 + math.cos(math.pi * frac))
        return 1.0

    return f


def _make_optimizer(policy: ActionChunkPolicy) -> torch.optim.Optimizer:
    cfg = policy.config
    backbone = policy.model.backbone_parameters()
    bb_ids = {id(p) for p in backbone}
    rest = [p for p in policy.model.parameters() if id(p) not in bb_ids and p.requires_grad]
    groups: list[dict[str, Any]] = [{"params": rest, "lr": cfg.lr}]
    if backbone:
        if cfg.lr_backbone > 0:
            groups.append({"params": backbone, "lr": cfg.lr_backbone})
        else:
            for p in backbone:
                p.requires_grad_(False)
    return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)


def _rng_state(gen: torch.Generator) -> dict[str, Any]:
    state = {"sampler": gen.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(gen: torch.Generator, state: dict[str, Any]) -> None:
    gen.set_state(state["sampler"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _check_dataset(policy: ActionChunkPolicy, ds: ChunkDataset) -> None:
    cfg = policy.config
    src = ds.source or "the dataset"
    if ds.state_dim != policy.state_dim or ds.action_dim != policy.action_dim:
        raise ValueError(
            f"{src}: state/action sizes {ds.state_dim}/{ds.action_dim} differ from the policy's "
            f"{policy.state_dim}/{policy.action_dim}"
        )
    if cfg.use_scene and ds.scene_dim != policy.scene_dim:
        raise ValueError(
            f"{src}: scene size {ds.scene_dim} but the policy reads {policy.scene_dim} "
            f"(task {policy.task!r} vs dataset task {ds.task!r})"
        )
    missing = [c for c in cfg.cameras if c not in ds.cameras]
    if missing:
        raise ValueError(
            f"{src}: no images for cameras {missing} that the policy reads (loaded cameras: "
            f"{list(ds.cameras)})"
        )
    if cfg.cameras and tuple(ds.image_size or ()) != tuple(cfg.image_size):
        raise ValueError(
            f"{src}: images are {ds.image_size} but the policy expects {cfg.image_size}: "
            f"build the policy with image_size={ds.image_size}"
        )


def _cam_indices(policy: ActionChunkPolicy, ds: ChunkDataset) -> torch.Tensor | None:
    if not policy.config.cameras:
        return None
    return torch.tensor([ds.cameras.index(c) for c in policy.config.cameras])


def _select_cams(batch: Any, idx: torch.Tensor | None, n_loaded: int) -> Any:
    """Keep the policy's cameras, in its order, when the dataset loaded others too."""
    if idx is None or batch.images is None:
        return batch
    if len(idx) != n_loaded or not torch.equal(idx, torch.arange(n_loaded)):
        batch.images = batch.images[:, idx]
    return batch


def train(
    policy: ActionChunkPolicy,
    dataset: str | os.PathLike | ChunkDataset,
    total_steps: int,
    *,
    eval_env: gym.Env | None = None,
    eval_every: int = 1000,
    n_eval_episodes: int = 10,
    eval_seed: int = 1000,
    progress_bar: bool = True,
    tensorboard_log: str | os.PathLike | None = "runs/",
    tb_log_name: str = "act",
    out_dir: str | os.PathLike | None = None,
    resume: bool = False,
    checkpoint_every: int = 500,
    val_fraction: float = 0.1,
    val_every: int = 250,
    val_samples: int = 512,
    log_every: int = 50,
    seed: int | None = None,
    restore_best: bool = False,
    torch_threads: int | str | None = "auto",
    callback: Callable[[dict[str, Any]], bool | None] | None = None,
) -> ActionChunkPolicy:
    """Train ``policy`` on ``dataset`` up to ``total_steps`` gradient steps.

    Args:
        policy: the policy (its statistics are computed from ``dataset`` if it has none).
        dataset: a dataset folder or a loaded :class:`ChunkDataset`.
        total_steps: the step count to reach; a resumed run continues from its saved step.
        eval_env: a single env for ``eval/success_rate`` (plain chunking), optional.
        eval_every: steps between evaluations (and one at the end).
        n_eval_episodes: episodes per evaluation, seeds ``eval_seed ..``.
        eval_seed: reset seed of the first evaluation episode.
        progress_bar: show a tqdm bar.
        tensorboard_log: TensorBoard root; the run logs to ``<root>/<tb_log_name>_<n>``
            (a resumed run keeps its folder). ``None`` logs nothing.
        tb_log_name: run name prefix.
        out_dir: where ``checkpoints/last.pt`` and ``best/`` go; ``None`` keeps nothing on disk.
        resume: continue from ``<out_dir>/checkpoints/last.pt`` if it exists (else start anew).
        checkpoint_every: steps between checkpoints (and one at the end).
        val_fraction: fraction of episodes held out for ``val/l1``.
        val_every: steps between validations (and one at the end).
        val_samples: at most this many fixed (episode, start) samples for validation.
        log_every: steps between TensorBoard training scalars (averaged over the interval).
        seed: seeds the split, the batch sampler, dropout and the CVAE noise (default: the
            policy's seed). Same seed + same data -> same weights on CPU.
        restore_best: end with the best-validation weights instead of the last ones.
        torch_threads: intra-op threads while training on CPU (restored afterwards). ``None``
            leaves torch's setting; ``"auto"`` uses 1 thread for the state-input variant on
            CPU (on the 2-core machine a second thread gained 1.6x when idle, but with another
            torch job running the spinning OpenMP threads slowed a step from 0.1 s to 3.3 s;
            docs/act.md) and torch's setting for camera models and GPUs.
        callback: called after every step with ``{"step", "losses", "batch", "policy"}``;
            returning ``False`` stops training early (a checkpoint is written).

    Returns:
        ``policy``, trained.
    """
    if total_steps < 0:
        raise ValueError(f"total_steps must be >= 0, got {total_steps}")
    if resume and out_dir is None:
        raise ValueError("resume=True needs out_dir (where the checkpoint lives)")
    for name, value in (
        ("eval_every", eval_every),
        ("checkpoint_every", checkpoint_every),
        ("val_every", val_every),
        ("log_every", log_every),
    ):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    seed = policy.seed if seed is None else int(seed)
    if torch_threads == "auto":
        small = not policy.config.cameras and policy.device.type == "cpu"
        torch_threads = 1 if small else None
    if torch_threads is not None:
        if not isinstance(torch_threads, int) or torch_threads < 1:
            raise ValueError(f"torch_threads must be >= 1 or None, got {torch_threads}")
        previous = torch.get_num_threads()
        torch.set_num_threads(int(torch_threads))
        try:
            return train(
                policy,
                dataset,
                total_steps,
                eval_env=eval_env,
                eval_every=eval_every,
                n_eval_episodes=n_eval_episodes,
                eval_seed=eval_seed,
                progress_bar=progress_bar,
                tensorboard_log=tensorboard_log,
                tb_log_name=tb_log_name,
                out_dir=out_dir,
                resume=resume,
                checkpoint_every=checkpoint_every,
                val_fraction=val_fraction,
                val_every=val_every,
                val_samples=val_samples,
                log_every=log_every,
                seed=seed,
                restore_best=restore_best,
                torch_threads=None,
                callback=callback,
            )
        finally:
            torch.set_num_threads(previous)
    cfg = policy.config
    dev = policy.device

    if isinstance(dataset, ChunkDataset):
        ds = dataset
    else:
        ds = ChunkDataset.from_folder(dataset, cameras=cfg.cameras, progress=progress_bar)
    _check_dataset(policy, ds)
    if policy.stats is None:
        policy.set_stats(ds.compute_stats())
    if policy.task is None:
        policy.task = ds.task
    cam_idx = _cam_indices(policy, ds)
    n_loaded = len(ds.cameras)

    optimizer = _make_optimizer(policy)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, _lr_lambda(cfg.lr_schedule, cfg.warmup_steps, total_steps)
    )
    gen = torch.Generator().manual_seed(seed)
    train_ids, val_ids = ds.split(val_fraction, seed=seed)
    step = 0
    best_val, best_step = math.inf, -1
    run_dir: Path | None = None
    ckpt = checkpoint_path(out_dir) if out_dir is not None else None
    resumed = False

    if resume and ckpt is not None and ckpt.is_file():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        if int(state.get("version", -1)) != CHECKPOINT_VERSION:
            raise ValueError(f"{ckpt}: checkpoint version {state.get('version')!r} unsupported")
        if state["config"] != cfg.to_dict():
            diff = sorted(k for k in state["config"] if state["config"][k] != cfg.to_dict().get(k))
            raise ValueError(
                f"{ckpt}: written with a different config (fields {diff} differ); resume with "
                "ActionChunkPolicy.from_checkpoint(out_dir) or start a new out_dir"
            )
        if state["dataset_fingerprint"] != ds.fingerprint():
            raise ValueError(
                f"{ckpt}: the checkpoint was trained on other data than {ds.source or 'this'} "
                "dataset; resume with the same dataset or start a new out_dir"
            )
        policy.model.load_state_dict(state["model"])
        policy.set_stats(state["record"]["stats"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        _set_rng_state(gen, state["rng"])
        step = int(state["step"])
        best_val, best_step = float(state["best_val"]), int(state["best_step"])
        train_ids, val_ids = state["train_ids"], state["val_ids"]
        run_dir = Path(state["run_dir"]) if state.get("run_dir") else None
        resumed = True
    else:
        torch.manual_seed(seed)  # dropout and CVAE noise draw from the global generator
        if torch.cuda.is_available():
            torch.cuda.manual_seed_all(seed)

    writer = None
    if tensorboard_log is not None:
        from torch.utils.tensorboard import SummaryWriter

        if run_dir is None:
            run_dir = next_run_dir(tensorboard_log, tb_log_name)
        run_dir.mkdir(parents=True, exist_ok=True)
        # purge_step drops events a killed run logged after its last checkpoint
        writer = SummaryWriter(str(run_dir), purge_step=step if resumed else None)

    val_batch = None
    if val_ids.numel():
        val_batch = ds.fixed_samples(val_ids, cfg.chunk_size, max_samples=val_samples, seed=seed)
        val_batch = _select_cams(val_batch, cam_idx, n_loaded).to(dev)

    def run_validation() -> float:
        policy.model.eval()
        with torch.no_grad():
            l1s, weights = [], []
            for i in range(0, len(val_batch), 256):  # type: ignore[arg-type]
                sub = _slice_batch(val_batch, i, i + 256)
                l1s.append(float(policy.compute_loss(sub, use_posterior=False)["l1"]))
                weights.append(float((~sub.is_pad).sum()))
        policy.model.train()
        return float(np.average(l1s, weights=weights))

    def save_checkpoint() -> None:
        if ckpt is None:
            return
        state = {
            "version": CHECKPOINT_VERSION,
            "config": cfg.to_dict(),
            "record": policy.describe(),
            "model": policy.model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "total_steps": total_steps,
            "rng": _rng_state(gen),
            "best_val": best_val,
            "best_step": best_step,
            "train_ids": train_ids,
            "val_ids": val_ids,
            "run_dir": str(run_dir) if run_dir is not None else None,
            "dataset_fingerprint": ds.fingerprint(),
            "seed": seed,
        }
        _atomic_write_bytes(ckpt, lambda tmp: torch.save(state, tmp))

    best_state: dict[str, torch.Tensor] | None = None

    def keep_best(val: float) -> None:
        nonlocal best_val, best_step, best_state
        best_val, best_step = val, step
        if out_dir is not None:
            policy.save(Path(out_dir) / "best")
        if restore_best:
            best_state = {k: v.detach().clone() for k, v in policy.model.state_dict().items()}

    if writer is not None and not resumed:
        _log_start(writer, policy, ds, total_steps, seed, val_ids, cam_idx, n_loaded)

    bar = None
    if progress_bar:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=step, desc="train ACT", unit="step", leave=False)

    params = [p for p in policy.model.parameters() if p.requires_grad]
    max_norm = cfg.grad_clip_norm if cfg.grad_clip_norm is not None else math.inf
    sums = {"l1": 0.0, "kl": 0.0, "total": 0.0, "grad_norm": 0.0}
    n_acc = 0
    t_interval = time.perf_counter()
    t_start = time.perf_counter()
    start_step = step
    policy.model.train()
    last_val = best_val
    last_eval: float | None = None
    try:
        while step < total_steps:
            batch = ds.sample(cfg.batch_size, cfg.chunk_size, gen, train_ids)
            batch = _select_cams(batch, cam_idx, n_loaded).to(dev)
            losses = policy.compute_loss(batch)
            values = {k: float(v.detach()) for k, v in losses.items()}
            if not all(math.isfinite(v) for v in values.values()):
                _raise_nonfinite(step + 1, values, ckpt, cfg.lr)
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm))
            if not math.isfinite(grad_norm):
                _raise_nonfinite(step + 1, {**values, "grad_norm": grad_norm}, ckpt, cfg.lr)
            optimizer.step()
            scheduler.step()
            step += 1
            policy.num_timesteps = step
            for k in ("l1", "kl", "total"):
                sums[k] += values[k]
            sums["grad_norm"] += grad_norm
            n_acc += 1

            if writer is not None and (step % log_every == 0 or step == total_steps):
                dt = time.perf_counter() - t_interval
                for k in ("l1", "kl", "total"):
                    writer.add_scalar(f"loss/{k}", sums[k] / n_acc, step)
                writer.add_scalar("grad_norm", sums["grad_norm"] / n_acc, step)
                writer.add_scalar("lr", optimizer.param_groups[0]["lr"], step)
                writer.add_scalar("samples_per_s", n_acc * cfg.batch_size / max(dt, 1e-9), step)
            if step % log_every == 0 or step == total_steps:
                if bar is not None:
                    bar.set_postfix(l1=f"{sums['l1'] / n_acc:.4f}", kl=f"{sums['kl'] / n_acc:.3f}")
                sums = dict.fromkeys(sums, 0.0)
                n_acc = 0
                t_interval = time.perf_counter()

            if step % val_every == 0 or step == total_steps:
                if val_batch is not None:
                    last_val = run_validation()
                    if writer is not None:
                        writer.add_scalar("val/l1", last_val, step)
                    if last_val < best_val:
                        keep_best(last_val)
                elif step == total_steps or step % checkpoint_every == 0:
                    keep_best(math.inf)  # no validation episodes: "best" is the latest
            if eval_env is not None and (step % eval_every == 0 or step == total_steps):
                last_eval = rollout_success_rate(policy, eval_env, n_eval_episodes, eval_seed)
                policy.model.train()
                if writer is not None:
                    writer.add_scalar("eval/success_rate", last_eval, step)
            if step % checkpoint_every == 0 or step == total_steps:
                save_checkpoint()
            if bar is not None:
                bar.update(1)
            if callback is not None:
                keep_going = callback(
                    {"step": step, "losses": values, "batch": batch, "policy": policy}
                )
                if keep_going is False:
                    save_checkpoint()
                    break
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.flush()
            writer.close()
        policy.model.eval()

    if restore_best and best_state is not None:
        policy.model.load_state_dict(best_state)
    elapsed = time.perf_counter() - t_start
    done = step - start_step
    if progress_bar and done:
        msg = (
            f"trained {done} steps in {elapsed:.1f} s "
            f"({done * cfg.batch_size / max(elapsed, 1e-9):.0f} samples/s)"
        )
        if math.isfinite(best_val):
            msg += f", best val/l1 {best_val:.4f} at step {best_step}"
        if last_eval is not None:
            msg += f", eval success {last_eval:.0%}"
        print(msg)
    policy.train_summary = {
        "steps": step,
        "steps_this_call": done,
        "wall_time_s": elapsed,
        "best_val_l1": best_val,
        "best_step": best_step,
        "last_val_l1": last_val,
        "last_eval_success_rate": last_eval,
        "run_dir": str(run_dir) if run_dir is not None else None,
    }
    return policy


def _slice_batch(batch: Any, lo: int, hi: int) -> Any:
    from oneact_gym.policies.dataset import ChunkBatch

    return ChunkBatch(
        state=batch.state[lo:hi],
        scene=batch.scene[lo:hi],
        images=None if batch.images is None else batch.images[lo:hi],
        action=batch.action[lo:hi],
        is_pad=batch.is_pad[lo:hi],
        episode=batch.episode[lo:hi],
        start=batch.start[lo:hi],
    )


def _raise_nonfinite(step: int, values: dict[str, float], ckpt: Path | None, lr: float) -> None:
    shown = ", ".join(f"{k}={v:.4g}" for k, v in values.items())
    kept = (
        f"the last good checkpoint is kept at {ckpt}"
        if ckpt is not None and ckpt.is_file()
        else "no checkpoint had been written yet"
    )
    raise NonFiniteLossError(
        f"non-finite loss at step {step} ({shown}); training stopped and {kept}. "
        f"Lower lr (now {lr:g}) or set grad_clip_norm, and check the dataset for outliers"
    )


def _log_start(
    writer: Any,
    policy: ActionChunkPolicy,
    ds: ChunkDataset,
    total_steps: int,
    seed: int,
    val_ids: torch.Tensor,
    cam_idx: torch.Tensor | None,
    n_loaded: int,
) -> None:
    import json

    from torch.utils.tensorboard.summary import hparams

    cfg = policy.config
    hp: dict[str, Any] = {}
    for k, v in cfg.to_dict().items():
        hp[k] = v if isinstance(v, (int, float, str, bool)) else str(v)
    hp.update(
        total_steps=total_steps,
        seed=seed,
        task=str(policy.task),
        n_episodes=ds.n_episodes,
        n_val_episodes=int(val_ids.numel()),
        device=str(policy.device),
    )
    exp, ssi, sei = hparams(hp, {"val/l1": 0.0, "eval/success_rate": 0.0})
    fw = writer._get_file_writer()
    for summary in (exp, ssi, sei):
        fw.add_summary(summary)
    writer.add_text("config", "```\n" + json.dumps(hp, indent=2) + "\n```", 0)
    if cfg.cameras and ds.images is not None:
        g = torch.Generator().manual_seed(seed + 1)  # own generator: logging must not shift RNG
        batch = _select_cams(ds.sample(8, cfg.chunk_size, g), cam_idx, n_loaded)
        for j, cam in enumerate(cfg.cameras):
            writer.add_images(f"batch/{cam}", batch.images[:, j], 0, dataformats="NHWC")
