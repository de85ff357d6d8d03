"""Seeded success-rate evaluation of any policy with stable-baselines3's ``predict``.

:func:`evaluate_success` runs ``n_episodes`` episodes on ``n_envs`` independent envs and batches
the policy call over them. Episode ``i`` always resets with seed ``seed + i`` on whichever env
is free, so the scenes (and, for a deterministic policy, the outcomes) do not depend on
``n_envs``. An episode ends when the env terminates (success, with ``terminate_on_success``) or
truncates (time limit); it is a success if ``info["is_success"]`` was true at any step.

If the policy is a :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper` (or anything with a
``last_diagnostics`` dict holding ``reset_triggered`` and ``k``), the per-episode number of
ensembling resets and the mean position k are recorded too. Every episode's executed targets
give its smoothness (:mod:`~oneact_gym.evaluation.smoothness`: RMS jerk, total variation, the
largest step, and -- where ``last_diagnostics`` holds ``new_chunk``, per env -- the jump at chunk
switches).

The loop is written by hand rather than on a gymnasium vector env's autoreset, because autoreset
cannot give each new episode its own seed; a :class:`gymnasium.vector.SyncVectorEnv` is accepted
and its sub-envs are driven the same way.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from oneact_gym._text import plural
from oneact_gym.evaluation.smoothness import (
    SMOOTHNESS_METRICS,
    control_period_s,
    episode_smoothness,
    mean_smoothness,
    target_positions,
)
from oneact_gym.evaluation.statistics import wilson_interval

__all__ = [
    "EvalResult",
    "evaluate_success",
    "log_to_tensorboard",
    "stack_observations",
]


@dataclass
class EvalResult:
    """What :func:`evaluate_success` measured.

    Attributes:
        success_rate: fraction of successful episodes, in ``[0, 1]``.
        n_episodes: episodes run.
        n_successes: successful episodes.
        ci95: 95 % Wilson interval of ``success_rate``.
        successes: per-episode success flags (episode ``i`` used seed ``seeds[i]``).
        episode_lengths: per-episode control steps.
        seeds: per-episode reset seeds.
        resets_per_episode: per-episode ensembling resets (empty if the policy reports none).
        mean_k_position: per-episode mean position k (NaN where not defined, e.g. plain
            chunking; empty if the policy reports no diagnostics).
        wall_time_s: wall time of the evaluation [s].
        videos: paths of the mp4 files written.
        episode_smoothness: metric -> per-episode values (``jerk_rms`` [m/s^3], ``atv``
            [m/step], ``max_step_m`` [m], ``switch_jump_m`` [m]; NaN where undefined;
            :mod:`~oneact_gym.evaluation.smoothness`); empty in results of earlier releases.
    """

    success_rate: float
    n_episodes: int
    n_successes: int
    ci95: tuple[float, float]
    successes: list[bool]
    episode_lengths: list[int]
    seeds: list[int]
    resets_per_episode: list[int] = field(default_factory=list)
    mean_k_position: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0
    videos: list[str] = field(default_factory=list)
    episode_smoothness: dict[str, list[float]] = field(default_factory=dict)

    @property
    def mean_episode_length(self) -> float:
        """Mean episode length [control steps]."""
        return float(np.mean(self.episode_lengths)) if self.episode_lengths else float("nan")

    @property
    def mean_resets(self) -> float:
        """Mean ensembling resets per episode (NaN without diagnostics)."""
        return float(np.mean(self.resets_per_episode)) if self.resets_per_episode else math.nan

    @property
    def mean_k(self) -> float:
        """Mean position k over episodes where it is defined (NaN otherwise)."""
        ks = np.asarray(self.mean_k_position, dtype=float)
        ks = ks[np.isfinite(ks)]
        return float(ks.mean()) if ks.size else math.nan

    @property
    def smoothness(self) -> dict[str, float]:
        """Metric -> mean over episodes of the finite per-episode values (NaN where none is;
        every metric NaN for results of earlier releases)."""
        return mean_smoothness(self.episode_smoothness)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes ``None``) with the summary properties added."""
        d = asdict(self)
        d["ci95"] = list(self.ci95)
        d["mean_episode_length"] = self.mean_episode_length
        d["mean_resets"] = self.mean_resets
        d["mean_k"] = self.mean_k
        d["smoothness"] = self.smoothness
        return _nan_to_none(d)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvalResult:
        """Inverse of :meth:`to_dict`."""
        names = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in names}
        kw["ci95"] = tuple(kw["ci95"])
        kw["mean_k_position"] = [
            math.nan if v is None else v for v in kw.get("mean_k_position", [])
        ]
        kw["episode_smoothness"] = {
            name: [math.nan if v is None else float(v) for v in values]
            for name, values in (kw.get("episode_smoothness") or {}).items()
        }
        return cls(**kw)

    def summary(self) -> str:
        """One line: rate, interval, episodes, length, resets."""
        lo, hi = self.ci95
        text = (
            f"{100 * self.success_rate:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] over "
            f"{plural(self.n_episodes, 'episode')}, mean length {self.mean_episode_length:.1f} "
            "steps"
        )
        if self.resets_per_episode:
            text += f", {self.mean_resets:.2f} resets/episode"
        smooth = self.smoothness_summary()
        return f"{text}; {smooth}" if smooth else text

    def smoothness_summary(self) -> str:
        """``jerk_rms .. m/s^3, atv .. mm/step, max_step .. mm, switch_jump .. mm`` (the metrics
        that are defined; empty for results of earlier releases)."""
        parts = []
        for name, value in self.smoothness.items():
            if not math.isfinite(value):
                continue
            if name == "jerk_rms":
                parts.append(f"jerk_rms {value:.3g} m/s^3")
            else:
                unit = "mm/step" if name == "atv" else "mm"
                parts.append(f"{name.removesuffix('_m')} {1000 * value:.3g} {unit}")
        return ", ".join(parts)


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x


def stack_observations(observations: Sequence[Any]) -> Any:
    """Stack per-env observations (arrays or nested dicts of arrays) along a new first axis."""
    first = observations[0]
    if isinstance(first, Mapping):
        return {k: stack_observations([o[k] for o in observations]) for k in first}
    return np.stack([np.asarray(o) for o in observations])


EnvSource = str | gym.Env | Callable[[], gym.Env] | Sequence[gym.Env] | gym.vector.SyncVectorEnv


def _make_envs(
    env: EnvSource, n_envs: int, env_kwargs: Mapping[str, Any] | None
) -> tuple[list[gym.Env], bool]:
    """The sub-envs to drive and whether this module created (and must close) them."""
    if isinstance(env, str):
        kw = {"terminate_on_success": True, **(env_kwargs or {})}
        return [gym.make(env, **kw) for _ in range(n_envs)], True
    if isinstance(env, gym.vector.SyncVectorEnv):
        return list(env.envs), False
    if isinstance(env, gym.vector.VectorEnv):
        raise TypeError(
            f"{type(env).__name__} is not supported (its sub-envs cannot be reset one by one "
            "with their own seed): pass a SyncVectorEnv, an env id, or an env factory"
        )
    if isinstance(env, gym.Env):
        if n_envs != 1:
            raise ValueError(
                f"one env instance was given but n_envs={n_envs}: pass an env id or a factory "
                "(a callable returning a new env) to run several envs"
            )
        return [env], False
    if callable(env):
        return [env() for _ in range(n_envs)], True
    envs = list(env)
    if not envs or not all(isinstance(e, gym.Env) for e in envs):
        raise TypeError(
            "env must be an env id, an env, a factory, a list of envs or a SyncVectorEnv"
        )
    return envs, False


_VIDEO_FPS = 25.0  # one frame per control step of the 25 Hz Panda envs: real time


def _can_film(env: gym.Env) -> bool:
    """Whether ``env`` gives frames: ``render_cameras()`` (the OneAct envs) or an
    ``rgb_array`` render mode. An env with neither gets no video (warned once), not an error."""
    if hasattr(env.unwrapped, "render_cameras") or env.render_mode == "rgb_array":
        return True
    name = type(env.unwrapped).__name__
    if name not in _WARNED_NO_VIDEO:
        _WARNED_NO_VIDEO.add(name)
        warnings.warn(
            f"no evaluation videos: {name} has neither render_cameras() nor "
            "render_mode='rgb_array' (docs/custom_env.md)",
            stacklevel=2,
        )
    return False


_WARNED_NO_VIDEO: set[str] = set()


class _VideoWriter:
    """Writes the wrist and iso cameras side by side into one mp4 per episode."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = path
        self.fps = fps
        self._writer: Any = None

    def add(self, env: gym.Env) -> None:
        import cv2

        base = env.unwrapped
        if hasattr(base, "render_cameras"):
            frames = list(base.render_cameras().values())
        else:
            frame = env.render()
            if frame is None:
                raise ValueError(
                    "video needs an env with render_cameras() (the OneAct envs) or "
                    "render_mode='rgb_array'"
                )
            frames = [frame]
        h = max(f.shape[0] for f in frames)
        frames = [
            f if f.shape[0] == h else cv2.resize(f, (f.shape[1] * h // f.shape[0], h))
            for f in frames
        ]
        img = np.concatenate(frames, axis=1)
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")
            self._writer = cv2.VideoWriter(
                str(self.path), fourcc, self.fps, (img.shape[1], img.shape[0])
            )
        self._writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


class _Episodes:
    """Per-episode bookkeeping of one evaluation: success, length, ensembling diagnostics,
    the executed targets and chunk switches (for the smoothness)."""

    def __init__(self, n_episodes: int, seed: int) -> None:
        self.n_episodes = n_episodes
        self.seed = seed
        self.successes = [False] * n_episodes
        self.lengths = [0] * n_episodes
        self.resets = [0] * n_episodes
        self.k_sum = [0.0] * n_episodes
        self.k_cnt = [0] * n_episodes
        self.have_diag = False
        self.targets: list[list[np.ndarray]] = [[] for _ in range(n_episodes)]
        self.switches: list[list[bool] | None] = [[] for _ in range(n_episodes)]
        self.smooth: dict[str, list[float]] = {m: [math.nan] * n_episodes
                                               for m in SMOOTHNESS_METRICS}  # fmt: skip

    def started(self, ep: int, info: Mapping[str, Any]) -> None:
        """Episode ``ep`` was reset; a scene can be solved already at reset."""
        self.successes[ep] = bool(info.get("is_success", False))

    def acted(self, ep: int, action: Any, new_chunk: Any = None) -> None:
        """Episode ``ep`` executes ``action``; ``new_chunk``: whether the rule took in a new
        chunk for it (``None``: the executor does not tell)."""
        self.targets[ep].append(target_positions(action))
        flags = self.switches[ep]
        if flags is not None:
            self.switches[ep] = None if new_chunk is None else [*flags, bool(new_chunk)]

    def finished(self, ep: int, period_s: float | None) -> None:
        """Episode ``ep`` ended: its smoothness, and its targets dropped."""
        if self.targets[ep]:
            flags = self.switches[ep]
            m = episode_smoothness(np.stack(self.targets[ep]), period_s, flags)
            for name in SMOOTHNESS_METRICS:
                self.smooth[name][ep] = m[name]
        self.targets[ep], self.switches[ep] = [], None

    def stepped(
        self, ep: int, info: Mapping[str, Any], reset: Any = None, k: float = math.nan
    ) -> int:
        """Record one step of episode ``ep``; returns its length so far [steps]."""
        self.lengths[ep] += 1
        self.successes[ep] = self.successes[ep] or bool(info.get("is_success", False))
        if reset is not None:
            self.resets[ep] += int(bool(reset))
            if np.isfinite(k):
                self.k_sum[ep] += float(k)
                self.k_cnt[ep] += 1
        return self.lengths[ep]

    def result(self, wall_time_s: float, videos: list[str]) -> EvalResult:
        """The :class:`EvalResult` of every episode."""
        n, n_ok = self.n_episodes, int(sum(self.successes))
        k_means = [self.k_sum[i] / self.k_cnt[i] if self.k_cnt[i] else math.nan for i in range(n)]
        return EvalResult(
            success_rate=n_ok / n,
            n_episodes=n,
            n_successes=n_ok,
            ci95=wilson_interval(n_ok, n),
            successes=[bool(s) for s in self.successes],
            episode_lengths=[int(v) for v in self.lengths],
            seeds=[self.seed + i for i in range(n)],
            resets_per_episode=self.resets if self.have_diag else [],
            mean_k_position=k_means if self.have_diag else [],
            wall_time_s=wall_time_s,
            videos=videos,
            episode_smoothness={name: [float(v) for v in values]
                                for name, values in self.smooth.items()},  # fmt: skip
        )


def _diagnostics(
    policy: Any, n: int
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Per-env ``(reset_triggered, position k, new_chunk)`` of the policy's last ``predict``,
    each ``None`` where it does not tell."""
    diag = getattr(policy, "last_diagnostics", None)
    if not isinstance(diag, Mapping):
        return None, None, None
    new = diag.get("new_chunk")
    new = None if new is None else np.asarray(new, dtype=bool).reshape(-1)
    if "reset_triggered" not in diag:
        return None, None, new
    trig = np.asarray(diag["reset_triggered"]).reshape(-1)
    kpos = np.asarray(diag.get("k", np.full((n, 1), np.nan)), dtype=float)
    return trig, kpos.reshape(kpos.shape[0], -1)[:, 0], new


class _Slots:
    """The envs of one evaluation and the episode each runs: episode ``i`` resets with seed
    ``seed + i`` on whichever env frees up first; the first episodes are filmed."""

    def __init__(
        self,
        envs: Sequence[gym.Env],
        book: _Episodes,
        video_dir: str | os.PathLike | None,
        n_video_episodes: int,
        video_prefix: str,
        bar: Any,
    ) -> None:
        self.envs = list(envs)
        self.book = book
        self.video_dir, self.n_video_episodes, self.video_prefix = (
            video_dir,
            n_video_episodes,
            video_prefix,
        )
        self.bar = bar
        n = len(self.envs)
        self.episode_of = [-1] * n  # episode index running on each env, -1 = idle
        self.obs: list[Any] = [None] * n
        self.starts = np.zeros(n, dtype=bool)
        self.writers: list[_VideoWriter | None] = [None] * n
        self.videos: list[str] = []
        self.periods = [control_period_s(e) for e in self.envs]
        self.next_episode = 0
        self.done = 0

    def start(self, i: int) -> None:
        """Reset env ``i`` onto the next episode, if any is left."""
        if self.next_episode >= self.book.n_episodes:
            return
        ep = self.next_episode
        self.next_episode += 1
        self.episode_of[i] = ep
        o, info = self.envs[i].reset(seed=self.book.seed + ep)
        self.obs[i] = o
        self.starts[i] = True
        self.book.started(ep, info)
        if self.video_dir is not None and ep < self.n_video_episodes and _can_film(self.envs[i]):
            path = Path(self.video_dir) / f"{self.video_prefix}_{ep}.mp4"
            self.writers[i] = _VideoWriter(path, _VIDEO_FPS)
            self.writers[i].add(self.envs[i])
            self.videos.append(str(path))

    def step(
        self, i: int, action: Any, reset: Any, k: float, max_steps: int | None,
        new_chunk: Any = None,
    ) -> None:  # fmt: skip
        """Step env ``i`` (if it runs an episode); on the episode's end start the next one."""
        ep = self.episode_of[i]
        if ep < 0:
            return
        self.book.acted(ep, action, new_chunk)
        o, _, terminated, truncated, info = self.envs[i].step(action)
        self.obs[i] = o
        length = self.book.stepped(ep, info, reset, k)
        if self.writers[i] is not None:
            self.writers[i].add(self.envs[i])
        if terminated or truncated or (max_steps is not None and length >= max_steps):
            self._finish(i)
            self.start(i)

    def _finish(self, i: int) -> None:
        self.book.finished(self.episode_of[i], self.periods[i])
        if self.writers[i] is not None:
            self.writers[i].close()
            self.writers[i] = None
        self.episode_of[i] = -1
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        """Close the video files still open (an interrupted evaluation)."""
        for w in self.writers:
            if w is not None:
                w.close()


def _run_episodes(policy: Any, slots: _Slots, deterministic: bool, max_steps: int | None) -> None:
    """Step every env in lockstep, one batched ``predict`` per step, until all episodes end."""
    n = len(slots.envs)
    for i in range(n):
        slots.start(i)
    state = None
    while slots.done < slots.book.n_episodes:
        # idle envs (no episodes left) keep their last observation; their actions are unused
        batch = stack_observations(slots.obs)
        actions, state = policy.predict(
            batch, state=state, episode_start=slots.starts.copy(), deterministic=deterministic
        )
        slots.starts[:] = False
        actions = np.asarray(actions)
        trig, kpos, new = _diagnostics(policy, n)
        if trig is not None:
            slots.book.have_diag = True
        for i in range(n):
            flag = None if new is None else new[i]
            if trig is None:
                slots.step(i, actions[i], None, math.nan, max_steps, flag)
            else:
                slots.step(i, actions[i], trig[i], kpos[i], max_steps, flag)


def _check_policy(policy: Any) -> None:
    if not hasattr(policy, "predict"):
        raise TypeError(
            f"policy must have predict(observation, state, episode_start, deterministic); got "
            f"{type(policy).__name__} (wrap a chunk policy in TemporalEnsembleWrapper)"
        )


def evaluate_success(
    policy: Any,
    env: EnvSource,
    n_episodes: int = 50,
    seed: int = 0,
    n_envs: int = 1,
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    deterministic: bool = True,
    max_steps: int | None = None,
    video_dir: str | os.PathLike | None = None,
    n_video_episodes: int = 0,
    video_prefix: str = "episode",
    progress_bar: bool = False,
    desc: str = "eval",
    tensorboard_log: str | os.PathLike | None = None,
    tb_log_name: str = "eval",
    tb_step: int = 0,
) -> EvalResult:
    """Success rate of ``policy`` over seeded episodes.

    Args:
        policy: any object with SB3's ``predict(observation, state, episode_start,
            deterministic) -> (actions, state)`` taking a batched observation (our
            :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper`, an SB3 model, ...).
        env: an env id (built ``n_envs`` times with ``terminate_on_success=True`` and
            ``env_kwargs``), an env factory, one env (``n_envs`` must be 1), a list of envs or a
            :class:`gymnasium.vector.SyncVectorEnv`. Given envs are not closed.
        n_episodes: episodes to run.
        seed: episode ``i`` resets with seed ``seed + i`` (``run`` and ``bench`` use
            :data:`oneact_gym.tasks.EVAL_SEED`).
        n_envs: envs stepped in lockstep (one batched ``predict`` per step).
        env_kwargs: keyword arguments for ``gym.make`` when ``env`` is an id.
        deterministic: passed to ``predict``.
        max_steps: stop an episode after this many steps even without truncation (``None``: rely
            on the env's time limit).
        video_dir: where to write ``<video_prefix>_<i>.mp4`` for the first episodes.
        n_video_episodes: how many of the first episodes to film (both cameras side by side,
            25 fps; rendering costs ~20-35 ms per camera and step on a CPU).
        video_prefix: file name prefix of the videos.
        progress_bar: show a tqdm bar over episodes.
        desc: progress bar label.
        tensorboard_log: TensorBoard root; the scalars go to ``<root>/<tb_log_name>_<n>`` at
            step ``tb_step`` (see :func:`log_to_tensorboard`). ``None`` logs nothing.
        tb_log_name: run name prefix.
        tb_step: global step of the scalars (e.g. the policy's training steps).

    Returns:
        an :class:`EvalResult`.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if n_video_episodes < 0:
        raise ValueError(f"n_video_episodes must be >= 0, got {n_video_episodes}")
    _check_policy(policy)
    n_envs = min(n_envs, n_episodes) if isinstance(env, str) or callable(env) else n_envs
    envs, owned = _make_envs(env, n_envs, env_kwargs)
    t0 = time.perf_counter()
    bar = None
    if progress_bar:
        from oneact_gym._progress import progress

        bar = progress(total=n_episodes, desc=desc, unit="ep", leave=False)
    book = _Episodes(n_episodes, seed)
    # more envs than episodes: the spare ones would never be reset, so they are not driven
    slots = _Slots(envs[:n_episodes], book, video_dir, n_video_episodes, video_prefix, bar)
    try:
        _run_episodes(policy, slots, deterministic, max_steps)
    finally:
        if bar is not None:
            bar.close()
        slots.close()
        if owned:
            for e in envs:
                e.close()
    result = book.result(time.perf_counter() - t0, slots.videos)
    if tensorboard_log is not None:
        log_to_tensorboard(result, tensorboard_log, tb_log_name, tb_step)
    return result


def log_to_tensorboard(
    result: EvalResult,
    tensorboard_log: str | os.PathLike | Any,
    tb_log_name: str = "eval",
    step: int = 0,
) -> None:
    """Write ``eval/success_rate``, ``eval/episode_length``, ``ensemble/k_position``,
    ``ensemble/resets`` (mean per episode) and ``smoothness/<metric>`` (the means of
    :attr:`EvalResult.smoothness`, SI units) at ``step``.

    ``tensorboard_log`` is a TensorBoard root folder (the run goes to
    ``<root>/<tb_log_name>_<n>``) or an open ``SummaryWriter`` (used as is, not closed).
    """
    writer = tensorboard_log
    own = not hasattr(writer, "add_scalar")
    if own:
        from oneact_gym._runs import next_run_dir
        from oneact_gym.policies.tracking import open_writer

        writer = open_writer(next_run_dir(tensorboard_log, tb_log_name))
    try:
        writer.add_scalar("eval/success_rate", result.success_rate, step)
        writer.add_scalar("eval/episode_length", result.mean_episode_length, step)
        if result.resets_per_episode:
            writer.add_scalar("ensemble/resets", result.mean_resets, step)
        if math.isfinite(result.mean_k):
            writer.add_scalar("ensemble/k_position", result.mean_k, step)
        for name, value in result.smoothness.items():
            if math.isfinite(value):
                writer.add_scalar(f"smoothness/{name}", value, step)
        if result.videos:  # the first rollout of this evaluation, as a video
            from oneact_gym.policies.tracking import add_video_file

            add_video_file(writer, "eval/rollout", result.videos[0], step)
    finally:
        if own:
            writer.close()
