"""The field's execution rules beside the paper's: CogACT's adaptive ensemble, LeRobot's async.

Both are numpy-only and keep the interface of :class:`~oneact_gym.execution.ensembler.
TemporalEnsembler` that :class:`~oneact_gym.wrappers.temporal_ensemble.TemporalEnsembleWrapper`
drives (``needs_chunk``, ``update(chunks)``, ``reset``, ``diagnostics``, ``episode_stats``), so
``TemporalEnsembleWrapper(policy, mode="cogact")`` / ``mode="async"`` run them around any chunk
policy. ``chunk_m`` (execute the first ``m`` actions, re-query) is the ensembler's plain chunking
with ``n_action_steps = m``; ``bid`` needs sampled chunks and lives in
:mod:`oneact_gym.execution.bidirectional`; ``consensus`` (this project's own rule: ``chunk_m``
averaging the overlapping chunks that agree with the newest) lives in
:mod:`oneact_gym.execution.consensus`. Every mode that runs them is an entry of
:mod:`oneact_gym.execution.registry`; the shared base :class:`~oneact_gym.execution.base.ChunkRule`
is in :mod:`oneact_gym.execution.base`. ``docs/ensembling.md`` writes every rule down.

CogACT (``cogact``; CogACT's ``AdaptiveEnsembler``, ``sim_cogact/adaptive_ensemble.py``)
---------------------------------------------------------------------------------------
At step ``t`` the candidates for step ``t`` are ``c_s[t - s]`` for the last ``horizon`` chunks
``s`` (``horizon`` defaults to the chunk size: the window of the temporal ensembler), newest
``c_t[0]`` last. With ``u = (a - action_offset) / action_scale`` (the normalized action: our
actions are absolute targets in metres, whose raw vectors all point the same way),

    w_i = exp(alpha * cos(u_i, u_newest)),   a = sum_i w_i a_i / sum_i w_i,

``cos(x, y) = x . y / (|x| |y| + 1e-7)`` over all action dims, ``alpha = 0.1`` (CogACT's
published value). Every stream starts over at its episode reset.

LeRobot asynchronous inference (``async``; ``lerobot/async_inference/robot_client.py``)
--------------------------------------------------------------------------------------
Each stream keeps a queue of ``(step, action)``. Every control step:

1. If no request is in flight and ``len(queue) / H <= threshold`` (``chunk_size_threshold``,
   default 0.5), the policy is queried on this step's observation (step ``t``); the chunk
   arrives ``delay_steps`` steps later. Its entry ``j`` is the action for step ``t + j``.
2. A chunk arriving at step ``t'`` is merged: entries for steps already executed (``< t'``) are
   dropped; an entry for a step still in the queue becomes ``aggregate(old, new)``; the others
   are appended. The queue then holds exactly the chunk's remaining steps (LeRobot rebuilds it
   from the incoming chunk). ``aggregate`` is one of LeRobot's functions:
   ``weighted_average`` ``0.3 old + 0.7 new`` (default), ``latest_only`` ``new``, ``average``
   ``0.5 old + 0.5 new``, ``conservative`` ``0.7 old + 0.3 new``.
3. The action for step ``t`` is popped from the queue. A queue that ran dry (the delay is longer
   than the queue lasted) repeats the last executed action, where a real robot would stand still
   (for absolute EE targets, holding the last target *is* standing still).

At an episode start the first chunk is awaited before the first step (the episode clock starts
when the robot has something to do), so step 0 executes entry 0 of a chunk computed on the reset
observation, whatever ``delay_steps``. LeRobot's server also skips observations too similar to the
last one it processed; with a simulator that produces a new observation every step, every request
is answered here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from oneact_gym.execution.base import ChunkRule, _check_int, _per_dim
from oneact_gym.execution.consensus import ConsensusEnsembler

__all__ = [
    "AGGREGATE_FUNCTIONS",
    "AsyncChunkQueue",
    "AsyncConfig",
    "CogACTConfig",
    "CogACTEnsembler",
    "RULE_CLASSES",
]

AGGREGATE_FUNCTIONS: dict[str, tuple[float, float]] = {
    "weighted_average": (0.3, 0.7),
    "latest_only": (0.0, 1.0),
    "average": (0.5, 0.5),
    "conservative": (0.7, 0.3),
}
"""LeRobot's aggregate functions as ``(weight of the old action, weight of the new one)``."""


@dataclass(frozen=True)
class CogACTConfig:
    """Parameters of :class:`CogACTEnsembler` (see the module doc for the rule).

    Attributes:
        alpha: the similarity temperature (CogACT's published 0.1; 0 gives the plain mean).
        horizon: chunks in the window (``None``: the chunk size).
        action_scale, action_offset: the normalization the cosine similarity is taken in.
    """

    alpha: float = 0.1
    horizon: int | None = None
    action_scale: Any = None
    action_offset: Any = None

    def __post_init__(self) -> None:
        if isinstance(self.alpha, bool) or not isinstance(self.alpha, int | float | np.floating):
            raise TypeError(f"alpha must be a number; got {self.alpha!r}")
        if not math.isfinite(float(self.alpha)):
            raise ValueError(f"alpha must be finite; got {self.alpha!r}")
        _check_int("horizon", self.horizon, 1, allow_none=True)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


@dataclass(frozen=True)
class AsyncConfig:
    """Parameters of :class:`AsyncChunkQueue` (see the module doc for the rule).

    Attributes:
        threshold: request a chunk when ``queue length / H <= threshold`` (LeRobot's
            ``chunk_size_threshold``).
        delay_steps: control steps between the request and the chunk's arrival (inference time).
        aggregate: a key of :data:`AGGREGATE_FUNCTIONS` (LeRobot's default ``weighted_average``).
        action_scale, action_offset: accepted for a uniform wrapper interface; unused.
    """

    threshold: float = 0.5
    delay_steps: int = 0
    aggregate: str = "weighted_average"
    action_scale: Any = None
    action_offset: Any = None

    def __post_init__(self) -> None:
        t = self.threshold
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0.0 <= float(t) <= 1.0:
            raise ValueError(f"threshold must be a number in [0, 1]; got {t!r}")
        _check_int("delay_steps", self.delay_steps, 0)
        if self.aggregate not in AGGREGATE_FUNCTIONS:
            raise ValueError(
                f"aggregate must be one of {sorted(AGGREGATE_FUNCTIONS)}; got {self.aggregate!r}"
            )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


class CogACTEnsembler(ChunkRule):
    """CogACT's adaptive ensemble for ``n_envs`` streams (the rule: module doc).

    Args:
        chunk_size, action_dim, n_envs: ``H``, ``A`` and the number of streams.
        **params: :class:`CogACTConfig` fields.
    """

    config_class = CogACTConfig

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int = 1, **params: Any) -> None:
        super().__init__(chunk_size, action_dim, n_envs)
        unknown = sorted(set(params) - set(CogACTConfig.names()))
        if unknown:
            raise TypeError(f"unknown cogact parameter(s) {unknown}; valid: {CogACTConfig.names()}")
        self.config = CogACTConfig(**params)
        H, A = self.chunk_size, self.action_dim
        self.horizon = H if self.config.horizon is None else int(self.config.horizon)
        if self.horizon > H:
            raise ValueError(f"horizon must be <= chunk_size={H}; got {self.horizon}")
        self.alpha = float(self.config.alpha)
        self.action_scale = _per_dim("action_scale", self.config.action_scale, A, 1.0)
        if (self.action_scale <= 0).any():
            raise ValueError("action_scale must be > 0")
        self.action_offset = _per_dim("action_offset", self.config.action_offset, A, 0.0)
        # history[e, age]: the chunk queried ``age`` steps ago (age 0 = now), shifted so that
        # history[e, age, j] is its prediction for step now + j - age.
        self._hist = np.zeros((self.n_envs, self.horizon, H, A))
        self._n = np.zeros(self.n_envs, dtype=np.intp)

    def needs_chunk(self) -> np.ndarray:
        """All streams query every step."""
        return np.ones(self.n_envs, dtype=bool)

    def _clear(self, idx: np.ndarray) -> None:
        self._n[idx] = 0

    def update(self, chunks: Any) -> np.ndarray:
        """Feed this step's chunks ``(n_envs, H, A)``; return the actions ``(n_envs, A)``."""
        x = self._check_chunks(chunks)
        self._hist = np.roll(self._hist, 1, axis=1)
        self._hist[:, 0] = x
        self._n = np.minimum(self._n + 1, self.horizon)
        self._queries += 1
        self._t += 1
        ages = np.arange(self.horizon)
        cands = self._hist[:, ages, ages]  # (E, horizon, A): chunk of age i, entry i
        u = (cands - self.action_offset) / self.action_scale
        ref = u[:, :1]
        dot = (u * ref).sum(-1)
        cos = dot / (np.linalg.norm(u, axis=-1) * np.linalg.norm(ref, axis=-1) + 1e-7)
        valid = ages[None, :] < self._n[:, None]
        w = np.where(valid, np.exp(self.alpha * cos), 0.0)
        self._d_n = self._n.copy()
        return (w[:, :, None] * cands).sum(1) / w.sum(1, keepdims=True)


class AsyncChunkQueue(ChunkRule):
    """LeRobot's asynchronous-inference action queue for ``n_envs`` streams (rule: module doc).

    Args:
        chunk_size, action_dim, n_envs: ``H``, ``A`` and the number of streams.
        **params: :class:`AsyncConfig` fields.
    """

    config_class = AsyncConfig

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int = 1, **params: Any) -> None:
        super().__init__(chunk_size, action_dim, n_envs)
        unknown = sorted(set(params) - set(AsyncConfig.names()))
        if unknown:
            raise TypeError(f"unknown async parameter(s) {unknown}; valid: {AsyncConfig.names()}")
        self.config = AsyncConfig(**params)
        self.delay = int(self.config.delay_steps)
        self.w_old, self.w_new = AGGREGATE_FUNCTIONS[self.config.aggregate]
        H, A, E = self.chunk_size, self.action_dim, self.n_envs
        # queue[e, s mod 2H]: action for stream step s; valid where q_from <= s < q_to
        self._q = np.zeros((E, 2 * H, A))
        self._step = np.zeros(E, dtype=np.intp)  # the stream's step about to be executed
        self._q_to = np.zeros(E, dtype=np.intp)  # queue holds steps _step .. _q_to - 1
        self._pending = np.zeros((E, H, A))
        self._pend_t = np.full(E, -1, dtype=np.intp)  # request step of the chunk in flight
        self._last = np.zeros((E, A))
        self._has_last = np.zeros(E, dtype=bool)
        self.took_chunk = np.zeros(E, dtype=bool)  # a chunk was merged at the last update

    def _clear(self, idx: np.ndarray) -> None:
        self._step[idx] = 0
        self._q_to[idx] = 0
        self._pend_t[idx] = -1
        self._has_last[idx] = False

    def _queue_len(self) -> np.ndarray:
        return np.maximum(self._q_to - self._step, 0)

    def needs_chunk(self) -> np.ndarray:
        """Streams that send an observation this step (queue at or below the threshold, nothing
        in flight)."""
        low = self._queue_len() / self.chunk_size <= self.config.threshold
        return low & (self._pend_t < 0)

    def _merge(self, e: int, chunk: np.ndarray, t0: int) -> None:
        """Merge ``chunk`` (entry j = step t0 + j) into stream ``e``'s queue at its step."""
        H = self.chunk_size
        now, q_to = int(self._step[e]), int(self._q_to[e])
        steps = np.arange(max(now, t0), t0 + H)
        if steps.size == 0:
            return
        new = chunk[steps - t0]
        slots = steps % (2 * H)
        old_valid = steps < q_to
        merged = new.copy()
        merged[old_valid] = self.w_old * self._q[e, slots[old_valid]] + self.w_new * new[old_valid]
        self._q[e, slots] = merged
        self._q_to[e] = t0 + H

    def update(self, chunks: Any) -> np.ndarray:
        """Feed this step's chunks (rows of streams that :meth:`needs_chunk` are read; ``None``
        if none does); return the actions ``(n_envs, A)``."""
        need = self.needs_chunk()
        x = None
        if need.any():
            if chunks is None:
                raise ValueError("chunks is None but some streams requested a chunk this step")
            x = self._check_chunks(chunks)
        H = self.chunk_size
        out = np.empty((self.n_envs, self.action_dim))
        self.took_chunk[:] = False
        for e in range(self.n_envs):
            now = int(self._step[e])
            if need[e]:
                self._queries[e] += 1
                if self.delay == 0 or now == 0:  # the first chunk of an episode is awaited
                    self._merge(e, x[e], now)
                    self.took_chunk[e] = True
                else:
                    self._pending[e] = x[e]
                    self._pend_t[e] = now
            pt = int(self._pend_t[e])
            if pt >= 0 and now >= pt + self.delay:
                self._merge(e, self._pending[e], pt)
                self._pend_t[e] = -1
                self.took_chunk[e] = True
            if now < self._q_to[e]:
                out[e] = self._q[e, now % (2 * H)]
                self._last[e] = out[e]
                self._has_last[e] = True
            else:
                out[e] = self._last[e]
            self._d_n[e] = self._queue_len()[e]
            self._step[e] = now + 1
        self._t += 1
        return out


RULE_CLASSES: dict[str, type[ChunkRule]] = {
    "cogact": CogACTEnsembler,
    "async": AsyncChunkQueue,
    "consensus": ConsensusEnsembler,
}
"""Mode name -> rule class of earlier releases; the registry
(:func:`oneact_gym.execution.registry.get_mode`) is where a mode names its rule now."""
