"""Training callbacks, stable-baselines3 style: everything around the gradient steps.

The loop (:func:`oneact_gym.policies.training.train`) does only the update; after every step
it calls its callbacks in this order, each reading and updating the shared
:class:`~oneact_gym.policies.train_state.TrainState`:

1. :class:`TensorBoardCallback`: training scalars (``loss/*``, ``grad_norm``, ``lr``,
   ``samples_per_s``) every ``log_every`` steps; hyper-parameters and camera images once;
2. :class:`ValidationCallback`: ``val/l1`` every ``val_every`` steps, the best policy saved
   as ``<out_dir>/best``;
3. :class:`EvalCallback`: ``eval/success_rate`` of plain chunking on an env;
4. :class:`CheckpointCallback`: ``<out_dir>/checkpoints/last.pt`` every ``checkpoint_every``
   steps, at the end, and when the run is stopped (callback or signal);
5. :class:`ProgressCallback`: the tqdm bar, the "what will happen" line, the summary line;
6. the user's ``callback=`` (a :class:`BaseCallback` or a function of
   ``{"step", "losses", "batch", "policy"}``; returning ``False`` stops the run).

No callback draws from the global torch RNG or the batch sampler's generator, so adding or
removing one never changes the trained weights.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from oneact_gym._runs import next_run_dir
from oneact_gym._text import duration
from oneact_gym.policies.checkpoint import rng_state, save_checkpoint
from oneact_gym.policies.feature_cache import crosses_freeze
from oneact_gym.policies.train_state import TrainablePolicy, TrainState

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = [
    "BaseCallback",
    "CallbackList",
    "CheckpointCallback",
    "EvalCallback",
    "FunctionCallback",
    "ProgressCallback",
    "TensorBoardCallback",
    "ValidationCallback",
    "describe_inputs",
    "make_callback",
    "next_run_dir",
    "rollout_success_rate",
]

_VAL_CHUNK = 256  # validation samples per forward pass (bounds memory for camera models)
_ESTIMATE_AFTER = 5  # steps timed before the "what will happen" line


def rollout_success_rate(
    policy: TrainablePolicy,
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


class BaseCallback:
    """A hook into the training loop. Override what you need; ``self.state`` is the run's
    :class:`~oneact_gym.policies.train_state.TrainState` once training starts."""

    def __init__(self) -> None:
        self.state: TrainState | None = None

    def init_callback(self, state: TrainState) -> None:
        """Attach the run's state (called once, before :meth:`on_training_start`)."""
        self.state = state

    def on_training_start(self) -> None:
        """Before the first step of this call."""

    def on_step(self) -> bool:
        """After every gradient step; return ``False`` to stop training."""
        return True

    def on_training_end(self) -> None:
        """After the last step, an early stop or a signal stop (not after an error)."""

    def close(self) -> None:
        """Release resources; always called, errors included."""


class CallbackList(BaseCallback):
    """Several callbacks called in order; training stops when any returns ``False``."""

    def __init__(self, callbacks: Iterable[BaseCallback]) -> None:
        super().__init__()
        self.callbacks = list(callbacks)

    def init_callback(self, state: TrainState) -> None:
        super().init_callback(state)
        for cb in self.callbacks:
            cb.init_callback(state)

    def on_training_start(self) -> None:
        for cb in self.callbacks:
            cb.on_training_start()

    def on_step(self) -> bool:
        keep_going = True
        for cb in self.callbacks:
            keep_going = cb.on_step() is not False and keep_going
        return keep_going

    def on_training_end(self) -> None:
        for cb in self.callbacks:
            cb.on_training_end()

    def close(self) -> None:
        errors = []
        for cb in self.callbacks:
            try:
                cb.close()
            except Exception as exc:  # close the others before reporting
                errors.append(exc)
        if errors:
            raise errors[0]


class FunctionCallback(BaseCallback):
    """Calls ``fn({"step", "losses", "batch", "policy"})`` after every step; ``fn`` returning
    ``False`` stops training (a checkpoint is written)."""

    def __init__(self, fn: Callable[[dict[str, Any]], bool | None]) -> None:
        super().__init__()
        self.fn = fn

    def on_step(self) -> bool:
        s = self.state
        assert s is not None
        info = {"step": s.step, "losses": s.losses, "batch": s.batch, "policy": s.policy}
        return self.fn(info) is not False


def make_callback(callback: Any) -> BaseCallback | None:
    """A :class:`BaseCallback` from ``None``, a callback, a function, or a list of those."""
    if callback is None or isinstance(callback, BaseCallback):
        return callback
    if isinstance(callback, (list, tuple)):
        return CallbackList(c for c in (make_callback(x) for x in callback) if c is not None)
    if callable(callback):
        return FunctionCallback(callback)
    raise TypeError(
        "callback must be a BaseCallback, a function of the step info dict, or a list of "
        f"those; got {type(callback).__name__}"
    )


class ValidationCallback(BaseCallback):
    """``val/l1`` (z = 0, the inference path) on fixed held-out samples; keeps the best.

    Args:
        every: steps between validations (and one at the last step).
        max_samples: at most this many fixed (episode, start) samples.
        save_every_without_val: without validation episodes, "best" is the latest policy,
            saved at validation steps that are also multiples of this (the checkpoint
            interval) or the last step.
        keep_best_weights: keep a copy of the best weights in memory (``restore_best``).
    """

    def __init__(
        self, every: int, max_samples: int, save_every_without_val: int, keep_best_weights: bool
    ) -> None:
        super().__init__()
        self.every = every
        self.max_samples = max_samples
        self.save_every_without_val = save_every_without_val
        self.keep_best_weights = keep_best_weights
        self.best_weights: dict[str, torch.Tensor] | None = None
        self._batch: Any = None

    def on_training_start(self) -> None:
        s = self.state
        assert s is not None
        if s.val_ids.numel():
            batch = s.dataset.fixed_samples(
                s.val_ids, s.policy.config.chunk_size, max_samples=self.max_samples, seed=s.seed
            )
            self._batch = batch.select_cameras(s.camera_index).to(s.policy.device)

    def validate(self) -> float:
        """Mean masked L1 over the validation samples (weighted by their valid steps)."""
        policy = self.state.policy  # type: ignore[union-attr]
        policy.model.eval()
        with torch.no_grad():
            l1s, weights = [], []
            for i in range(0, len(self._batch), _VAL_CHUNK):
                sub = self._batch.rows(i, i + _VAL_CHUNK)
                l1s.append(float(policy.compute_loss(sub, use_posterior=False)["l1"]))
                weights.append(float((~sub.is_pad).sum()))
        policy.model.train()
        return float(np.average(l1s, weights=weights))

    def on_step(self) -> bool:
        s = self.state
        assert s is not None
        if not s.at(self.every):
            return True
        if self._batch is not None:
            s.last_val = self.validate()
            s.scalar("val/l1", s.last_val)
            if s.last_val < s.best_val:
                self._keep_best(s.last_val)
        elif s.step == s.total_steps or s.step % self.save_every_without_val == 0:
            self._keep_best(math.inf)  # no validation episodes: "best" is the latest
        return True

    def _keep_best(self, value: float) -> None:
        s = self.state
        assert s is not None
        s.best_val, s.best_step = value, s.step
        if s.out_dir is not None:
            s.policy.save(s.out_dir / "best", trained_steps=s.step)
        if self.keep_best_weights:
            self.best_weights = {
                k: v.detach().clone() for k, v in s.policy.model.state_dict().items()
            }


class EvalCallback(BaseCallback):
    """``eval/success_rate`` of plain chunking on ``env`` (episodes seeded ``seed ..``)."""

    def __init__(self, env: gym.Env, every: int, n_episodes: int, seed: int) -> None:
        super().__init__()
        self.env, self.every, self.n_episodes, self.seed = env, every, n_episodes, seed

    def on_step(self) -> bool:
        s = self.state
        assert s is not None
        if s.at(self.every):
            s.last_eval = rollout_success_rate(s.policy, self.env, self.n_episodes, self.seed)
            s.policy.model.train()
            s.scalar("eval/success_rate", s.last_eval)
        return True


class CheckpointCallback(BaseCallback):
    """``<out_dir>/checkpoints/last.pt`` every ``every`` steps, at the last step, and when the
    run stops early (a callback's ``False``, SIGINT, SIGTERM); the one before is kept as
    ``prev.pt``.

    Args:
        every: steps between checkpoints.
        keep_previous: ``False`` for a run resumed from ``prev.pt`` (its ``last.pt`` was
            unusable): the first save then overwrites ``last.pt`` and keeps the good
            ``prev.pt``.
    """

    def __init__(self, every: int, keep_previous: bool = True) -> None:
        super().__init__()
        self.every = every
        self._rotate = keep_previous
        self.saved_step: int | None = None

    def on_step(self) -> bool:
        if self.state is not None and self.state.at(self.every):
            self.save()
        return True

    def on_training_end(self) -> None:
        s = self.state
        if s is not None and s.step > s.start_step and self.saved_step != s.step:
            self.save()

    def save(self) -> Path | None:
        """Write the checkpoint of the current step (nothing without ``out_dir``)."""
        s = self.state
        if s is None or s.out_dir is None:
            return None
        policy = s.policy
        state = {
            "config": policy.config.to_dict(),
            "record": policy.describe(trained_steps=s.step),
            "model": policy.model.state_dict(),
            "optimizer": s.optimizer.state_dict(),
            "scheduler": s.scheduler.state_dict(),
            "step": s.step,
            "total_steps": s.total_steps,
            "rng": rng_state(s.generator),
            "best_val": s.best_val,
            "best_step": s.best_step,
            "train_ids": s.train_ids,
            "val_ids": s.val_ids,
            "run_dir": str(s.run_dir) if s.run_dir is not None else None,
            "dataset_fingerprint": s.fingerprint,
            "seed": s.seed,
        }
        path = save_checkpoint(s.out_dir, state, keep_previous=self._rotate)
        self._rotate = True
        self.saved_step = s.step
        return path


class TensorBoardCallback(BaseCallback):
    """Logs to ``<log_root>/<name>_<n>`` (a resumed run keeps its run name).

    A resumed run opens the writer with ``purge_step = step + 1``: events a killed run logged
    after its checkpoint are dropped, the ones at the checkpoint step itself are kept. It logs
    to its run's name under ``log_root``, never to the folder the checkpoint names (a copied
    or moved run folder does not write into the original).
    """

    def __init__(self, log_root: str | os.PathLike, name: str) -> None:
        super().__init__()
        self.log_root, self.name = log_root, name

    def on_training_start(self) -> None:
        from oneact_gym.policies.tracking import open_writer

        s = self.state
        assert s is not None
        if s.run_dir is None:
            s.run_dir = next_run_dir(self.log_root, self.name)
        else:
            # a resumed run keeps its run name, under this root: the checkpoint's path may be
            # the folder a copied or moved run came from, which it must not write into
            s.run_dir = Path(self.log_root) / s.run_dir.name
        s.run_dir.mkdir(parents=True, exist_ok=True)
        purge = s.step + 1 if s.resumed else None
        # TensorBoard, and W&B beside it inside policies.tracking.wandb_tracking (--wandb)
        s.writer = open_writer(s.run_dir, purge_step=purge, main=True)
        if not s.resumed:
            _log_run_start(s)

    def on_step(self) -> bool:
        s = self.state
        if s is not None and s.logged is not None:
            for k in ("l1", "kl", "total"):
                s.scalar(f"loss/{k}", s.logged[k])
            for k in ("grad_norm", "lr", "samples_per_s"):
                s.scalar(k, s.logged[k])
        return True

    def close(self) -> None:
        s = self.state
        if s is not None and s.writer is not None:
            s.writer.flush()
            s.writer.close()
            s.writer = None


def _log_run_start(s: TrainState) -> None:
    """Hyper-parameters (HPARAMS tab and a ``config`` text) and one batch's camera images."""
    from torch.utils.tensorboard.summary import hparams

    policy, ds, cfg = s.policy, s.dataset, s.policy.config
    hp: dict[str, Any] = {}
    for k, v in cfg.to_dict().items():
        hp[k] = v if isinstance(v, (int, float, str, bool)) else str(v)
    hp.update(
        total_steps=s.total_steps,
        seed=s.seed,
        task=str(policy.task),
        n_episodes=ds.n_episodes,
        n_val_episodes=int(s.val_ids.numel()),
        device=str(policy.device),
    )
    exp, ssi, sei = hparams(hp, {"val/l1": 0.0, "eval/success_rate": 0.0})
    fw = s.writer._get_file_writer()
    for summary in (exp, ssi, sei):
        fw.add_summary(summary)
    s.writer.add_text("config", "```\n" + json.dumps(hp, indent=2) + "\n```", 0)
    if hasattr(s.writer, "log_hparams"):  # W&B beside TensorBoard: the same hyper-parameters
        s.writer.log_hparams(hp)
    if cfg.cameras and ds.images is not None:
        g = torch.Generator().manual_seed(s.seed + 1)  # own generator: logging must not shift RNG
        batch = ds.sample(8, cfg.chunk_size, g).select_cameras(s.camera_index)
        for j, cam in enumerate(cfg.cameras):
            s.writer.add_images(f"batch/{cam}", batch.images[:, j], 0, dataformats="NHWC")


def describe_inputs(policy: TrainablePolicy) -> str:
    """``"state + scene (6)"`` / ``"state + cameras wrist, iso (96x96 px)"``."""
    cfg = policy.config
    parts = ["state"]
    if cfg.use_scene:
        parts.append(f"scene ({policy.scene_dim})")
    if cfg.cameras:
        h, w = cfg.image_size
        parts.append(f"cameras {', '.join(cfg.cameras)} ({h}x{w} px)")
    return " + ".join(parts)


class ProgressCallback(BaseCallback):
    """The tqdm bar, and with ``verbose`` two lines: after the first steps, what the run will
    cost (inputs, parameter count, measured time per step, estimated total); at the end, what
    it measured ("trained N steps in T s ...")."""

    def __init__(self, progress_bar: bool, verbose: bool) -> None:
        super().__init__()
        self.progress_bar, self.verbose = progress_bar, verbose
        self._bar: Any = None
        self._t0 = 0.0
        self._estimated = False
        self._stage_t0: float | None = None  # timing the second stage of freeze_encoder_at
        self._stage_from = 0
        self._freeze_at = 0  # the step this run freezes its encoder at; 0: one stage

    def on_training_start(self) -> None:
        s = self.state
        assert s is not None
        if self.progress_bar:
            from oneact_gym._progress import progress

            self._bar = progress(
                total=s.total_steps, initial=s.step, desc="train ACT", unit="step", leave=False
            )
        if crosses_freeze(s.policy.config, s.start_step, s.total_steps):
            self._freeze_at = s.policy.config.two_stage_at
        self._t0 = time.perf_counter()

    def _say(self, line: str) -> None:
        if self._bar is not None:
            self._bar.write(line)
        else:
            print(line, flush=True)

    def on_step(self) -> bool:
        s = self.state
        assert s is not None
        if self._bar is not None:
            if s.logged is not None:
                self._bar.set_postfix(l1=f"{s.logged['l1']:.4f}", kl=f"{s.logged['kl']:.3f}")
            self._bar.update(1)
        if not self.verbose:
            return True
        at = self._freeze_at
        if at and s.step == at + 1:
            # the second stage of a two-stage run: time its steps from here (after the cache)
            self._stage_t0, self._stage_from = time.perf_counter(), s.step
        if self._stage_t0 is not None and s.step - self._stage_from == _ESTIMATE_AFTER:
            per_step = (time.perf_counter() - self._stage_t0) / _ESTIMATE_AFTER
            todo = s.total_steps - at
            self._say(
                f"on the frozen encoder's cached keypoints from step {at}: ~{per_step:.2g} "
                f"s/step -> ~{duration(per_step * todo)} for those {todo} steps"
            )
            self._stage_t0 = None
        done = s.step - s.start_step
        if not self._estimated and (done >= _ESTIMATE_AFTER or s.step == s.total_steps):
            self._estimated = True
            self._say(self._cost_line(time.perf_counter() - self._t0, done))
        return True

    def _cost_line(self, elapsed: float, done: int) -> str:
        """What the run will cost, from its first ``done`` steps (``elapsed`` s); a run that
        crosses ``freeze_encoder_at`` gets the first stage's cost, the second is timed later."""
        s = self.state
        assert s is not None
        import torch

        per_step = elapsed / done
        todo = s.total_steps - s.start_step
        n_params = sum(p.numel() for p in s.policy.model.parameters())
        dev = s.policy.device
        n = torch.get_num_threads()
        on = f"{dev} ({n} thread{'s' if n != 1 else ''})" if dev.type == "cpu" else str(dev)
        line = (
            f"training ACT on {on}: inputs {describe_inputs(s.policy)}, "
            f"{n_params / 1e6:.2f} M parameters, batch {s.policy.config.batch_size}; "
        )
        at = self._freeze_at
        if at:
            first = at - s.start_step
            return line + (
                f"~{per_step:.2g} s/step -> ~{duration(per_step * first)} for the {first} "
                f"end-to-end steps; then {s.total_steps - at} steps on the frozen encoder "
                f"(freeze_encoder_at={at}), timed when they start"
            )
        return line + f"~{per_step:.2g} s/step -> ~{duration(per_step * todo)} for {todo} steps"

    def on_training_end(self) -> None:
        s = self.state
        assert s is not None
        self.close()
        done = s.step - s.start_step
        if not self.verbose or not done or s.stop_signal is not None:
            return
        elapsed = time.perf_counter() - self._t0
        rate = done * s.policy.config.batch_size / max(elapsed, 1e-9)
        msg = f"trained {done} steps in {elapsed:.1f} s ({rate:.0f} samples/s)"
        if math.isfinite(s.best_val):
            msg += f", best val/l1 {s.best_val:.4f} at step {s.best_step}"
        if s.last_eval is not None:
            msg += f", eval success {s.last_eval:.0%}"
        self._say(msg)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
