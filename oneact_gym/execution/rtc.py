"""``rtc``: real-time chunking for ACT, the committed actions passed to the next chunk.

Real-Time Chunking (Black et al. 2025) and its training-time variant condition the next chunk on
the actions that will be executed while it is being computed, so that it continues them rather
than jumping. For ACT this needs a policy trained with the committed prefix as an input
(``ACTConfig.rtc_max_prefix > 0``: ``d`` committed actions drawn per training sample, the loss on
the whole chunk; ``d = 0`` is plain ACT) and this rule, which passes them.

Each stream keeps its current chunk, entry ``j`` the action for tick ``t_c + j``. Every control
tick:

1. At an episode start the first chunk is awaited (no prefix). After that, every ``s`` ticks
   (``n_action_steps``, at least ``delay_steps``) it requests a chunk on this tick's observation
   ``t``, passing as prefix the ``d = delay_steps`` actions its current chunk holds for ticks
   ``t .. t + d - 1`` -- the ones the arm executes while the chunk is computed.
2. The chunk arrives ``d`` ticks later (at once for ``d = 0``) and replaces the current chunk
   from tick ``t + d`` on (its entry ``d``: the continuation of the committed prefix); the
   next request may go out on that same tick (one inference in flight, never an idle one).
   Keep ``s + d <= H``: past its end a chunk's last entry is held.
3. The action for the tick is the current chunk's entry for it (its last entry, held, if the
   chunk has run out).

With ``d = 0`` the rule is ``chunk_m`` (execute ``s`` actions, query again) on the
prefix-trained policy. Under the suite's ``wallclock`` condition ``delay_steps`` is the
condition's ``d`` (:func:`oneact_gym.execution.wallclock.wall_clock_executor`), as for
``async``. :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper` reads :attr:`RTCQueue.prefix`
(the rule's ``wants_prefix``) and calls ``policy.predict_chunk(observation, prefix=...,
prefix_len=...)``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from oneact_gym.execution.base import ChunkRule, _check_int

__all__ = ["RTCConfig", "RTCQueue"]


@dataclass(frozen=True)
class RTCConfig:
    """Parameters of :class:`RTCQueue`.

    Attributes:
        n_action_steps: ``s``, ticks between requests (at least ``delay_steps``).
        delay_steps: ``d``, ticks one inference takes: the committed prefix's length.
        action_scale, action_offset: accepted for a uniform wrapper interface; unused.
    """

    n_action_steps: int = 5
    delay_steps: int = 0
    action_scale: Any = None
    action_offset: Any = None

    def __post_init__(self) -> None:
        _check_int("n_action_steps", self.n_action_steps, 1)
        _check_int("delay_steps", self.delay_steps, 0)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


class RTCQueue(ChunkRule):
    """The ``rtc`` rule for ``n_envs`` streams (module doc)."""

    config_class = RTCConfig
    wants_prefix = True

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int = 1, **params: Any) -> None:
        super().__init__(chunk_size, action_dim, n_envs)
        unknown = sorted(set(params) - set(RTCConfig.names()))
        if unknown:
            raise TypeError(f"unknown rtc parameter(s) {unknown}; valid: {RTCConfig.names()}")
        self.config = RTCConfig(**params)
        self.delay = int(self.config.delay_steps)
        if self.delay >= chunk_size:
            raise ValueError(f"delay_steps must be < chunk_size={chunk_size}; got {self.delay}")
        self.period = max(int(self.config.n_action_steps), self.delay, 1)
        H, A, E = self.chunk_size, self.action_dim, self.n_envs
        self._cur = np.zeros((E, H, A))
        self._cur_t = np.zeros(E, dtype=np.intp)
        self._has = np.zeros(E, dtype=bool)
        self._pending = np.zeros((E, H, A))
        self._pend_t = np.full(E, -1, dtype=np.intp)
        self._last_req = np.zeros(E, dtype=np.intp)
        self._step = np.zeros(E, dtype=np.intp)
        self.took_chunk = np.zeros(E, dtype=bool)
        self._arrived = np.zeros(E, dtype=bool)

    def _clear(self, idx: np.ndarray) -> None:
        self._has[idx] = False
        self._pend_t[idx] = -1
        self._step[idx] = 0
        self._arrived[idx] = False

    def _arrive(self) -> None:
        """Make current the chunks in flight whose ``d`` ticks are up (before this tick's
        request, so the worker is never idle on the tick a chunk lands)."""
        due = (self._pend_t >= 0) & (self._step >= self._pend_t + self.delay)
        for e in np.flatnonzero(due):
            self._cur[e], self._cur_t[e] = self._pending[e], self._pend_t[e]
            self._pend_t[e] = -1
            self._arrived[e] = True

    def needs_chunk(self) -> np.ndarray:
        """Streams that request a chunk this tick (episode start, or ``s`` ticks since the
        last request with none in flight)."""
        self._arrive()
        due = (self._step - self._last_req >= self.period) & (self._pend_t < 0)
        return ~self._has | due

    def _entries(self, e: int, ticks: np.ndarray) -> np.ndarray:
        j = np.clip(ticks - self._cur_t[e], 0, self.chunk_size - 1)
        return self._cur[e, j]

    def prefix(self) -> tuple[np.ndarray, np.ndarray]:
        """``(prefix (n_envs, d, A), prefix_len (n_envs,))`` for this tick's requests: the
        committed actions of each requesting stream (length 0 at an episode start)."""
        d = self.delay
        out = np.zeros((self.n_envs, d, self.action_dim))
        lens = np.zeros(self.n_envs, dtype=np.intp)
        for e in np.flatnonzero(self.needs_chunk() & self._has):
            out[e] = self._entries(e, self._step[e] + np.arange(d))
            lens[e] = d
        return out, lens

    def update(self, chunks: Any) -> np.ndarray:
        """Feed this tick's chunks (rows of requesting streams are read); the actions."""
        need = self.needs_chunk()  # lands the chunks whose d ticks are up
        x = None
        if need.any():
            if chunks is None:
                raise ValueError("chunks is None but some streams requested a chunk this step")
            x = self._check_chunks(chunks)
        out = np.empty((self.n_envs, self.action_dim))
        self.took_chunk[:] = self._arrived
        self._arrived[:] = False
        for e in range(self.n_envs):
            now = int(self._step[e])
            if need[e]:
                self._queries[e] += 1
                self._last_req[e] = now
                if not self._has[e] or self.delay == 0:  # the first chunk is awaited
                    self._cur[e], self._cur_t[e] = x[e], now
                    self._has[e], self.took_chunk[e] = True, True
                else:
                    self._pending[e], self._pend_t[e] = x[e], now
            out[e] = self._entries(e, np.array([now]))[0]
            self._d_n[e] = 1
            self._step[e] = now + 1
        self._t += 1
        return out
