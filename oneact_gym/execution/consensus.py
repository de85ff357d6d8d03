"""``consensus``: plain chunking that averages the overlapping chunks agreeing with the newest.

This project's own execution rule (issue #14, item 4), numpy-only, with the interface of
:class:`~oneact_gym.execution.ensembler.TemporalEnsembler` that
:class:`~oneact_gym.wrappers.temporal_ensemble.TemporalEnsembleWrapper` drives (``needs_chunk``,
``update(chunks)``, ``reset``, ``diagnostics``, ``episode_stats``), so
``TemporalEnsembleWrapper(policy, mode="consensus")`` runs it around any chunk policy.
``docs/ensembling.md`` writes it down beside the field's rules.

The rule
--------
Parameters: ``n_action_steps`` ``m`` (int >= 1, default 5, at most the chunk size ``H``), ``tol``
(metres, > 0, default 0.1), ``horizon`` (chunks kept; default ``None`` = ``ceil(H / m)``, i.e.
every stored chunk that still covers the step; a larger value is the same as ``None``),
``align`` (control steps, int >= 0, default 0 = off: the largest start shift searched in step 2).

1. Each stream queries a chunk every ``m`` control steps, at its episode's steps ``0, m, 2m, ...``,
   on that step's observation; the chunk ``c_s`` queried at step ``s`` holds the actions for
   steps ``s .. s + H - 1``, from its entry ``o_s`` on (its start shift, step 2).
2. Start shift: ``o_s = 0`` without ``align`` and for the first chunk of an episode. Else, with
   ``r = c_p[s - p + o_p]`` the entry the previous chunk ``c_p`` would execute at step ``s``,
   ``o_s`` is the smallest ``o`` in ``0 .. min(align, H - m - 1)`` whose distance
   ``|c_s[o] - r|_2`` (all action dims) is within :data:`ALIGN_SLACK` of the smallest such
   distance. A chunk computed from an observation ``d`` steps old continues the previous plan
   from its entry ``d`` on, so ``o_s`` estimates the delay and skips the entries of the steps
   already past (LeRobot's asynchronous client drops actions whose time has passed by their
   timestamps; an observation here carries none, so the shift is read off the actions).
3. At step ``t`` the candidates are ``c_s[t - s + o_s]`` for the stored chunks that cover ``t``
   (``t - s + o_s <= H - 1``), at most the ``horizon`` newest. The newest candidate ``n`` is
   always used. An older candidate ``a_i`` is used only if its position part (the first 3
   action dims: x, y, z in metres) is within ``tol`` of ``n``'s: ``|a_i[:3] - n[:3]|_2 <= tol``.
4. The executed action is the uniform mean of the used candidates over *all* action dims
   (the gripper width included).
5. Every stream starts over at its episode reset: the chunks of the previous episode are dropped.

``tol = inf`` (or any tol above the spread of the chunks) gives the uniform mean of all covering
chunks; a tiny ``tol`` with ``align = 0`` gives ``chunk_m`` with the same ``m`` (the newest chunk
only). The policy is queried only every ``m`` steps (:meth:`ConsensusEnsembler.needs_chunk`), so
the cost in policy calls is ``chunk_m``'s: ``ceil(steps / m)`` per episode.

Why: plain chunking that re-queries every ``m`` steps (``chunk_m``) keeps commitment. Averaging
the overlapping predictions that agree with the newest one averages out observation noise, while
predictions that disagree (a real change of the world: a displaced object, a contact) are
dropped, so the newest plan acts without the lag of ensembling.

``action_scale`` / ``action_offset`` are accepted for the wrapper's uniform interface (it passes
the policy's ``action_stats`` to every rule) and are unused: ``tol`` is in the actions' own
units, metres for OneAct's absolute end-effector targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from oneact_gym.execution.base import ChunkRule, _check_int

__all__ = ["ALIGN_SLACK", "POSITION_DIMS", "ConsensusConfig", "ConsensusEnsembler"]

POSITION_DIMS: int = 3
"""The leading action dims compared against ``tol`` (x, y, z of the end-effector target, m)."""

ALIGN_SLACK: float = 1e-3
"""Distance (action units, metres) within which a smaller start shift beats the closest one
(rule step 2): where the plan stands still, e.g. while the gripper closes, no shift is made up."""


@dataclass(frozen=True)
class ConsensusConfig:
    """Parameters of :class:`ConsensusEnsembler` (see the module doc for the rule).

    Attributes:
        n_action_steps: ``m``, control steps between two queries of a stream (int >= 1).
        tol: agreement radius in metres on the position part (first 3 action dims), > 0;
            ``math.inf`` uses every covering chunk.
        horizon: at most this many of the newest covering chunks are candidates (int >= 1;
            ``None``: ``ceil(H / m)``, every chunk that still covers the step).
        align: largest start shift ``o`` (control steps, int >= 0) searched when a chunk
            arrives (rule step 2); 0: off, every chunk starts at its entry 0.
        action_scale, action_offset: accepted for a uniform wrapper interface; unused.
    """

    n_action_steps: int = 5
    tol: float = 0.1
    horizon: int | None = None
    align: int = 0
    action_scale: Any = None
    action_offset: Any = None

    def __post_init__(self) -> None:
        _check_int("n_action_steps", self.n_action_steps, 1)
        tol = self.tol
        if isinstance(tol, bool) or not isinstance(tol, int | float | np.integer | np.floating):
            raise TypeError(f"tol must be a number (metres); got {tol!r}")
        if math.isnan(float(tol)) or float(tol) <= 0.0:
            raise ValueError(f"tol must be > 0 (metres); got {tol!r}")
        _check_int("horizon", self.horizon, 1, allow_none=True)
        _check_int("align", self.align, 0)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


class ConsensusEnsembler(ChunkRule):
    """The ``consensus`` rule for ``n_envs`` streams (the rule: module doc).

    Args:
        chunk_size: ``H``, the chunk length [steps].
        action_dim: ``A`` (>= 3: the first 3 dims are the position, metres).
        n_envs: the number of streams.
        **params: :class:`ConsensusConfig` fields.

    Each stream keeps its last ``K = min(horizon, ceil(H / m))`` chunks in a ring buffer; the
    ``q``-th chunk of an episode (queried at the stream's step ``q m``) sits in slot ``q mod K``.
    """

    config_class = ConsensusConfig

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int = 1, **params: Any) -> None:
        super().__init__(chunk_size, action_dim, n_envs)
        unknown = sorted(set(params) - set(ConsensusConfig.names()))
        if unknown:
            raise TypeError(
                f"unknown consensus parameter(s) {unknown}; valid: {ConsensusConfig.names()}"
            )
        self.config = ConsensusConfig(**params)
        H, A, E = self.chunk_size, self.action_dim, self.n_envs
        if A < POSITION_DIMS:
            raise ValueError(
                f"consensus compares the first {POSITION_DIMS} action dims (x, y, z in metres): "
                f"action_dim must be >= {POSITION_DIMS}; got {A}"
            )
        self.n_action_steps: int = int(self.config.n_action_steps)
        if self.n_action_steps > H:
            raise ValueError(f"n_action_steps must be <= chunk_size={H}; got {self.n_action_steps}")
        self.tol: float = float(self.config.tol)
        covering = -(-H // self.n_action_steps)  # ceil(H / m): chunks that can cover one step
        hz = self.config.horizon
        self.horizon: int = covering if hz is None else min(int(hz), covering)
        self._buf = np.zeros((E, self.horizon, H, A))  # ring of the last `horizon` chunks
        self._off = np.zeros((E, self.horizon), dtype=np.intp)  # each slot's start shift o_s
        self.align: int = min(int(self.config.align), max(H - self.n_action_steps - 1, 0))
        self._step = np.zeros(E, dtype=np.intp)  # the stream's step about to be executed
        self._d_cover = np.zeros(E, dtype=np.intp)
        self._rows = np.arange(E)[:, None]
        self._ages = np.arange(self.horizon)[None, :]  # 0 = the newest chunk

    def _clear(self, idx: np.ndarray) -> None:
        self._step[idx] = 0  # _queries (reset by the base) is the ring's fill count
        self._off[idx] = 0

    def _shifts(self, rows: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Rule step 2: the start shift of the new chunks ``x[rows]`` (0 for a first chunk)."""
        shifts = np.zeros(len(rows), dtype=np.intp)
        prev = self._queries[rows] > 0
        if self.align == 0 or not prev.any():
            return shifts
        r_rows = rows[prev]
        slot = (self._queries[r_rows] - 1) % self.horizon
        entry = self.n_action_steps + self._off[r_rows, slot]  # the previous chunk's entry at t
        ref = self._buf[r_rows, slot, entry]  # (R, A)
        dist = np.linalg.norm(x[r_rows, : self.align + 1] - ref[:, None], axis=-1)  # (R, o)
        ok = dist <= dist.min(1, keepdims=True) + ALIGN_SLACK
        shifts[prev] = ok.argmax(1)  # the smallest shift within the slack of the closest
        return shifts

    def needs_chunk(self) -> np.ndarray:
        """``(n_envs,)`` bool: the streams that query at this step (every ``m`` steps of their
        episode, starting at step 0)."""
        return self._step % self.n_action_steps == 0

    def update(self, chunks: Any) -> np.ndarray:
        """Feed this step's chunks and return the actions ``(n_envs, A)`` (float64, metres).

        Args:
            chunks: ``(n_envs, H, A)``; only the rows of the streams that :meth:`needs_chunk`
                are read, and ``chunks`` may be ``None`` if none does.
        """
        need = self.needs_chunk()
        if need.any():
            if chunks is None:
                raise ValueError(
                    f"chunks is None but streams {np.flatnonzero(need).tolist()} need a new "
                    "chunk at this step (see needs_chunk())"
                )
            x = self._check_chunks(chunks)
            rows = np.flatnonzero(need)
            shifts = self._shifts(rows, x)
            slot = self._queries[rows] % self.horizon
            self._buf[rows, slot] = x[rows]
            self._off[rows, slot] = shifts
            self._queries[rows] += 1
        m, H = self.n_action_steps, self.chunk_size
        q = self._queries[:, None] - 1 - self._ages  # episode query number of each candidate
        slots = q % self.horizon
        # its entry for this step, t - s + o_s
        j = (self._step % m)[:, None] + m * self._ages + self._off[self._rows, slots]
        covers = (q >= 0) & (j < H)
        cands = self._buf[self._rows, slots, np.minimum(j, H - 1)]  # (E, K, A)
        pos = cands[..., :POSITION_DIMS]
        dist = np.linalg.norm(pos - pos[:, :1], axis=-1)
        used = covers & (dist <= self.tol)
        used[:, 0] = True  # the newest candidate, always
        n_used = used.sum(1)
        out = (np.where(used[..., None], cands, 0.0)).sum(1) / n_used[:, None]
        self._d_n = n_used
        self._d_cover = covers.sum(1)
        self._step += 1
        self._t += 1
        return out

    @property
    def diagnostics(self) -> dict[str, np.ndarray]:
        """The base's diagnostics (``n_candidates``: candidates used at the last step) plus
        ``n_covering``: the candidates that covered it (used or dropped), and ``start_shift``:
        the newest chunk's start shift ``o`` (control steps; the delay ``align`` measured)."""
        d = super().diagnostics
        d["n_covering"] = self._d_cover.copy()
        newest = (np.maximum(self._queries, 1) - 1) % self.horizon
        d["start_shift"] = self._off[np.arange(self.n_envs), newest]
        return d

    def __repr__(self) -> str:
        return (
            f"ConsensusEnsembler(chunk_size={self.chunk_size}, action_dim={self.action_dim}, "
            f"n_envs={self.n_envs}, n_action_steps={self.n_action_steps}, tol={self.tol}, "
            f"horizon={self.horizon}, align={self.align})"
        )
