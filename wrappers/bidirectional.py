"""``bid``'s executor: :class:`BidirectionalDecodingWrapper`, SB3's ``predict`` around a sampling
policy and its weak policy. The rule it runs (Bidirectional Decoding, Liu et al., ICLR 2025) is
written out in :mod:`oneact_gym.execution.bidirectional`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from oneact_gym.execution.bidirectional import BidConfig, ChunkSampler, bid_select

__all__ = ["BidConfig", "BidirectionalDecodingWrapper", "ChunkSampler", "bid_select"]


def _batched(observation: Any) -> tuple[Any, bool]:
    state = observation["state"] if isinstance(observation, Mapping) else observation
    if np.ndim(state) == 1:
        if isinstance(observation, Mapping):
            return {k: np.asarray(v)[None] for k, v in observation.items()}, True
        return np.asarray(observation)[None], True
    return observation, False


class BidirectionalDecodingWrapper:
    """``bid`` around a sampling policy and its weak policy, with stable-baselines3's ``predict``.

    Args:
        policy: a :class:`ChunkSampler` (e.g. :class:`~oneact_gym.policies.ActionChunkPolicy`).
        weak_policy: a :class:`ChunkSampler` of the same action space (an earlier checkpoint).
        **params: :class:`BidConfig` fields. Without ``action_scale`` the policy's
            ``action_stats`` std (clipped to [1e-2, 10]) normalizes the distances.

    Same seed, same observations, same number of envs -> same actions.
    """

    mode = "bid"

    def __init__(self, policy: Any, weak_policy: Any, **params: Any) -> None:
        for name, p in (("policy", policy), ("weak_policy", weak_policy)):
            if not callable(getattr(p, "sample_chunks", None)):
                raise TypeError(
                    f"bid needs {name} with sample_chunks(observation, n_samples, rng) -> "
                    f"(n_envs, n_samples, H, A); {type(p).__name__} has none (see ChunkSampler)"
                )
        unknown = sorted(set(params) - set(BidConfig.names()))
        if unknown:
            raise TypeError(f"unknown bid parameter(s) {unknown}; valid: {BidConfig.names()}")
        self.config = BidConfig(**params)
        self.policy, self.weak_policy = policy, weak_policy
        self.params = dict(params)
        self.rng = np.random.default_rng(self.config.seed)
        self.n_policy_calls = 0
        self.n_decisions = 0
        self.last_diagnostics: dict[str, np.ndarray] | None = None
        self._chosen: np.ndarray | None = None  # (E, H, A) raw chosen chunks
        self._offset: np.ndarray | None = None  # next entry of the chosen chunk to execute
        self._has_prior: np.ndarray | None = None
        self._scale = self._offset_vec = None

    def _norm(self, a: np.ndarray) -> np.ndarray:
        return (a - self._offset_vec) / self._scale

    def _setup(self, n_envs: int, H: int, A: int) -> None:
        cfg = self.config
        stats = getattr(self.policy, "action_stats", None)
        scale, offset = cfg.action_scale, cfg.action_offset
        if scale is None and isinstance(stats, Mapping) and stats.get("std") is not None:
            scale = np.clip(np.asarray(stats["std"], dtype=np.float64), 1e-2, 10.0)
            offset = stats.get("mean") if offset is None else offset
        self._scale = np.broadcast_to(np.asarray(1.0 if scale is None else scale, float), (A,))
        self._offset_vec = np.broadcast_to(
            np.asarray(0.0 if offset is None else offset, float), (A,)
        )
        if cfg.n_action_steps > H:
            raise ValueError(f"n_action_steps must be <= chunk size {H}; got {cfg.n_action_steps}")
        self._chosen = np.zeros((n_envs, H, A))
        self._offset = np.full(n_envs, cfg.n_action_steps, dtype=np.intp)
        self._has_prior = np.zeros(n_envs, dtype=bool)

    def reset(self, env_indices: Any = None) -> None:
        """Forget the decisions of ``env_indices`` (``None``: all)."""
        if self._offset is None:
            return
        idx = slice(None) if env_indices is None else env_indices
        self._offset[idx] = self.config.n_action_steps
        self._has_prior[idx] = False

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:  # fmt: skip
        """One action per env; streams whose chosen chunk is used up decide again."""
        del deterministic
        obs, single = _batched(observation)
        cfg, m = self.config, self.config.n_action_steps
        if self._offset is not None and episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape[0] != self._offset.shape[0]:
                self._offset = None  # another number of envs: start over
            else:
                self.reset(np.flatnonzero(starts))
        decided = None
        if self._offset is None or bool((self._offset >= m).any()):
            strong = np.asarray(self.policy.sample_chunks(obs, cfg.n_samples, self.rng))
            weak = np.asarray(self.weak_policy.sample_chunks(obs, cfg.n_samples, self.rng))
            self.n_policy_calls += 2
            E, _, H, A = strong.shape
            if self._offset is None:
                self._setup(E, H, A)
            decided = self._offset >= m
            for e in np.flatnonzero(decided):
                prior = None
                if self._has_prior[e]:
                    prior = self._norm(self._chosen[e, m:])
                i, _ = bid_select(
                    self._norm(strong[e]), self._norm(weak[e]), prior,
                    rho=cfg.rho, num_mode=cfg.num_mode,
                )  # fmt: skip
                self._chosen[e] = strong[e, i]
                self._offset[e] = 0
                self._has_prior[e] = True
                self.n_decisions += 1
        E = self._offset.shape[0]
        actions = self._chosen[np.arange(E), self._offset].astype(np.float32)
        # the streams that start a newly chosen chunk at this step (chunk switches)
        self.last_diagnostics = {
            "new_chunk": np.zeros(E, dtype=bool) if decided is None else decided.copy()
        }
        self._offset += 1
        return (actions[0] if single else actions), state

    def __repr__(self) -> str:
        return (
            f"BidirectionalDecodingWrapper({type(self.policy).__name__}, "
            f"n_samples={self.config.n_samples}, n_action_steps={self.config.n_action_steps})"
        )
