"""Temporal ensembling around any chunking policy, with stable-baselines3's ``predict``.

:class:`TemporalEnsembleWrapper` puts a :class:`~oneact_gym.execution.ensembler.TemporalEnsembler`
around any object with ``predict_chunk(observation) -> (n_envs, H, A)`` (or a plain callable) and
exposes ``predict(observation, state, episode_start, deterministic)``, so SB3's
``evaluate_policy`` and :func:`oneact_gym.evaluation.rollouts.evaluate_success` run it. The rule
itself is
written out in :mod:`oneact_gym.execution.ensembler`; which rule and parameters a ``mode``
name means is the one registry, :mod:`oneact_gym.execution.registry`.

The names of the ensembler and the presets are re-exported here, so the import paths of earlier
releases (``from oneact_gym.wrappers.temporal_ensemble import TemporalEnsembler``) keep working.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from oneact_gym.envs.spaces import is_batched_observation
from oneact_gym.execution.ensembler import (
    DEFAULT_GROUPS,
    EnsembleConfig,
    TemporalEnsembler,
    default_reset_steps,
    ensemble_weights,
)
from oneact_gym.execution.presets import (
    ENSEMBLE_MODES,
    ENSEMBLE_VARIANTS,
    EXECUTION_MODES,
    EXTRA_VARIANTS,
    PAPER_VARIANTS,
    TABLE1_KEYS,
    execution_params,
    mode_params,
)
from oneact_gym.execution.registry import ModeError, get_mode

__all__ = [
    "ACTION_STD_CLIP",
    "TemporalEnsembleWrapper",
    # re-exported from ensembler.py and ensemble_modes.py (the import paths of earlier releases)
    "DEFAULT_GROUPS",
    "ENSEMBLE_MODES",
    "ENSEMBLE_VARIANTS",
    "EXECUTION_MODES",
    "EXTRA_VARIANTS",
    "PAPER_VARIANTS",
    "TABLE1_KEYS",
    "EnsembleConfig",
    "TemporalEnsembler",
    "default_reset_steps",
    "ensemble_weights",
    "execution_params",
    "mode_params",
]

ACTION_STD_CLIP: tuple[float, float] = (1e-2, 10.0)
"""Bounds applied to a policy's ``action_stats["std"]`` before it becomes ``action_scale``
(the published code clipped the dataset std to this range)."""


def _to_numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach") and hasattr(value, "cpu"):  # a torch tensor, without importing it
        value = value.detach().cpu().numpy()
    return np.asarray(value)


def _add_batch_axis(observation: Any) -> Any:
    if isinstance(observation, Mapping):
        return {key: _add_batch_axis(value) for key, value in observation.items()}
    if hasattr(observation, "shape") and hasattr(observation, "__getitem__"):
        return observation[None]
    return np.asarray(observation)[None]


def _batch_size(observation: Any) -> int | None:
    """Leading axis of a batched observation (of its ``state`` for a Dict); None without one."""
    if isinstance(observation, Mapping):
        value = observation.get("state", next(iter(observation.values()), None))
        return None if value is None else _batch_size(value)
    shape = np.shape(observation)
    return int(shape[0]) if shape else None


def _float_chunks(chunks: np.ndarray) -> np.ndarray:
    """``chunks`` as floats: integer or bool chunks become float32 (the action space's dtype), so
    the actions are not rounded to whole metres; other kinds (complex, object, text) are refused."""
    if chunks.dtype.kind == "f":
        return chunks
    if chunks.dtype.kind in "biu":
        return chunks.astype(np.float32)
    raise TypeError(
        f"predict_chunk returned chunks of dtype {chunks.dtype}: return real numbers, "
        "e.g. np.asarray(chunk, dtype=np.float32)"
    )


class TemporalEnsembleWrapper:
    """Temporal ensembling around any chunking policy, with stable-baselines3's ``predict``.

    Args:
        policy: an object with ``predict_chunk(observation) -> (n_envs, H, A)`` (numpy or torch;
            ``(H, A)`` for one unbatched observation), or a callable with that signature.
        mode: a registered execution mode (:func:`oneact_gym.execution.registered_modes`):
            the paper's ``"none"``, ``"fixed"``, ``"adaptive"``, ``"reset"``,
            ``"adaptive+reset"``, the field's ``"chunk_m"``, ``"cogact"``, ``"async"``, ours,
            ``"consensus"``, a Table 1 variant (``"only_adaptive_k_beta_0.5"``), or one you
            registered (:func:`oneact_gym.execution.register_mode`). ``"bid"`` needs sampled
            chunks and runs in :class:`~oneact_gym.wrappers.BidirectionalDecodingWrapper`.
        observation_space: optional gymnasium space of *one* observation, used to tell a single
            observation from a batch; defaults to ``policy.observation_space`` when present.
            For a Dict space with a 1-D ``state`` (every OneAct env) the test is
            :func:`oneact_gym.envs.spaces.is_batched_observation`; for other spaces, the
            observation's shape against the space's. Without a space the chunk's rank decides
            (``(H, A)`` = single).
        **params: :class:`EnsembleConfig` fields overriding the preset.

    The :class:`TemporalEnsembler` is built on the first call, when ``H``, ``A`` and the number
    of envs are known. If neither ``action_scale`` nor ``action_offset`` is given and the policy
    has ``action_stats = {"mean": (A,), "std": (A,)}``, the std is computed on actions normalized
    with those statistics (``offset = mean``, ``scale = clip(std, 1e-2, 10)``). If there are no
    statistics either, the actions stay unnormalized -- the adaptive k and the reset cutoff are
    then in the actions' own units (metres for OneAct envs), where the cutoff 0.5 almost never
    trips -- and a mode that uses the std (adaptive or reset) warns once per wrapper
    (``UserWarning``) with the fix: pass ``action_scale`` (e.g. the per-dim std of the training
    actions). The scale is not guessed from an action space: bounds are not a spread.

    Chunks are taken as floats: integer or bool chunks are cast to float32; complex, object or
    text chunks raise ``TypeError``. A policy that returns a number of chunk rows other than the
    number of envs (the length of ``episode_start``, or of the observation batch when the space
    tells) raises ``ValueError`` naming both numbers.

    Episode bookkeeping: when ``episode_start[i]`` is true (or :meth:`reset` is called), stream
    ``i``'s finished episode (if it ran any step) is appended to :attr:`finished_episodes` as
    ``{"env", "steps", "resets", "mean_k_position", "mean_k"}`` *before* the stream is cleared;
    ``mean_k_position`` is the mean k of the first group. :attr:`episode_stats` gives the same
    numbers for the episodes still running. :attr:`last_diagnostics` holds the ensembler's
    diagnostics of the last :meth:`predict` and ``new_chunk``, ``(n_envs,)`` bools: the streams
    that took in a new chunk at that step (the chunk switches of the smoothness metrics).
    """

    def __init__(
        self,
        policy: Any,
        mode: str = "fixed",
        *,
        observation_space: Any = None,
        **params: Any,
    ) -> None:
        if hasattr(policy, "predict_chunk"):
            self._predict_chunk: Callable[[Any], Any] = policy.predict_chunk
        elif callable(policy):
            self._predict_chunk = policy
        else:
            raise TypeError(
                "policy must have predict_chunk(observation) -> (n_envs, H, A) or be a callable "
                f"with that signature; got {type(policy).__name__}"
            )
        self.policy = policy
        self.mode = mode
        spec = get_mode(mode)
        self._rule_cls: Any = spec.rule_class()
        if self._rule_cls is None:
            raise ModeError(
                f"mode {mode!r} runs in its own executor, {spec.executor}: build it with "
                f"oneact_gym.execution.make_executor({mode!r}, policy, ...)"
            )
        self.params: dict[str, Any] = {**spec.params, **params}
        config_cls = getattr(self._rule_cls, "config_class", EnsembleConfig)
        if config_cls is None:
            raise TypeError(
                f"rule {self._rule_cls.__name__} of mode {mode!r} sets no config_class (a "
                "frozen dataclass of its parameters with a names() classmethod)"
            )
        unknown = sorted(set(self.params) - set(config_cls.names()))
        if unknown:
            what = "ensembler" if config_cls is EnsembleConfig else mode
            raise TypeError(
                f"unknown {what} parameter(s) {unknown}; valid: {list(config_cls.names())}"
            )
        config_cls(**self.params)  # fail at construction, not at the first step
        if observation_space is None:
            observation_space = getattr(policy, "observation_space", None)
        self.observation_space = observation_space
        self.ensembler: Any = None  # TemporalEnsembler, or a rule of execution_rules.py
        self.finished_episodes: list[dict[str, Any]] = []
        self.last_diagnostics: dict[str, np.ndarray] | None = None
        self.n_policy_calls: int = 0
        self.action_stats_source: str | None = None
        self._single: bool = False
        self._dtype: np.dtype = np.dtype(np.float64)
        self._warned_unscaled: bool = False

    # ------------------------------------------------------------------ SB3 contract
    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """One action per env for ``observation`` (single or batched, array or dict).

        Streams where ``episode_start[i]`` is true are reset first. ``state`` is returned as is
        and ``deterministic`` is ignored (the chunk is whatever the policy returns). In mode
        ``"none"`` the policy is only queried on steps where some stream needs a new chunk.

        Returns:
            ``(actions, state)``: actions ``(n_envs, A)``, or ``(A,)`` for a single observation,
            in the dtype of the policy's chunks (float32 for integer chunks).
        """
        single = self._is_single(observation)
        obs = _add_batch_axis(observation) if single else observation
        starts = None
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
        ens = self._start_episodes(starts)
        chunks = None
        needs = None if ens is None else ens.needs_chunk()
        if needs is None or needs.any():
            extra = {}
            if ens is not None and getattr(ens, "wants_prefix", False):  # rtc: committed actions
                prefix, lens = ens.prefix()
                if np.any(lens):  # none committed: any chunk policy's plain call
                    extra = {"prefix": prefix, "prefix_len": lens}
            chunks, single = self._query(obs, single, starts, extra)
            if ens is None:
                ens = self._build(chunks.shape)
            elif chunks.shape[0] != ens.n_envs:
                raise ValueError(
                    f"the policy returned {chunks.shape[0]} chunks but the wrapper runs "
                    f"{ens.n_envs} envs; change the number of envs only with all episodes starting"
                )
            self._single = bool(single)
        elif single is None:
            single = self._single
        actions = ens.update(chunks).astype(self._dtype, copy=False)
        took = getattr(ens, "took_chunk", None)  # rules whose chunks arrive late say when
        if took is not None:
            needs = took
        elif needs is None or chunks is None:
            needs = np.full(ens.n_envs, chunks is not None)
        self.last_diagnostics = {**ens.diagnostics, "new_chunk": np.array(needs, dtype=bool)}
        return (actions[0] if single else actions), state

    def reset(self, env_indices: Sequence[int] | np.ndarray | None = None) -> None:
        """End the episodes of ``env_indices`` (``None``: all): record them, clear the streams."""
        if self.ensembler is None:
            return
        idx = self.ensembler._env_index(env_indices)
        self._end_episodes(idx)

    # ------------------------------------------------------------------ bookkeeping
    @property
    def reset_counts(self) -> np.ndarray:
        """``(n_envs,)`` resets triggered since each stream's episode start (empty before use)."""
        if self.ensembler is None:
            return np.zeros(0, dtype=np.intp)
        return self.ensembler._reset_count.copy()

    @property
    def episode_stats(self) -> dict[str, np.ndarray] | None:
        """:attr:`TemporalEnsembler.episode_stats` of the running episodes (None before use)."""
        return None if self.ensembler is None else self.ensembler.episode_stats

    def _start_episodes(self, starts: np.ndarray | None) -> TemporalEnsembler | None:
        """End the episodes flagged in ``starts``; drop the ensembler when all start with another
        number of envs. Returns the ensembler to use (None: build one from the next chunks)."""
        ens = self.ensembler
        if ens is None or starts is None:
            return ens
        if starts.shape[0] == ens.n_envs:
            if starts.any():
                self._end_episodes(np.flatnonzero(starts))
        elif starts.all():
            self._end_episodes(np.arange(ens.n_envs))
            self.ensembler = None
        else:
            raise ValueError(
                f"episode_start has {starts.shape[0]} entries but the wrapper runs "
                f"{ens.n_envs} envs; the number of envs may only change when all episodes "
                "start (episode_start all true) or after reset()"
            )
        return self.ensembler

    def _query(
        self, obs: Any, single: bool | None, starts: np.ndarray | None,
        extra: Mapping[str, Any] | None = None,
    ) -> tuple[np.ndarray, bool | None]:  # fmt: skip
        """The policy's ``(n_envs, H, A)`` float chunks for ``obs`` (``extra``: keyword
        arguments of ``predict_chunk``, the ``rtc`` prefix), and whether it was single."""
        chunks = _to_numpy(self._predict_chunk(obs, **(extra or {})))
        self.n_policy_calls += 1
        if chunks.ndim == 2:
            if single is False:
                raise ValueError(
                    f"the policy returned one chunk {chunks.shape} for a batched observation"
                )
            single, chunks = True, chunks[None]
        if chunks.ndim != 3:
            raise ValueError(
                "predict_chunk must return (n_envs, chunk_size, action_dim) or "
                f"(chunk_size, action_dim); got shape {chunks.shape}"
            )
        chunks = _float_chunks(chunks)
        self._dtype = chunks.dtype
        n_envs, source = None, ""  # unknown without episode_start or an observation space
        if starts is not None:
            n_envs, source = starts.shape[0], f"episode_start has {starts.shape[0]} entries"
        elif single is False:
            n_envs, source = _batch_size(obs), "the observation batch"
        elif single:
            n_envs, source = 1, "a single observation"
        if n_envs is not None and chunks.shape[0] != n_envs:
            raise ValueError(
                f"the policy returned {chunks.shape[0]} chunk rows for {n_envs} "
                f"env{'s' if n_envs != 1 else ''} ({source}): "
                "predict_chunk must return one chunk per env, (n_envs, chunk_size, action_dim)"
            )
        return chunks, single

    def _end_episodes(self, idx: np.ndarray) -> None:
        ens = self.ensembler
        if ens is None:
            return
        stats = ens.episode_stats
        for i in np.asarray(idx).tolist():
            steps = int(stats["steps"][i])
            if steps == 0:
                continue
            mean_k = stats["mean_k"][i]
            self.finished_episodes.append(
                {
                    "env": i,
                    "steps": steps,
                    "resets": int(stats["resets"][i]),
                    "mean_k_position": float(mean_k[0]),
                    "mean_k": mean_k.tolist(),
                }
            )
        ens.reset(idx)

    def _build(self, shape: tuple[int, ...]) -> TemporalEnsembler:
        n_envs, chunk_size, action_dim = (int(v) for v in shape)
        params = dict(self.params)
        if params.get("action_scale") is None and params.get("action_offset") is None:
            stats = getattr(self.policy, "action_stats", None)
            if isinstance(stats, Mapping) and stats.get("std") is not None:
                std = np.asarray(_to_numpy(stats["std"]), dtype=np.float64).reshape(-1)
                params["action_scale"] = np.clip(std, *ACTION_STD_CLIP)
                if stats.get("mean") is not None:
                    mean = _to_numpy(stats["mean"])
                    params["action_offset"] = np.asarray(mean, dtype=np.float64).reshape(-1)
                self.action_stats_source = "policy.action_stats"
        else:
            self.action_stats_source = "params"
        self.ensembler = self._rule_cls(chunk_size, action_dim, n_envs, **params)
        cfg = self.ensembler.config
        uses_std = getattr(cfg, "ensemble", False) and (cfg.adaptive or cfg.reset)
        if uses_std and self.action_stats_source is None and not self._warned_unscaled:
            self._warned_unscaled = True
            warnings.warn(
                f"TemporalEnsembleWrapper(mode={self.mode!r}): the policy has no action_stats "
                "and neither action_scale nor action_offset was given, so the adaptive k and "
                f"the reset cutoff ({cfg.cutoff}) act on raw actions (metres for OneAct envs), "
                "where resets almost never trigger; pass action_scale= (the per-dim std of the "
                "training actions) or give the policy action_stats={'mean': ..., 'std': ...}",
                UserWarning,
                stacklevel=3,
            )
        return self.ensembler

    def _is_single(self, observation: Any) -> bool | None:
        """One env's observation (True), a batch (False), or unknown (None: no space)."""
        space = self.observation_space
        if space is None:
            return None
        sub = getattr(space, "spaces", None)
        if isinstance(sub, Mapping) and isinstance(observation, Mapping):
            state_shape = getattr(sub.get("state"), "shape", None)
            if "state" in observation and state_shape is not None and len(state_shape) == 1:
                # the observation contract of every OneAct env: one test, in envs/spaces.py
                return not is_batched_observation(observation, state_dim=int(state_shape[0]))
            for key, key_space in sub.items():  # another Dict space: the first key it shares
                if key in observation and getattr(key_space, "shape", None) is not None:
                    return tuple(np.shape(observation[key])) == tuple(key_space.shape)
            return None
        shape = getattr(space, "shape", None)
        if shape is None or isinstance(observation, Mapping):
            return None
        return tuple(np.shape(observation)) == tuple(shape)

    def __repr__(self) -> str:
        return f"TemporalEnsembleWrapper({type(self.policy).__name__}, mode={self.mode!r})"
