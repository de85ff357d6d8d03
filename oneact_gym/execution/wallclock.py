"""Inference that takes wall-clock time: a chunk needs ``d`` control ticks to compute while the
arm keeps executing what its rule has, as on a robot.

The suite's ``latency`` perturbation delays *observations* by whole steps and still gives the
rule a fresh chunk whenever it asks. On a robot the policy runs beside the control loop: an
inference started on the observation of tick ``t`` delivers its chunk at tick ``t + d``, one
inference runs at a time, and entry ``j`` of that chunk is the action for tick ``t + j`` -- its
first ``d`` entries are already past when it arrives. :class:`WallClockExecutor` runs any
execution rule of the registry that way:

* **One policy worker per env, always busy.** At an episode's start the first chunk is awaited
  (computed on the reset observation; the episode clock starts when the robot has something to
  do, as LeRobot's async client does). From tick 1 on, whenever the worker is idle it starts an
  inference on the current observation; it finishes ``d`` ticks later and starts the next one on
  that tick's observation. The newest finished chunk is therefore ``d`` to ``2d - 1`` ticks old.
* **The rule reads the newest finished chunk, aligned to now.** Whenever the rule asks for a
  chunk (every tick for the per-step ensemblers: ``fixed``, ``adaptive``, ``adaptive+reset``,
  ``cogact``; at their boundaries for the queue rules: ``none``, ``chunk_m``, ``consensus``) it
  is given the newest finished chunk with the entries for past ticks dropped and its last entry
  repeated to fill ``H`` (holding the final target once the plan runs out). So per-step rules
  *reuse* the newest chunk at every tick (a non-blocking control loop that reads the policy
  thread's latest output), and queue rules *overlap*: their next chunk was computed while they
  executed the last one.
* ``async`` is LeRobot's own answer to this and runs natively: its ``delay_steps`` is ``d``
  (:func:`wall_clock_executor`). ``bid`` needs sampled chunks from two policies per decision and
  is not run under this clock.

``d = 0`` is the synchronous loop of every other evaluation (a fresh chunk whenever asked).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["WallClockExecutor", "runs_on_wall_clock", "wall_clock_executor"]


def _rows(obs: Any, idx: np.ndarray) -> Any:
    """Rows ``idx`` of a batched observation (an array or a dict of arrays)."""
    if isinstance(obs, Mapping):
        return {k: np.asarray(v)[idx] for k, v in obs.items()}
    return np.asarray(obs)[idx]


class _NewestChunks:
    """The chunk source the rule's wrapper queries: the executor's aligned newest chunks."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.aligned: np.ndarray | None = None

    @property
    def action_stats(self) -> Any:
        """The policy's action statistics (the wrapper normalizes with them)."""
        return getattr(self.policy, "action_stats", None)

    @property
    def observation_space(self) -> Any:
        """The policy's observation space."""
        return getattr(self.policy, "observation_space", None)

    def predict_chunk(self, observation: Any) -> np.ndarray:
        """The aligned newest chunks of every env (``observation`` is the executor's)."""
        del observation
        assert self.aligned is not None, "WallClockExecutor sets the chunks before each step"
        return self.aligned


class WallClockExecutor:
    """Run execution ``mode`` on ``policy`` with inference taking ``delay`` ticks (module doc).

    Args:
        policy: a chunk policy, ``predict_chunk(batched observation) -> (n_envs, H, A)``.
        mode: a registered mode whose rule keeps per-env streams (not ``bid``).
        delay: ``d``, control ticks one inference takes (``>= 0``).
        **params: the mode's parameters (as :func:`~oneact_gym.execution.make_executor`'s).

    SB3 ``predict`` contract: batched observations and ``episode_start`` flags, as in
    :func:`~oneact_gym.evaluation.evaluate_success`. :attr:`last_diagnostics` are the rule's
    (``new_chunk``: the rule took the newest chunk in at that tick); :attr:`n_policy_calls`
    counts batched inferences.
    """

    def __init__(self, policy: Any, mode: str, delay: int, **params: Any) -> None:
        from oneact_gym.execution.registry import make_executor

        if isinstance(delay, bool) or not isinstance(delay, int | np.integer) or delay < 0:
            raise ValueError(f"delay must be an int >= 0 control ticks; got {delay!r}")
        if not callable(getattr(policy, "predict_chunk", None)):
            raise TypeError(
                f"the wall clock needs predict_chunk(observation); {type(policy).__name__} has none"
            )
        self.policy, self.mode, self.delay = policy, mode, int(delay)
        self._source = _NewestChunks(policy)
        self.inner = make_executor(mode, self._source, **params)
        self.n_policy_calls = 0
        self._tick: np.ndarray | None = None  # per env: the tick about to be executed
        self._newest: np.ndarray | None = None  # (E, H, A) newest finished chunks
        self._newest_t = np.zeros(0, dtype=np.intp)  # tick whose observation made them
        self._pending: np.ndarray | None = None  # (E, H, A) chunks in flight
        self._pend_t = np.zeros(0, dtype=np.intp)  # their observation's tick, -1 = idle

    @property
    def last_diagnostics(self) -> Any:
        """The rule's diagnostics of the last step."""
        return getattr(self.inner, "last_diagnostics", None)

    def _infer(self, obs: Any, idx: np.ndarray) -> np.ndarray:
        chunks = np.asarray(self.policy.predict_chunk(_rows(obs, idx)), dtype=np.float64)
        self.n_policy_calls += 1
        return chunks

    def _start_episodes(self, obs: Any, starts: np.ndarray) -> None:
        idx = np.flatnonzero(starts)
        if idx.size == 0:
            return
        first = self._infer(obs, idx)  # awaited: the episode starts on it
        if self._newest is None or self._newest.shape[0] != starts.shape[0]:
            E = starts.shape[0]
            if idx.size != E:
                raise ValueError("the first step must start every env's episode")
            self._newest = np.zeros((E, *first.shape[1:]))
            self._pending = np.zeros_like(self._newest)
            self._tick = np.zeros(E, dtype=np.intp)
            self._newest_t = np.zeros(E, dtype=np.intp)
            self._pend_t = np.full(E, -1, dtype=np.intp)
        self._newest[idx] = first
        self._newest_t[idx] = 0
        self._tick[idx] = 0
        self._pend_t[idx] = -1

    def _run_worker(self, obs: Any, starts: np.ndarray) -> None:
        """Finish the inferences due at this tick, then start one on every idle worker."""
        tick, pend = self._tick, self._pend_t
        done = (pend >= 0) & (tick >= pend + self.delay)
        self._newest[done] = self._pending[done]
        self._newest_t[done] = pend[done]
        pend[done] = -1
        idle = (pend < 0) & ~starts
        if self.delay == 0:  # synchronous: the chunk of this very tick
            idx = np.flatnonzero(idle)
            if idx.size:
                self._newest[idx] = self._infer(obs, idx)
                self._newest_t[idx] = tick[idx]
            return
        idx = np.flatnonzero(idle)
        if idx.size:
            self._pending[idx] = self._infer(obs, idx)
            pend[idx] = tick[idx]

    def _aligned(self) -> np.ndarray:
        E, H, _ = self._newest.shape
        shift = np.clip(self._tick - self._newest_t, 0, H - 1)
        j = np.minimum(np.arange(H)[None, :] + shift[:, None], H - 1)  # past entries dropped
        return self._newest[np.arange(E)[:, None], j]

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:  # fmt: skip
        """One action per env at this tick (batched observations)."""
        n = len(next(iter(observation.values()))) if isinstance(observation, Mapping) else len(
            observation
        )
        if episode_start is None:
            starts = np.zeros(n, dtype=bool) if self._tick is not None else np.ones(n, bool)
        else:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
        if self._tick is None or self._tick.shape[0] != n:
            starts = np.ones(n, dtype=bool)
        self._start_episodes(observation, starts)
        self._run_worker(observation, starts)
        self._source.aligned = self._aligned()
        actions, state = self.inner.predict(
            observation, state=state, episode_start=starts, deterministic=deterministic
        )
        self._tick += 1
        return actions, state

    def __repr__(self) -> str:
        return f"WallClockExecutor({self.mode!r}, delay={self.delay})"


def runs_on_wall_clock(mode: str) -> bool:
    """Whether :func:`wall_clock_executor` runs ``mode`` (per-stream rules; not ``bid``)."""
    from oneact_gym.execution.registry import get_mode

    spec = get_mode(mode)
    return not spec.needs_weak_policy and spec.rule_class() is not None


def wall_clock_executor(mode: str, policy: Any, delay: int, **params: Any) -> Any:
    """The SB3-``predict`` object that runs ``mode`` with inference taking ``delay`` ticks:
    ``async`` natively (``delay_steps = delay``), every other per-stream rule in a
    :class:`WallClockExecutor`. ``bid`` raises :class:`~oneact_gym.execution.registry.ModeError`.
    """
    from oneact_gym.execution.registry import ModeError, get_mode, make_executor

    spec = get_mode(mode)
    if not runs_on_wall_clock(mode):
        raise ModeError(
            f"execution mode {mode!r} runs in its own executor ({spec.executor}) and has no "
            "wall-clock variant: the wall clock drives per-stream rules"
        )
    if "delay_steps" in {**spec.params, **params}:  # async: LeRobot's own delayed queue
        return make_executor(mode, policy, **{**params, "delay_steps": int(delay)})
    if delay == 0:
        return make_executor(mode, policy, **params)
    return WallClockExecutor(policy, mode, int(delay), **params)
