"""The training loop of ACT: gradient steps, with everything else in callbacks.

One gradient step = one batch of ``batch_size`` episodes, one random start step each (see
:mod:`oneact_gym.policies.dataset`): forward, masked L1 + KL, backward, clip, AdamW, scheduler.
After each step the callbacks of :mod:`oneact_gym.policies.callbacks` run: TensorBoard scalars,
validation and the best policy (``<out_dir>/best``), periodic evaluation, checkpoints
(``<out_dir>/checkpoints/last.pt`` + ``prev.pt``), the progress bar, and the user's
``callback``. :func:`train` returns a :class:`TrainResult`; it never writes into the policy
except its network's weights (see :meth:`ActionChunkPolicy.learn
<oneact_gym.policies.ActionChunkPolicy.learn>`, which sets the statistics beforehand and keeps
the result).

Interruptions: SIGINT (Ctrl-C) and SIGTERM let the current step finish, write a checkpoint
(atomically, keeping the previous one) and then raise ``KeyboardInterrupt`` (SIGINT) or
``SystemExit(143)`` (SIGTERM); a second signal stops at once. A resumed run (``resume=True``)
continues at the saved step, draws the same next batch and ends with the same weights as an
uninterrupted one. A non-finite loss or gradient stops training with
:class:`NonFiniteLossError`, naming the step, before anything overwrites the last good
checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import numbers
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from oneact_gym._outputs import writes_output
from oneact_gym._progress import progress
from oneact_gym._text import duration
from oneact_gym.policies.callbacks import (
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    ProgressCallback,
    TensorBoardCallback,
    ValidationCallback,
    make_callback,
    next_run_dir,
    rollout_success_rate,
)
from oneact_gym.policies.checkpoint import (
    CHECKPOINT_VERSION,
    Checkpoint,
    checkpoint_path,
    restore_rng_state,
)
from oneact_gym.policies.dataset import ChunkDataset
from oneact_gym.policies.devices import (
    default_train_threads,
    requested_threads,
    torch_threads,
)
from oneact_gym.policies.distributed import DistributedTraining, from_env
from oneact_gym.policies.feature_cache import (
    KeypointCache,
    build_keypoint_cache,
    check_two_stage_under_ddp,
    frozen_by,
)
from oneact_gym.policies.pretrain import PretrainResult, pretrain_keypoints
from oneact_gym.policies.train_state import TrainablePolicy, TrainResult, TrainState

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = [
    "CHECKPOINT_VERSION",
    "NonFiniteLossError",
    "TrainResult",
    "TrainSettings",
    "check_dataset",
    "check_resume",
    "checkpoint_path",
    "next_run_dir",
    "rollout_success_rate",
    "train",
]


class NonFiniteLossError(RuntimeError):
    """The loss or the gradient norm became NaN/inf; training stopped."""


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """How a run trains around its gradient steps (validated at construction).

    Attributes:
        eval_every: steps between evaluations on ``eval_env`` (and one at the end).
        n_eval_episodes: episodes per evaluation, reset seeds ``eval_seed ..``.
        eval_seed: reset seed of the first evaluation episode.
        progress_bar: show a tqdm bar.
        verbose: print what the run will cost after its first steps (inputs, parameter count,
            time per step, estimated total) and the "trained N steps ..." line at the end;
            ``None`` follows ``progress_bar``.
        tensorboard_log: TensorBoard root; the run logs to ``<root>/<tb_log_name>_<n>`` (a
            resumed run keeps its folder). ``None`` logs nothing.
        tb_log_name: run name prefix.
        out_dir: where ``checkpoints/last.pt`` and ``best/`` go; ``None`` keeps nothing on disk.
        checkpoint_every: steps between checkpoints (and one at the end).
        val_fraction: fraction of episodes held out for ``val/l1``.
        val_every: steps between validations (and one at the end).
        val_samples: at most this many fixed (episode, start) samples for validation.
        log_every: steps between TensorBoard training scalars (averaged over the interval).
        seed: seeds the split, the batch sampler, dropout and the CVAE noise (default: the
            policy's seed). Same seed + same data -> same weights on CPU.
        restore_best: end with the best-validation weights instead of the last ones.
        torch_threads: intra-op threads while training (restored afterwards). ``None`` leaves
            torch's setting; ``"auto"`` uses the command's ``--threads`` where it gave one
            (:func:`~oneact_gym.policies.devices.requested_threads`), else for the
            state-input variant on CPU
            :func:`~oneact_gym.policies.devices.default_train_threads` (2 where the process
            may use two cores), also for the ResNet camera models on CPU, 1 for the ``conv``
            camera net on CPU, and torch's setting on GPUs.
    """

    eval_every: int = 1000
    n_eval_episodes: int = 10
    eval_seed: int = 1000
    progress_bar: bool = True
    verbose: bool | None = None
    tensorboard_log: str | os.PathLike | None = "runs/"
    tb_log_name: str = "act"
    out_dir: str | os.PathLike | None = None
    checkpoint_every: int = 500
    val_fraction: float = 0.1
    val_every: int = 250
    val_samples: int = 512
    log_every: int = 50
    seed: int | None = None
    restore_best: bool = False
    torch_threads: int | str | None = "auto"

    def __post_init__(self) -> None:
        for name in (
            "eval_every",
            "checkpoint_every",
            "val_every",
            "log_every",
            "val_samples",
            "n_eval_episodes",
        ):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        threads = self.torch_threads
        if threads not in ("auto", None) and (not _is_int(threads) or threads < 1):
            raise ValueError(f"torch_threads must be >= 1, 'auto' or None, got {threads!r}")

    @property
    def is_verbose(self) -> bool:
        """Whether the cost and summary lines are printed."""
        return self.progress_bar if self.verbose is None else bool(self.verbose)

    def threads_for(self, policy: TrainablePolicy) -> int | None:
        """The thread count ``torch_threads`` means for ``policy`` (``None``: unchanged)."""
        if self.torch_threads == "auto":
            requested = requested_threads()  # the command's --threads
            if requested is not None:
                return requested
            cfg = policy.config
            if policy.device.type != "cpu":
                return None
            if not cfg.cameras:
                return default_train_threads()
            # the shallow conv net: 236 vs 719 ms/step on 1 vs 2 threads with other jobs
            # running (docs/act.md), measured before OMP_WAIT_POLICY=PASSIVE. The ResNet trunks
            # (cpu-pixels since #24: 680 vs 410 ms/step on the idle VM) take two, as state
            # input does, capped there: the count is part of what makes the weights
            if getattr(cfg, "backbone", None) == "conv":
                return 1
            return default_train_threads()
        return None if self.torch_threads is None else int(self.torch_threads)


def check_dataset(policy: TrainablePolicy, ds: ChunkDataset) -> None:
    """Raise ``ValueError`` (with the fix) unless ``ds`` has what ``policy`` reads."""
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


def check_resume(ckpt: Checkpoint, policy: TrainablePolicy, ds: ChunkDataset) -> None:
    """Raise ``ValueError`` (with the fix) unless ``ckpt`` continues ``policy`` on ``ds``."""
    saved, now = ckpt.state["config"], policy.config.to_dict()
    if saved != now:
        diff = sorted(k for k in saved if saved[k] != now.get(k))
        raise ValueError(
            f"{ckpt.path}: written with a different config (fields {diff} differ); resume with "
            "ActionChunkPolicy.from_checkpoint(out_dir) or start a new out_dir"
        )
    if ckpt.state["dataset_fingerprint"] != ds.fingerprint():
        raise ValueError(
            f"{ckpt.path}: the checkpoint was trained on other data than {ds.source or 'this'} "
            "dataset; resume with the same dataset or start a new out_dir"
        )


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


def _make_optimizer(policy: TrainablePolicy) -> torch.optim.Optimizer:
    cfg = policy.config
    bb_ids = {id(p) for p in policy.model.backbone_parameters()}
    # a frozen encoder (requires_grad off, ACTModel.freeze_encoder) gets no optimiser state
    backbone = [p for p in policy.model.backbone_parameters() if p.requires_grad]
    rest = [p for p in policy.model.parameters() if id(p) not in bb_ids and p.requires_grad]
    groups: list[dict[str, Any]] = [{"params": rest, "lr": cfg.lr}]
    if backbone:
        if cfg.lr_backbone > 0:
            groups.append({"params": backbone, "lr": cfg.lr_backbone})
        else:
            for p in backbone:
                p.requires_grad_(False)
    return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)


def _camera_index(policy: TrainablePolicy, ds: ChunkDataset) -> torch.Tensor | None:
    if not policy.config.cameras:
        return None
    return torch.tensor([ds.cameras.index(c) for c in policy.config.cameras])


def _start_state(
    policy: TrainablePolicy,
    ds: ChunkDataset,
    total_steps: int,
    settings: TrainSettings,
    ckpt: Checkpoint | None,
) -> TrainState:
    """The run's state at its first step: fresh and seeded, or restored from ``ckpt``.

    The order of the random draws is part of the result (same seed -> same weights): the
    sampler's generator is seeded, the split drawn from its own generator, then the global
    RNG is seeded (or every RNG state restored).
    """
    cfg = policy.config
    seed = policy.seed if settings.seed is None else int(settings.seed)
    train_ids, val_ids = ds.split(settings.val_fraction, seed=seed)
    if ckpt is None and getattr(cfg, "pretrain_steps", 0):
        # before the optimiser: it freezes the backbone where lr_backbone = 0
        _pretrain(policy, ds, train_ids, seed, settings)
    if cfg.freeze_encoder:
        policy.model.freeze_encoder()  # before the optimiser, which then leaves it out
    optimizer = _make_optimizer(policy)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, _lr_lambda(cfg.lr_schedule, cfg.warmup_steps, total_steps)
    )
    generator = torch.Generator().manual_seed(seed)
    state = TrainState(
        policy=policy,
        dataset=ds,
        total_steps=total_steps,
        seed=seed,
        optimizer=optimizer,
        scheduler=scheduler,
        generator=generator,
        train_ids=train_ids,
        val_ids=val_ids,
        camera_index=_camera_index(policy, ds),
        out_dir=Path(settings.out_dir) if settings.out_dir is not None else None,
        fingerprint=ds.fingerprint(),
    )
    if ckpt is not None:
        saved = ckpt.state
        policy.model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        scheduler.load_state_dict(saved["scheduler"])
        restore_rng_state(generator, saved["rng"])
        state.step = int(saved["step"])
        state.best_val, state.best_step = float(saved["best_val"]), int(saved["best_step"])
        state.train_ids, state.val_ids = saved["train_ids"], saved["val_ids"]
        state.run_dir = Path(saved["run_dir"]) if saved.get("run_dir") else None
        state.resumed = True
    else:
        torch.manual_seed(seed)  # dropout and CVAE noise draw from the global generator
        if torch.cuda.is_available():
            torch.cuda.manual_seed_all(seed)
    state.start_step = state.step
    state.last_val = state.best_val
    if frozen_by(cfg, state.step):
        # a two-stage run resumed in its second stage: the optimiser above holds the encoder's
        # parameters (as it did when the run froze them), which now get no gradients
        policy.model.freeze_encoder()
    state.feature_cache = _feature_cache(policy, ds, seed, settings)
    return state


def _freeze_mid_run(state: TrainState, settings: TrainSettings) -> None:
    """The second stage of ``freeze_encoder_at``: freeze the encoder and cache its keypoints
    from the weights it has now (its last gradients go with the next step's ``zero_grad``,
    before any optimiser step)."""
    policy = state.policy
    policy.model.freeze_encoder()
    if settings.is_verbose:
        print(f"step {state.step}: the camera encoder is frozen (freeze_encoder_at)", flush=True)
    state.feature_cache = _feature_cache(policy, state.dataset, state.seed, settings)


@contextlib.contextmanager
def _stage_bar(settings: TrainSettings, total: int, desc: str, unit: str) -> Iterator[Any]:
    """The progress bar of a stage before the first step (``None`` without bars), closed
    when the stage ends, also by an exception."""
    bar = progress(total=total, desc=desc, unit=unit) if settings.progress_bar else None
    try:
        yield bar
    finally:
        if bar is not None:
            bar.close()


def _feature_cache(
    policy: TrainablePolicy, ds: ChunkDataset, seed: int, settings: TrainSettings
) -> KeypointCache | None:
    """The keypoint cache of a frozen encoder with keypoint tokens
    (:mod:`~oneact_gym.policies.feature_cache`), built from the weights training starts from
    (a resumed run's included); ``None`` where the encoder trains or no cache is asked for."""
    cfg = policy.config
    frozen = getattr(policy.model, "encoder_frozen", False)  # from the start, or mid-run
    if not (frozen and cfg.feature_cache_shifts and policy.model.keypoints is not None):
        return None
    n = int(ds.images.shape[0]) if ds.images is not None else 0
    t0 = time.perf_counter()
    with _stage_bar(settings, n, "cache frozen keypoints", "frame") as bar:
        cache = build_keypoint_cache(
            policy.model, ds, _camera_index(policy, ds), cfg.feature_cache_shifts, seed,
            device=policy.device, on_batch=None if bar is None else lambda k: bar.update(k - bar.n),
        )  # fmt: skip
    if settings.is_verbose:
        print(
            f"cached the frozen encoder's keypoints: {n} frames x {cache.versions} versions "
            f"({cache.nbytes / 2**20:.1f} MiB, {duration(time.perf_counter() - t0)})",
            flush=True,
        )
    return cache


def _pretrain(
    policy: TrainablePolicy,
    ds: ChunkDataset,
    train_ids: torch.Tensor,
    seed: int,
    settings: TrainSettings,
) -> PretrainResult:
    """``config.pretrain_steps`` of the spatial autoencoder on the frames of ``train_ids`` (the
    training split; :mod:`oneact_gym.policies.pretrain`), seeded by ``seed``; a bar and a
    summary line."""
    cfg = policy.config
    torch.manual_seed(seed)  # the random shifts
    with _stage_bar(settings, cfg.pretrain_steps, "pretrain camera keypoints", "step") as bar:

        def on_step(step: int, loss: float) -> None:
            if bar is not None:
                bar.update(1)
                if step % 50 == 0:
                    bar.set_postfix(recon=f"{loss:.4f}")

        result = pretrain_keypoints(
            policy.model, ds, train_ids, cfg.pretrain_steps, batch_size=cfg.batch_size,
            lr=cfg.lr, generator=torch.Generator().manual_seed(seed),
            camera_index=_camera_index(policy, ds), device=policy.device, on_step=on_step,
        )  # fmt: skip
    if settings.is_verbose:
        print(
            f"pretrained the camera keypoints: {result.steps} steps of a spatial autoencoder on "
            f"{len(train_ids)} training episodes, reconstruction MSE {result.first_loss:.4f} -> "
            f"{result.last_loss:.4f} ({duration(result.wall_time_s)})",
            flush=True,
        )
    return result


def _callbacks(
    settings: TrainSettings,
    eval_env: gym.Env | None,
    user: Any,
    ckpt: Checkpoint | None,
) -> tuple[CallbackList, ValidationCallback]:
    """The built-in callbacks in the order of the module docstring, then the user's."""
    cbs: list[Any] = []
    if settings.tensorboard_log is not None:
        cbs.append(TensorBoardCallback(settings.tensorboard_log, settings.tb_log_name))
    validation = ValidationCallback(
        settings.val_every, settings.val_samples, settings.checkpoint_every, settings.restore_best
    )
    cbs.append(validation)
    if eval_env is not None:
        every, n, seed = settings.eval_every, settings.n_eval_episodes, settings.eval_seed
        cbs.append(EvalCallback(eval_env, every, n, seed))
    # after a fallback to prev.pt the unusable last.pt must not become the new prev.pt
    cbs.append(CheckpointCallback(settings.checkpoint_every, not (ckpt and ckpt.fell_back)))
    cbs.append(ProgressCallback(settings.progress_bar, settings.is_verbose))
    if user is not None:
        cbs.append(user)
    return CallbackList(cbs), validation


class _Interval:
    """Training losses and grad norm summed between two log steps."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sums = dict.fromkeys(("l1", "kl", "total", "grad_norm"), 0.0)
        self.n = 0
        self.t0 = time.perf_counter()

    def add(self, values: dict[str, float], grad_norm: float) -> None:
        for k in ("l1", "kl", "total"):
            self.sums[k] += values[k]
        self.sums["grad_norm"] += grad_norm
        self.n += 1

    def means(self, lr: float, batch_size: int) -> dict[str, float]:
        dt = time.perf_counter() - self.t0
        out = {k: v / self.n for k, v in self.sums.items()}
        out.update(lr=lr, samples_per_s=self.n * batch_size / max(dt, 1e-9))
        return out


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


def _update(
    state: TrainState,
    params: list[torch.nn.Parameter],
    max_norm: float,
    ddp: DistributedTraining | None = None,
) -> None:
    """One gradient step; sets ``state.step``, ``losses``, ``grad_norm`` and ``batch``.

    Under ``torchrun`` (``ddp``) this rank trains on its shard of the same global batch, the
    gradients are averaged over ranks and the losses too (:mod:`.distributed`)."""
    policy, cfg = state.policy, state.policy.config
    batch = state.dataset.sample(cfg.batch_size, cfg.chunk_size, state.generator, state.train_ids)
    if state.feature_cache is not None:
        batch = state.feature_cache.attach(batch, state.generator)
    if ddp is not None:
        batch = ddp.shard(batch)
    batch = batch.select_cameras(state.camera_index).to(policy.device)
    losses = policy.compute_loss(batch) if ddp is None else ddp.compute_loss(policy, batch)
    values = {k: float(v.detach()) for k, v in losses.items()}
    if ddp is not None:
        values = ddp.mean_values(values)
    if not all(math.isfinite(v) for v in values.values()):
        _raise_nonfinite(state.step + 1, values, state.checkpoint_file, cfg.lr)
    state.optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    grad_norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm))
    if not math.isfinite(grad_norm):
        values = {**values, "grad_norm": grad_norm}
        _raise_nonfinite(state.step + 1, values, state.checkpoint_file, cfg.lr)
    state.optimizer.step()
    state.scheduler.step()
    state.step += 1
    state.losses, state.grad_norm, state.batch = values, grad_norm, batch


class _SignalStop:
    """While active (main thread only), SIGINT and SIGTERM only set :attr:`signum`: the loop
    finishes its step and stops; a second signal raises at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _SignalStop:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous = signal.getsignal(sig)
                if previous is signal.SIG_IGN or previous is None:
                    continue  # ignored, or owned by non-Python code: leave it alone
                self._previous[sig] = previous
                signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            self.__exit__()
            self.raise_for(f"training stopped at once by a second {self.name}")
        self.signum = signum

    @property
    def name(self) -> str | None:
        """``"SIGINT"`` / ``"SIGTERM"`` once a signal arrived."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def raise_for(self, message: str) -> None:
        """Raise what the signal means: ``KeyboardInterrupt`` or ``SystemExit(128 + n)``."""
        if self.signum == signal.SIGINT:
            raise KeyboardInterrupt(message)
        raise SystemExit(128 + int(self.signum or signal.SIGTERM))


def _run(
    state: TrainState,
    callbacks: CallbackList,
    validation: ValidationCallback,
    settings: TrainSettings,
    ddp: DistributedTraining | None = None,
) -> TrainResult:
    """The loop: steps and callbacks until ``total_steps``, a ``False``, or a signal."""
    policy = state.policy
    params = [p for p in policy.model.parameters() if p.requires_grad]
    cfg = policy.config
    max_norm = cfg.grad_clip_norm if cfg.grad_clip_norm is not None else math.inf
    t0 = time.perf_counter()
    stop = _SignalStop()
    callbacks.init_callback(state)
    try:
        with stop:
            callbacks.on_training_start()
            policy.model.train()
            interval = _Interval()
            while state.step < state.total_steps and stop.signum is None:
                if frozen_by(cfg, state.step) and not policy.model.encoder_frozen:
                    _freeze_mid_run(state, settings)
                _update(state, params, max_norm, ddp)
                interval.add(state.losses, state.grad_norm)
                state.logged = None
                if state.at(settings.log_every):
                    lr = state.optimizer.param_groups[0]["lr"]
                    state.logged = interval.means(lr, cfg.batch_size)
                    interval.reset()
                if not callbacks.on_step():
                    state.stopped_early = True
                    break
            state.stop_signal = stop.name
            callbacks.on_training_end()
    finally:
        callbacks.close()
        policy.model.eval()
    if stop.signum is not None:
        ckpt = state.checkpoint_file
        where = (
            f"checkpoint at step {state.step} saved to {ckpt}: continue with resume=True "
            "(oneact-gym train --resume)"
            if ckpt is not None and ckpt.is_file()
            else "nothing saved (no out_dir)"
        )
        message = f"training stopped by {stop.name} at step {state.step}; {where}"
        print(message, file=sys.stderr, flush=True)
        stop.raise_for(message)
    if settings.restore_best and validation.best_weights is not None:
        policy.model.load_state_dict(validation.best_weights)
    return state.result(time.perf_counter() - t0)


@writes_output("settings.out_dir", main_only=True)  # one writer per --out; rank 0 only
def train(
    policy: TrainablePolicy,
    dataset: str | os.PathLike | ChunkDataset,
    total_steps: int,
    settings: TrainSettings | None = None,
    *,
    eval_env: gym.Env | None = None,
    callback: Any = None,
    resume_from: Checkpoint | None = None,
) -> TrainResult:
    """Train ``policy`` on ``dataset`` up to ``total_steps`` gradient steps.

    Args:
        policy: the policy; its normalisation statistics must be set (``ActionChunkPolicy.
            learn`` sets them from the dataset or the checkpoint, then calls this).
        dataset: a dataset folder or a loaded :class:`ChunkDataset`.
        total_steps: the step count to reach; a resumed run continues from its saved step.
        settings: validation, checkpoint, logging and evaluation settings
            (:class:`TrainSettings`; default: its defaults).
        eval_env: a single env for ``eval/success_rate`` (plain chunking), optional.
        callback: a :class:`~oneact_gym.policies.callbacks.BaseCallback`, a function called
            after every step with ``{"step", "losses", "batch", "policy"}`` (returning
            ``False`` stops training; a checkpoint is written), or a list of those.
        resume_from: a checkpoint (:func:`~oneact_gym.policies.checkpoint.load_checkpoint`)
            to continue from: its weights, optimiser, scheduler, RNG states and split.

    Returns:
        What the run learned (:class:`TrainResult`).

    Raises:
        NonFiniteLossError: the loss or the gradient became NaN/inf.
        KeyboardInterrupt: SIGINT arrived (a checkpoint of the last full step is saved).
        SystemExit: SIGTERM arrived (code 143; a checkpoint is saved likewise).
    """
    settings = settings if settings is not None else TrainSettings()
    ddp = from_env()  # a torchrun rank: see oneact_gym.policies.distributed
    if ddp is not None:
        settings = ddp.rank_settings(settings)
        eval_env = eval_env if ddp.is_main else None
    if not _is_int(total_steps) or total_steps < 0:
        raise ValueError(f"total_steps must be an integer >= 0, got {total_steps!r}")
    total_steps = int(total_steps)
    if ddp is not None:
        check_two_stage_under_ddp(
            policy.config, resume_from.state["step"] if resume_from else 0, total_steps
        )
    user = make_callback(callback)
    with torch_threads(settings.threads_for(policy)):
        if isinstance(dataset, ChunkDataset):
            ds = dataset
        else:
            ds = ChunkDataset.from_folder(
                dataset, cameras=policy.config.cameras, progress=settings.progress_bar
            )
        check_dataset(policy, ds)
        if policy.stats is None:
            raise ValueError(
                "the policy has no normalisation statistics: train it with policy.learn(...), "
                "which computes them, or call policy.set_stats(dataset.compute_stats()) first"
            )
        if resume_from is not None:
            check_resume(resume_from, policy, ds)
        state = _start_state(policy, ds, total_steps, settings, resume_from)
        callbacks, validation = _callbacks(settings, eval_env, user, resume_from)
        if ddp is None:
            return _run(state, callbacks, validation, settings)
        ddp.start(policy)
        try:
            return _run(state, callbacks, validation, settings, ddp)
        finally:
            ddp.close()
