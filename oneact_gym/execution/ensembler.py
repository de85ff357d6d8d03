"""The temporal ensembling rule for action chunks of any chunking policy (ACT, diffusion, a script).

:class:`TemporalEnsembler` is the algorithm: pure numpy (no gymnasium, no torch), ``n_envs``
independent streams, ``update(chunks) -> actions`` once per control step. Its parameters are
:class:`EnsembleConfig`; the named presets live in :mod:`oneact_gym.execution.presets`, and
:class:`oneact_gym.wrappers.temporal_ensemble.TemporalEnsembleWrapper` puts it around a policy's
``predict_chunk`` with stable-baselines3's ``predict``.

The rule (one stream; ``H`` = chunk size, step ``t`` counted from the stream's last reset)
------------------------------------------------------------------------------------------
At step ``t`` the policy predicts a chunk ``c_t`` of ``H`` actions; ``c_t[j]`` is its prediction
for step ``t + j``. The *candidates* for step ``t`` are ``c_s[t - s]`` for every chunk ``s`` in
the window ``max(w, t - H + 1) <= s <= t``, where ``w`` is the window start (the last episode
reset, moved by a reset trigger); there are ``n <= H`` of them, ``c_t[0]`` included. The action
is, for each group ``g`` of action dims (default: position ``(0, 1, 2)``, gripper ``(3,)``),

    a_g = sum_i w_i a_{g,i} / sum_i w_i,   w_i = exp(-k_g i),

with ``i = 0`` for the oldest candidate (``weigh="oldest"``: ACT, LeRobot, the paper's published
code) or for the newest (``weigh="newest"``: the paper's text). ``k_g`` is

* ``warmup_k`` (default ``k``) while ``n <= min_samples`` or while a reset replay runs;
* otherwise ``k`` (fixed) or, with ``adaptive=True``, ``beta * max_{d in g} std_d``: the sample
  std (ddof = 1) over the ``n`` candidates of the *normalized* actions
  ``(a - action_offset) / action_scale`` (the L-inf norm over the group's dims).

Reset rule (``reset=True``; the published "K and reset" code, written down exactly):

1. The trigger is checked at step ``t`` only when ``n > min_samples`` and no replay is running.
   It computes the adaptive value ``k_r = beta * max_{d in reset group} std_d`` (even when the
   weights use a fixed ``k``) and trips when ``k_r > cutoff`` (strictly greater).
2. On a trip at step ``t_r``: the window start moves to ``t_r`` (so only ``c_{t_r}`` and later
   chunks are candidates from now on) and the chunk ``c_{t_r}`` is replayed open-loop: the action
   at step ``t_r + o`` is ``c_{t_r}[o]`` for ``o = 0 .. reset_steps - 1``. The default
   ``reset_steps = min(H // 2 + 2, H)`` replays offsets ``0 .. H // 2 + 1``, i.e. up to and
   including the first offset greater than ``H / 2`` (indices 0..13 for ``H = 25``, 0..51 for
   ``H = 100``), as the published code does. (The paper's text says "n = half the chunk": pass
   ``reset_steps=H // 2`` for that reading.)
3. The policy is still queried every step during the replay and its chunks fill the new window,
   so at step ``t_r + reset_steps`` ensembling resumes with ``reset_steps + 1`` candidates (15 for
   ``H = 25``) and the trigger is armed again on that very step.

Plain chunking (``ensemble=False``, mode ``"none"``): a chunk is taken every ``n_action_steps``
steps (default ``H``) and executed open-loop; :meth:`TemporalEnsembler.needs_chunk` tells the
caller on which steps a new chunk is needed, so the policy is not queried in between.

Cost: state is one ring buffer of shape ``(n_envs, H, H, A + 1)`` (float64; the extra channel holds
ones) indexed by step mod ``H``, independent of episode length; ``update`` does a fixed number of
vectorized numpy operations on ``O(n_envs * H * A)`` numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from oneact_gym.execution.presets import mode_params

__all__ = [
    "DEFAULT_GROUPS",
    "EnsembleConfig",
    "TemporalEnsembler",
    "default_reset_steps",
    "ensemble_weights",
]

_TINY_K = 1e-300  # floor of k inside exp(-k i): k * -inf must give -inf (not NaN) at k = 0

DEFAULT_GROUPS: tuple[tuple[int, ...], ...] = ((0, 1, 2), (3,))
"""Position (x, y, z) and gripper width: the paper's two modalities, each with its own k."""


def default_reset_steps(chunk_size: int) -> int:
    """Replay length of the published rule: offsets ``0 .. chunk_size // 2 + 1`` (14 for 25)."""
    return min(chunk_size // 2 + 2, chunk_size)


def ensemble_weights(n: int, k: float, weigh: str = "oldest") -> np.ndarray:
    """Normalized weights ``exp(-k i) / sum`` of ``n`` candidates, ordered oldest -> newest.

    ``i = 0`` is the oldest candidate for ``weigh="oldest"`` and the newest for ``"newest"``.
    ``k`` is in 1 / candidate (candidates are one control step apart). Sums to 1.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    if not (math.isfinite(k) and k >= 0):
        raise ValueError(f"k must be finite and >= 0; got {k}")
    i = np.arange(n, dtype=np.float64)
    if weigh == "newest":
        i = i[::-1]
    elif weigh != "oldest":
        raise ValueError(f"weigh must be 'oldest' or 'newest'; got {weigh!r}")
    w = np.exp(-k * i)
    return w / w.sum()


def _check_number(name: str, value: Any, low: float = 0.0, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise TypeError(f"{name} must be a number; got {value!r}")
    if not (math.isfinite(float(value)) and float(value) >= low):
        raise ValueError(f"{name} must be finite and >= {low}; got {value!r}")


@dataclass(frozen=True)
class EnsembleConfig:
    """Parameters of :class:`TemporalEnsembler` (the names are the API; see the module doc).

    Defaults give ACT's original temporal ensembling (fixed ``k = 0.01``, oldest weighs most).

    Attributes:
        k: fixed temperature, in 1 / step (weights ``exp(-k i)``).
        weigh: ``"oldest"`` (i = 0 for the oldest candidate) or ``"newest"``.
        adaptive: per group, ``k = beta * std`` (L-inf over the group's dims) instead of ``k``.
        beta: proportionality constant of the adaptive k (also used by the reset trigger).
        groups: partition of the action dims into groups sharing one k; ``None`` means
            :data:`DEFAULT_GROUPS` for 4-D actions and one group of all dims otherwise.
        reset: enable the reset (replay) rule.
        cutoff: the trigger trips when ``beta * std`` of the reset group exceeds it.
        reset_steps: steps replayed from the trigger chunk, trigger step included; ``None`` ->
            :func:`default_reset_steps` (the published rule).
        reset_group: index into ``groups`` of the group whose adaptive k trips the reset.
        min_samples: with this many candidates or fewer, use ``warmup_k`` (and do not check the
            trigger).
        warmup_k: temperature during warm-up and replay; ``None`` -> ``k`` (the published code:
            0.1).
        action_scale: per-dim (or scalar) scale of the normalization used for the std.
        action_offset: per-dim (or scalar) offset of that normalization (does not change a std;
            kept so the statistics travel as one pair).
        ensemble: ``False`` for plain chunking (mode ``"none"``).
        n_action_steps: plain chunking only: steps executed per chunk (``None`` -> chunk size).
    """

    k: float = 0.01
    weigh: str = "oldest"
    adaptive: bool = False
    beta: float = 1.0
    groups: tuple[tuple[int, ...], ...] | None = None
    reset: bool = False
    cutoff: float = 0.5
    reset_steps: int | None = None
    reset_group: int = 0
    min_samples: int = 5
    warmup_k: float | None = None
    action_scale: Any = None
    action_offset: Any = None
    ensemble: bool = True
    n_action_steps: int | None = None

    def __post_init__(self) -> None:
        _check_number("k", self.k)
        _check_number("beta", self.beta)
        _check_number("cutoff", self.cutoff)
        _check_number("warmup_k", self.warmup_k, allow_none=True)
        if self.weigh not in ("oldest", "newest"):
            raise ValueError(f"weigh must be 'oldest' or 'newest'; got {self.weigh!r}")
        for name in ("adaptive", "reset", "ensemble"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise TypeError(f"{name} must be a bool; got {getattr(self, name)!r}")
        for name, low in (("min_samples", 0), ("reset_group", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an int >= {low}; got {value!r}")
        for name in ("reset_steps", "n_action_steps"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1
            ):
                raise ValueError(f"{name} must be None or an int >= 1; got {value!r}")
        if self.n_action_steps is not None and self.ensemble:
            raise ValueError(
                "n_action_steps only applies to plain chunking: use mode='none' (ensemble=False)"
            )
        if self.groups is not None:
            try:
                groups = tuple(tuple(int(d) for d in g) for g in self.groups)
            except TypeError as err:
                raise TypeError(
                    f"groups must be a sequence of sequences of dims; got {self.groups!r}"
                ) from err
            object.__setattr__(self, "groups", groups)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


def _action_groups(groups: Any, action_dim: int) -> tuple[tuple[int, ...], ...]:
    """``groups`` checked to partition the dims ``0 .. action_dim - 1`` (``None``: the default)."""
    A = action_dim
    if groups is None:
        groups = DEFAULT_GROUPS if A == 4 else (tuple(range(A)),)
    flat = sorted(d for g in groups for d in g)
    if any(len(g) == 0 for g in groups) or flat != list(range(A)):
        raise ValueError(
            f"groups must partition the action dims 0..{A - 1} (each dim in exactly one "
            f"non-empty group); got {groups}"
        )
    return tuple(groups)


def _per_dim(name: str, value: Any, action_dim: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(action_dim, default, dtype=np.float64)
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(action_dim, float(arr))
    if arr.shape != (action_dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({action_dim},); got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite; got {arr}")
    return arr.copy()


class TemporalEnsembler:
    """Temporal ensembling of action chunks for ``n_envs`` independent streams (numpy only).

    Args:
        chunk_size: ``H``, actions per predicted chunk (steps).
        action_dim: ``A``, dims per action.
        n_envs: number of independent streams (vectorized environments).
        **params: :class:`EnsembleConfig` fields (``k``, ``weigh``, ``adaptive``, ``beta``,
            ``groups``, ``reset``, ``cutoff``, ``reset_steps``, ``reset_group``, ``min_samples``,
            ``warmup_k``, ``action_scale``, ``action_offset``, ``ensemble``, ``n_action_steps``).

    Call :meth:`update` once per control step with the chunks predicted at that step, and
    :meth:`reset` when episodes end. The module docstring states the rule exactly.

    Example:
        >>> ens = TemporalEnsembler.from_mode("adaptive+reset", chunk_size=25, action_dim=4)
        >>> action = ens.update(np.zeros((1, 25, 4)))  # (1, 4)
    """

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int = 1, **params: Any) -> None:
        for name, value in (("chunk_size", chunk_size), ("action_dim", action_dim)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an int >= 1; got {value!r}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be an int >= 1; got {n_envs!r}")
        unknown = sorted(set(params) - set(EnsembleConfig.names()))
        if unknown:
            raise TypeError(
                f"unknown ensembler parameter(s) {unknown}; valid: {list(EnsembleConfig.names())}"
            )
        cfg = EnsembleConfig(**params)
        self.config: EnsembleConfig = cfg
        H, A, E = int(chunk_size), int(action_dim), int(n_envs)
        self.chunk_size: int = H
        self.action_dim: int = A
        self.n_envs: int = E

        self.groups: tuple[tuple[int, ...], ...] = _action_groups(cfg.groups, A)
        G = len(self.groups)
        if cfg.reset_group >= G:
            raise ValueError(f"reset_group must index groups (0..{G - 1}); got {cfg.reset_group}")
        self.reset_steps: int = (
            default_reset_steps(H) if cfg.reset_steps is None else cfg.reset_steps
        )
        if self.reset_steps > H:
            raise ValueError(
                f"reset_steps must be <= chunk_size={H} (a replay reads one chunk); "
                f"got {self.reset_steps}"
            )
        self.n_action_steps: int = H if cfg.n_action_steps is None else int(cfg.n_action_steps)
        if self.n_action_steps > H:
            raise ValueError(f"n_action_steps must be <= chunk_size={H}; got {self.n_action_steps}")
        self.k: float = float(cfg.k)
        self.warmup_k: float = self.k if cfg.warmup_k is None else float(cfg.warmup_k)
        self.action_scale: np.ndarray = _per_dim("action_scale", cfg.action_scale, A, 1.0)
        if (self.action_scale <= 0).any():
            raise ValueError(f"action_scale must be > 0; got {self.action_scale}")
        self.action_offset: np.ndarray = _per_dim("action_offset", cfg.action_offset, A, 0.0)
        self._init_tables()
        self._init_state()

    def _init_tables(self) -> None:
        """Precompute what ``update`` looks up: group reductions, weight and variance tables."""
        cfg, groups = self.config, self.groups
        H, A, G = self.chunk_size, self.action_dim, len(self.groups)
        # Group reductions: dims permuted so each group is contiguous, then maximum.reduceat.
        self._perm = np.array([d for g in groups for d in g], dtype=np.intp)
        self._perm_is_identity = bool((self._perm == np.arange(A)).all())
        self._group_starts = np.cumsum([0] + [len(g) for g in groups[:-1]]).astype(np.intp)
        self._group_of_dim = np.empty(A, dtype=np.intp)
        for gi, g in enumerate(groups):
            self._group_of_dim[list(g)] = gi

        # Tables indexed by the candidate count n = 0..H; columns are candidate ages 0..H-1
        # (age 0 = the current chunk). Row 0: weights of the mean (1/n on valid ages); row 1:
        # weights of the sample variance (1/(n-1)); row 2: -i of exp(-k i), -inf on invalid
        # ages (so exp gives 0 there; k is kept > 0 by _TINY_K).
        ages = np.arange(H)
        counts = np.arange(H + 1)[:, None]
        valid = ages[None, :] < counts
        if cfg.weigh == "oldest":
            rank = np.broadcast_to(counts - 1 - ages[None, :], valid.shape)
        else:
            rank = np.broadcast_to(ages[None, :], valid.shape)
        tables = np.zeros((H + 1, 3, H))
        tables[:, 0] = valid / np.maximum(counts, 1)
        tables[:, 1] = valid / np.maximum(counts - 1, 1)
        tables[:, 2] = np.where(valid, -rank, -np.inf)
        self._tables = tables
        self._warm = np.arange(H + 1) <= cfg.min_samples
        k_of_n = np.where(self._warm, self.warmup_k, self.k)
        w = np.exp(np.where(valid, -rank * k_of_n[:, None], -np.inf))
        self._fixed_w = (w / np.maximum(w.sum(axis=1, keepdims=True), 1e-300))[:, None, :]
        self._fixed_k = np.repeat(k_of_n[:, None], G, axis=1)
        self._next_n = np.minimum(np.arange(H + 1) + 1, H)
        # beta / scale per (permuted) dim: k = max over the group of beta * std / scale.
        self._beta_over_scale = (cfg.beta / self.action_scale)[self._perm]
        self._warmup_k_row = np.full((1, G), self.warmup_k)

    def _init_state(self) -> None:
        """Allocate the per-stream state: ring buffer, windows, replay, diagnostics."""
        H, A, E, G = self.chunk_size, self.action_dim, self.n_envs, len(self.groups)
        # Ring buffer: flat index target_slot * H + age, target_slot = step mod H. Writing the
        # chunk of step t puts c_t[j] at ((t + j) mod H, j): two strided slices. One extra
        # channel of ones makes a weighted sum also return the sum of its weights.
        self._buf = np.zeros((E, H * H, A + 1), dtype=np.float64)
        self._buf[:, :, A] = 1.0
        self._dims = np.arange(A)
        self._write = []
        for r in range(H):
            first = slice(r * H, r * H + (H - r - 1) * (H + 1) + 1, H + 1)
            second = slice(H - r, H - r + (r - 1) * (H + 1) + 1, H + 1) if r else None
            self._write.append((first, second))
        self._t = 0  # global step counter: ring position only; streams have their own windows
        self._n = np.zeros(E, dtype=np.intp)  # chunks in each stream's window so far (<= H)
        self._envs = np.arange(E)

        # Reset replay state: offset into the replayed chunk for the coming step, -1 if none.
        self._replay = np.zeros((E, H, A), dtype=np.float64)
        self._replay_off = np.full(E, -1, dtype=np.intp)
        self._n_replaying = 0
        # Plain chunking state.
        self._stored = np.zeros((E, H, A), dtype=np.float64)
        self._offset = np.full(E, self.n_action_steps, dtype=np.intp)

        # Diagnostics of the last update (fresh arrays each step, copied when read), and
        # running sums since each stream's episode start.
        self._no_env = np.zeros(E, dtype=bool)
        self._d_k = np.full((E, G), np.nan)
        self._d_k_adaptive = np.full((E, G), np.nan)
        self._d_n = np.zeros(E, dtype=np.intp)
        self._d_triggered = self._no_env
        self._d_active = self._no_env
        self._reset_count = np.zeros(E, dtype=np.intp)
        self._ep_start = np.zeros(E, dtype=np.intp)  # global step of each stream's reset
        self._ep_k_sum = np.zeros((E, G))

    @classmethod
    def from_mode(
        cls, mode: str, chunk_size: int, action_dim: int, n_envs: int = 1, **overrides: Any
    ) -> TemporalEnsembler:
        """Build from a preset of :data:`ENSEMBLE_MODES`; ``overrides`` replace preset values."""
        return cls(chunk_size, action_dim, n_envs, **mode_params(mode, **overrides))

    # ------------------------------------------------------------------ public API
    @property
    def n_groups(self) -> int:
        """Number of action-dim groups (each has its own k)."""
        return len(self.groups)

    def needs_chunk(self) -> np.ndarray:
        """``(n_envs,)`` bool: which streams read their chunk row at the next :meth:`update`.

        Always all ``True`` when ensembling; in plain chunking only the streams whose stored
        chunk is used up (every ``n_action_steps`` steps, and right after a reset).
        """
        if self.config.ensemble:
            return np.ones(self.n_envs, dtype=bool)
        return self._offset >= self.n_action_steps

    def reset(self, env_indices: Sequence[int] | np.ndarray | int | None = None) -> None:
        """Clear the streams ``env_indices`` (ints or an ``(n_envs,)`` bool mask; ``None``: all).

        Their window, replay, plain-chunking state and per-episode statistics start over.
        """
        idx = self._env_index(env_indices)
        self._n = self._n.copy()  # the last diagnostics may share this array
        self._n[idx] = 0
        self._replay_off[idx] = -1
        self._offset[idx] = self.n_action_steps
        self._reset_count[idx] = 0
        self._ep_start[idx] = self._t
        self._ep_k_sum[idx] = 0.0
        self._n_replaying = int(np.count_nonzero(self._replay_off >= 0))

    def update(self, chunks: Any) -> np.ndarray:
        """Feed the chunks predicted at this step; return the actions to execute now.

        Args:
            chunks: ``(n_envs, chunk_size, action_dim)`` array-like; ``chunks[e, j]`` is the
                action predicted for ``j`` steps after the current one (entry 0 = now). In plain
                chunking (``ensemble=False``) rows of streams that do not need a chunk (see
                :meth:`needs_chunk`) are ignored, and ``chunks`` may be ``None`` if none does.

        Returns:
            ``(n_envs, action_dim)`` float64 actions (a new array).
        """
        if not self.config.ensemble:
            return self._update_plain(chunks)
        x = self._check_chunks(chunks)
        cfg = self.config
        H = self.chunk_size
        r = self._t % H
        first, second = self._write[r]
        A = self.action_dim
        buf = self._buf
        buf[:, first, :A] = x[:, : H - r]
        if second is not None:
            buf[:, second, :A] = x[:, H - r :]
        row = buf[:, r * H : (r + 1) * H]  # (E, H ages, A + 1): the candidates of this step
        n = self._n = self._next_n[self._n]
        self._d_n = n  # before a trigger shrinks the window: the count the rule saw
        self._t += 1

        if not (cfg.adaptive or cfg.reset):
            out = np.matmul(self._fixed_w[n], row)[:, 0, :A]
            k = self._fixed_k[n]
            self._d_k = k
            self._ep_k_sum += k
            return out

        # beta * sample std (ddof = 1) of the normalized candidates, L-inf over each group.
        tab = self._tables[n]  # (E, 3, H)
        dev = row - np.matmul(tab[:, :1], row)
        dev *= dev
        var = np.matmul(tab[:, 1:2], dev)[:, 0, :A]
        std = np.sqrt(var if self._perm_is_identity else var[:, self._perm])
        std *= self._beta_over_scale
        k_adaptive = np.maximum.reduceat(std, self._group_starts, axis=1)
        self._d_k_adaptive = k_adaptive
        fresh = self._warm[n]  # warm-up or replay: warmup_k, no trigger
        replaying = None
        if self._n_replaying:
            replaying = self._replay_off >= 0
            fresh = fresh | replaying

        triggered = None
        if cfg.reset:
            triggered, fresh, replaying = self._trigger(x, n, k_adaptive, fresh, replaying)

        if replaying is not None and self._n_replaying == self.n_envs:
            # Every stream replays: the window only refills, no weighted average is needed.
            k = np.broadcast_to(self._warmup_k_row, k_adaptive.shape)
            out = None
        elif cfg.adaptive:
            k = np.where(fresh[:, None], self._warmup_k_row, k_adaptive)
            w = np.maximum(k, _TINY_K)[:, :, None] * tab[:, None, 2]  # (E, G, H) = -k_g i
            np.exp(w, out=w)
            sums = np.matmul(w, row)  # (E, G, A + 1): weighted sums, weight total last
            sums /= sums[:, :, A:]
            out = sums[:, self._group_of_dim, self._dims]
        else:
            k = self._fixed_k[n]
            out = np.matmul(self._fixed_w[n], row)[:, 0, :A]
            if replaying is not None:
                k = np.where(replaying[:, None], self._warmup_k_row, k)
        self._d_k = k
        self._ep_k_sum += k
        return self._replay_actions(out, replaying, triggered)

    def _trigger(
        self,
        x: np.ndarray,
        n: np.ndarray,
        k_adaptive: np.ndarray,
        fresh: np.ndarray,
        replaying: np.ndarray | None,
    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
        """Reset rule 1-2: trip where the reset group's ``k_adaptive`` exceeds the cutoff outside
        warm-up and replay; a tripped stream's window restarts at this chunk, which it replays.

        Returns ``(triggered or None, fresh, replaying)`` with the tripped streams added.
        """
        cfg = self.config
        k_reset = k_adaptive[:, cfg.reset_group]
        trip = np.greater(k_reset > cfg.cutoff, fresh) if k_reset.max() > cfg.cutoff else None
        if trip is None or not trip.any():
            return None, fresh, replaying
        self._replay[trip] = x[trip]
        self._replay_off[trip] = 0
        self._reset_count[trip] += 1
        self._n = np.where(trip, 1, n)  # the window now starts here: only c_t
        fresh = fresh | trip
        replaying = trip if replaying is None else replaying | trip
        self._n_replaying = int(np.count_nonzero(replaying))
        return trip, fresh, replaying

    def _replay_actions(
        self, out: np.ndarray | None, replaying: np.ndarray | None, triggered: np.ndarray | None
    ) -> np.ndarray:
        """Put the replayed entries into ``out`` (``None``: every stream replays) and move each
        replay one offset on, ending those that reached ``reset_steps``."""
        if replaying is None:
            self._d_active = self._d_triggered = self._no_env
            return out
        self._d_active = replaying
        self._d_triggered = self._no_env if triggered is None else triggered
        off = self._replay_off
        if out is None:
            out = self._replay[self._envs, off]
        else:
            act = np.flatnonzero(replaying)
            out[act] = self._replay[act, off[act]]
        off += replaying  # streams not replaying hold -1 and stay there
        done = off >= self.reset_steps
        if done.any():
            off[done] = -1
            self._n_replaying -= int(np.count_nonzero(done))
        return out

    @property
    def diagnostics(self) -> dict[str, np.ndarray]:
        """Copies of the last :meth:`update`'s per-stream diagnostics.

        Keys: ``k`` ``(n_envs, n_groups)`` temperature used for the weights (``warmup_k`` during
        warm-up and replay; NaN in plain chunking); ``k_adaptive`` ``(n_envs, n_groups)``
        ``beta * std`` of the window (NaN unless adaptive or reset); ``n_candidates``
        ``(n_envs,)`` predictions in the window the rule saw at this step; ``reset_triggered``
        ``(n_envs,)`` a reset tripped at this step; ``reset_active`` ``(n_envs,)`` this step's
        action came from a replay; ``reset_count`` ``(n_envs,)`` resets since the stream's
        episode start.
        """
        return {
            "k": self._d_k.copy(),
            "k_adaptive": self._d_k_adaptive.copy(),
            "n_candidates": self._d_n.copy(),
            "reset_triggered": self._d_triggered.copy(),
            "reset_active": self._d_active.copy(),
            "reset_count": self._reset_count.copy(),
        }

    @property
    def episode_stats(self) -> dict[str, np.ndarray]:
        """Per-stream running statistics since the last :meth:`reset` of that stream.

        Keys: ``steps`` ``(n_envs,)`` updates; ``resets`` ``(n_envs,)`` triggers; ``mean_k``
        ``(n_envs, n_groups)`` mean of diagnostics ``k`` over those steps (NaN before the first
        step and in plain chunking). Valid until the stream is reset: read them first.
        """
        steps = self._t - self._ep_start
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_k = self._ep_k_sum / steps[:, None]
        mean_k[steps == 0] = np.nan
        if not self.config.ensemble:
            mean_k[:] = np.nan
        return {"steps": steps, "resets": self._reset_count.copy(), "mean_k": mean_k}

    def __repr__(self) -> str:
        cfg = self.config
        mode = "none" if not cfg.ensemble else ("adaptive" if cfg.adaptive else "fixed")
        return (
            f"TemporalEnsembler(chunk_size={self.chunk_size}, action_dim={self.action_dim}, "
            f"n_envs={self.n_envs}, k-rule={mode}, reset={cfg.reset}, weigh={cfg.weigh!r})"
        )

    # ------------------------------------------------------------------ internals
    def _update_plain(self, chunks: Any) -> np.ndarray:
        need = self._offset >= self.n_action_steps
        if need.any():
            if chunks is None:
                raise ValueError(
                    f"chunks is None but streams {np.flatnonzero(need).tolist()} need a new "
                    "chunk at this step (see needs_chunk())"
                )
            x = self._check_chunks(chunks, rows=need)
            self._stored[need] = x[need]
            self._offset[need] = 0
        out = self._stored[self._envs, self._offset]
        self._offset += 1
        self._t += 1
        self._d_n = np.ones(self.n_envs, dtype=np.intp)
        return out

    def _check_chunks(self, chunks: Any, rows: np.ndarray | None = None) -> np.ndarray:
        if hasattr(chunks, "detach") and hasattr(chunks, "cpu"):  # a torch tensor
            chunks = chunks.detach().cpu().numpy()
        x = np.asarray(chunks, dtype=np.float64)
        shape = (self.n_envs, self.chunk_size, self.action_dim)
        if x.shape != shape:
            expected = f"(n_envs={shape[0]}, chunk_size={shape[1]}, action_dim={shape[2]})"
            if x.ndim != 3:
                hint = " (add the batch axis: chunks[None])" if x.ndim == 2 else ""
                raise ValueError(f"chunks must have shape {expected}; got {x.shape}{hint}")
            if x.shape[0] != shape[0]:
                raise ValueError(
                    f"chunks has {x.shape[0]} rows but this ensembler has n_envs={shape[0]}"
                )
            if x.shape[1] != shape[1]:
                raise ValueError(
                    f"chunks has chunk length {x.shape[1]} but this ensembler was built with "
                    f"chunk_size={shape[1]}: the chunk size cannot change mid-episode (build a "
                    "new TemporalEnsembler)"
                )
            raise ValueError(
                f"chunks has action dim {x.shape[2]} but this ensembler was built with "
                f"action_dim={shape[2]}"
            )
        # Fast path: the sum is finite unless an entry is NaN/inf (or the values are ~1e308).
        if rows is not None or not math.isfinite(float(x.sum())):
            bad = ~np.isfinite(x).all(axis=(1, 2))
            if rows is not None:
                bad &= rows
            if bad.any():
                raise ValueError(
                    f"chunks contains NaN or inf for env(s) {np.flatnonzero(bad).tolist()}"
                )
        return x

    def _env_index(self, env_indices: Any) -> np.ndarray:
        return env_index(env_indices, self.n_envs)


def env_index(env_indices: Any, n_envs: int) -> np.ndarray:
    """Env indices from ``None`` (all), an int, a sequence of ints in ``0..n_envs-1`` or a bool
    mask of shape ``(n_envs,)``; raises ``ValueError`` naming the valid forms otherwise. Shared
    by every rule that keeps per-env streams."""
    if env_indices is None:
        return np.arange(n_envs)
    arr = np.asarray(env_indices)
    if arr.dtype == bool:
        if arr.shape != (n_envs,):
            raise ValueError(
                f"env_indices as a bool mask must have shape ({n_envs},); got {arr.shape}"
            )
        return np.flatnonzero(arr)
    arr = np.atleast_1d(arr)
    if arr.size and (
        not np.issubdtype(arr.dtype, np.integer) or arr.min() < 0 or arr.max() >= n_envs
    ):
        raise ValueError(
            f"env_indices must be ints in 0..{n_envs - 1} or a bool mask; got {env_indices!r}"
        )
    return arr.astype(np.intp)
