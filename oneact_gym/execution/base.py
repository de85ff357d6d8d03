"""The public base class of an execution rule: :class:`ChunkRule`.

A rule turns a stream of action chunks into one action per control step, for ``n_envs``
independent streams, in numpy. :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper` drives it:
it builds ``Rule(chunk_size, action_dim, n_envs, **params)`` on its first call, then every step
asks ``needs_chunk()`` (a bool per env), queries the policy when any is true, and calls
``update(chunks)`` (``chunks`` is ``None`` on steps without a query) for the ``(n_envs, A)``
actions; ``reset(idx)`` starts episodes over. :class:`ChunkRule` holds what every rule shares --
the streams, the step counter, the per-episode statistics, the chunk and index checks -- so
CogACT's and LeRobot's rules (:mod:`~oneact_gym.execution.rules`) and ours
(:mod:`~oneact_gym.execution.consensus`) build on it without importing each other.

A new rule: subclass :class:`ChunkRule`, set ``config_class`` (a frozen dataclass of the
parameters with a ``names()`` classmethod), implement ``needs_chunk``, ``update`` and
``_clear``, and register a mode that names it:
``register_mode(ModeSpec("mine", {...}, rule="pkg.module:MyRule"))``
(:mod:`oneact_gym.execution.registry`; ``tests/test_execution_registry.py`` does exactly this).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from oneact_gym.execution.ensembler import _per_dim, env_index

__all__ = ["ChunkRule", "_StreamRule", "_check_int", "_per_dim"]


def _check_int(name: str, value: Any, low: int, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an int >= {low}; got {value!r}")


class ChunkRule:
    """What every execution rule shares: streams, the step counter, per-episode statistics.

    Args:
        chunk_size: ``H``, actions per chunk (steps).
        action_dim: ``A``, dims per action.
        n_envs: independent streams.

    Subclasses set ``config_class`` and ``self.config``, and implement :meth:`needs_chunk`,
    :meth:`update` and ``_clear(idx)`` (forget the streams ``idx``).
    """

    config: Any
    config_class: Any = None
    _ensemble_like = True  # the wrapper's "uses the std" test reads config.ensemble/adaptive

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int) -> None:
        for name, value in (("chunk_size", chunk_size), ("action_dim", action_dim),
                            ("n_envs", n_envs)):  # fmt: skip
            _check_int(name, value, 1)
        self.chunk_size, self.action_dim, self.n_envs = (
            int(chunk_size),
            int(action_dim),
            int(n_envs),
        )
        self._t = 0
        self._ep_start = np.zeros(self.n_envs, dtype=np.intp)
        self._reset_count = np.zeros(self.n_envs, dtype=np.intp)
        self._d_n = np.zeros(self.n_envs, dtype=np.intp)
        self._queries = np.zeros(self.n_envs, dtype=np.intp)

    @property
    def n_groups(self) -> int:
        """One group (the rules here weigh whole actions)."""
        return 1

    def reset(self, env_indices: Sequence[int] | np.ndarray | int | None = None) -> None:
        """Clear the streams ``env_indices`` (``None``: all)."""
        idx = self._env_index(env_indices)
        self._ep_start[idx] = self._t
        self._queries[idx] = 0
        self._clear(idx)

    def _clear(self, idx: np.ndarray) -> None:
        raise NotImplementedError(f"{type(self).__name__} must implement _clear(idx)")

    def needs_chunk(self) -> np.ndarray:
        """``(n_envs,)`` bools: which streams need a new chunk before this step's action."""
        raise NotImplementedError(f"{type(self).__name__} must implement needs_chunk()")

    def update(self, chunks: Any) -> np.ndarray:
        """This step's ``(n_envs, A)`` actions; ``chunks`` ``(n_envs, H, A)`` or ``None``."""
        raise NotImplementedError(f"{type(self).__name__} must implement update(chunks)")

    @property
    def diagnostics(self) -> dict[str, np.ndarray]:
        """Per-stream diagnostics of the last update (no k, no resets for these rules)."""
        nan = np.full((self.n_envs, 1), np.nan)
        none = np.zeros(self.n_envs, dtype=bool)
        return {
            "k": nan,
            "k_adaptive": nan.copy(),
            "n_candidates": self._d_n.copy(),
            "reset_triggered": none,
            "reset_active": none.copy(),
            "reset_count": self._reset_count.copy(),
        }

    @property
    def episode_stats(self) -> dict[str, np.ndarray]:
        """``steps``, ``resets`` (0) and ``mean_k`` (NaN) since each stream's reset."""
        steps = self._t - self._ep_start
        return {
            "steps": steps,
            "resets": self._reset_count.copy(),
            "mean_k": np.full((self.n_envs, 1), np.nan),
            "queries": self._queries.copy(),
        }

    def _check_chunks(self, chunks: Any) -> np.ndarray:
        if hasattr(chunks, "detach") and hasattr(chunks, "cpu"):
            chunks = chunks.detach().cpu().numpy()
        x = np.asarray(chunks, dtype=np.float64)
        shape = (self.n_envs, self.chunk_size, self.action_dim)
        if x.shape != shape:
            raise ValueError(f"chunks must have shape {shape} (n_envs, H, A); got {x.shape}")
        return x

    def _env_index(self, env_indices: Any) -> np.ndarray:
        return env_index(env_indices, self.n_envs)


_StreamRule = ChunkRule
"""The name of earlier releases (a private name; use :class:`ChunkRule`)."""
