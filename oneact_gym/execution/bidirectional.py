"""Bidirectional Decoding (``bid``): choose among sampled chunks, for policies that can sample.

Liu, Hamid, Xie, Lee, Du, Finn, "Bidirectional Decoding: Improving Action Chunking via
Closed-Loop Resampling" (ICLR 2025, arXiv 2408.17355), as its published samplers compute it.
A policy takes part through :class:`ChunkSampler` (``sample_chunks(obs, n, rng)``);
:class:`~oneact_gym.policies.ActionChunkPolicy` implements it by decoding ``z ~ N(0, I)``.

The rule (one stream; ``H`` = chunk size; distances on normalized actions
``u = (a - action_offset) / action_scale``)
-----------------------------------------------------------------------------------------
Every ``n_action_steps`` (``m``, default 1: closed loop) steps a decision is made:

1. Draw ``N`` chunks ``S_1..S_N`` from the policy and ``N`` chunks ``W_1..W_N`` from the weak
   policy (an earlier checkpoint of the same training run), on the same observation.
2. Backward coherence (only when the stream has a previous decision ``P``, i.e. not at the
   first decision of an episode): ``P`` is the rest of the previously chosen chunk,
   ``L = H - m`` actions, aligned with the new chunks' first ``L`` entries. For each sample,
   ``b(X) = sum_{j<L} rho^j |X_j - P_j| / sum_{j<L} rho^j`` (``|.|`` the L2 norm of one action,
   ``rho = 0.99``). The ``K = max(1, N // num_mode)`` strong samples with the smallest ``b`` are
   kept, and likewise the ``K`` weak ones (``num_mode = 3``). Without ``P``: ``K = N``, ``b = 0``.
3. Forward contrast, among the kept samples, with ``d(X, Y) = mean_j |X_j - Y_j|``: the
   positive term ``pos(S_i)`` is the mean of the ``K // 2`` smallest ``d(S_i, S_k)``, ``k != i``
   (0 when ``K // 2 = 0``); the negative term ``neg(S_i)`` is the mean of the
   ``max(1, K // 2)`` smallest ``d(S_i, W_k)``.
4. The chosen chunk is ``argmin_i b(S_i) + pos(S_i) - neg(S_i)`` (the first on ties); its first
   ``m`` actions are executed, and its rest becomes ``P``.

The published samplers use ``topk`` with ``num_sample // 2`` (negatives) and ``// 2 + 1``
including the self-distance (positives); step 3 writes the same counts down. Cost per decision:
``2 N`` chunk samples (one batched network call per policy) and ``O(N^2 H A)`` numpy work.

The executor that drives the rule around two sampling policies is
:class:`oneact_gym.wrappers.BidirectionalDecodingWrapper`; this module is the rule alone (numpy).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["BidConfig", "ChunkSampler", "bid_select"]


@runtime_checkable
class ChunkSampler(Protocol):
    """A chunk policy that can sample: what ``bid`` needs from the policy and the weak policy."""

    def sample_chunks(self, observation: Any, n_samples: int, rng: Any = None) -> np.ndarray:
        """``(n_envs, n_samples, H, A)`` sampled chunks for a batched observation."""
        ...


@dataclass(frozen=True)
class BidConfig:
    """Parameters of ``bid`` (see the module doc).

    Attributes:
        n_samples: ``N`` samples per policy and decision.
        rho: decay of the backward-coherence weights over the overlap.
        num_mode: ``K = N // num_mode`` samples survive the backward step.
        n_action_steps: ``m``, actions executed per decision (1: closed loop).
        seed: seed of the latent draws (same seed -> same samples).
        action_scale, action_offset: the normalization the distances are taken in.
    """

    n_samples: int = 10
    rho: float = 0.99
    num_mode: int = 3
    n_action_steps: int = 1
    seed: int = 0
    action_scale: Any = None
    action_offset: Any = None

    def __post_init__(self) -> None:
        for name, low in (("n_samples", 1), ("num_mode", 1), ("n_action_steps", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                raise ValueError(f"{name} must be an int >= {low}; got {v!r}")
        if not (isinstance(self.rho, int | float) and 0.0 < float(self.rho) <= 1.0):
            raise ValueError(f"rho must be a number in (0, 1]; got {self.rho!r}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The accepted parameter names."""
        return tuple(f.name for f in fields(cls))


def _mean_smallest(d: np.ndarray, k: int) -> np.ndarray:
    """Mean of the ``k`` smallest entries along the last axis (0 where ``k = 0``)."""
    if k <= 0:
        return np.zeros(d.shape[:-1])
    return np.sort(d, axis=-1)[..., :k].mean(-1)


def bid_select(
    strong: np.ndarray,
    weak: np.ndarray,
    prior: np.ndarray | None,
    *,
    rho: float = 0.99,
    num_mode: int = 3,
) -> tuple[int, np.ndarray]:
    """One decision of the rule for one stream: ``(index into strong, score of each sample)``.

    ``strong``, ``weak``: ``(N, H, A)`` normalized samples; ``prior``: ``(L, A)`` or ``None``.
    The scores of samples dropped by the backward step are ``inf``.
    """
    N = strong.shape[0]
    if prior is not None and prior.shape[0] > 0:
        L = prior.shape[0]
        w = rho ** np.arange(L)
        w = w / w.sum()
        b_s = (np.linalg.norm(strong[:, :L] - prior, axis=-1) * w).sum(-1)
        b_w = (np.linalg.norm(weak[:, :L] - prior, axis=-1) * w).sum(-1)
        K = max(1, N // num_mode)
        keep_s = np.argsort(b_s, kind="stable")[:K]
        keep_w = np.argsort(b_w, kind="stable")[:K]
    else:
        K = N
        b_s = np.zeros(N)
        keep_s = keep_w = np.arange(N)
    S, W = strong[keep_s], weak[keep_w]
    d_pos = np.linalg.norm(S[:, None] - S[None], axis=-1).mean(-1)  # (K, K)
    np.fill_diagonal(d_pos, np.inf)
    pos = _mean_smallest(d_pos, K // 2) if K > 1 else np.zeros(K)
    d_neg = np.linalg.norm(S[:, None] - W[None], axis=-1).mean(-1)  # (K, K)
    neg = _mean_smallest(d_neg, max(1, K // 2))
    score = np.full(N, np.inf)
    score[keep_s] = b_s[keep_s] + pos - neg
    return int(keep_s[int(np.argmin(score[keep_s]))]), score
