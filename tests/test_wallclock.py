"""Inference that takes d control ticks (execution/wallclock.py): chunks aligned to the tick they
are executed at, never younger than d ticks, one inference in flight, async natively, and the
suite's ``wallclock`` condition."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from oneact_gym.wrappers import TemporalEnsembleWrapper

from oneact_gym.execution.registry import ModeError
from oneact_gym.execution.wallclock import (
    WallClockExecutor,
    runs_on_wall_clock,
    wall_clock_executor,
)

H = 8


class TickChunks:
    """Entry j of the chunk made from the observation of tick t is ``[t + j, t, 0, 0]``: the
    tick it is meant for, and the tick of the observation it was made from."""

    def __init__(self, chunk_size: int = H) -> None:
        self.chunk_size = chunk_size

    def predict_chunk(self, observation):
        t = np.asarray(observation["state"])[:, 0]
        j = np.arange(self.chunk_size)
        out = np.zeros((len(t), self.chunk_size, 4))
        out[:, :, 0] = t[:, None] + j[None, :]
        out[:, :, 1] = t[:, None]
        return out


def _obs(ticks):
    state = np.zeros((len(ticks), 4), dtype=np.float32)
    state[:, 0] = ticks
    return {"state": state}


def _run(mode: str, delay: int, n_ticks: int = 30, n_envs: int = 2, chunk_size: int = H,
         **params):  # fmt: skip
    policy = TickChunks(chunk_size)
    ex = WallClockExecutor(policy, mode, delay, **params)
    actions = []
    for t in range(n_ticks):
        starts = np.full(n_envs, t == 0)
        a, _ = ex.predict(_obs([t] * n_envs), episode_start=starts)
        actions.append(np.asarray(a))
    return np.stack(actions), ex, policy


@pytest.mark.parametrize("mode", ["fixed", "adaptive+reset", "cogact", "chunk_m", "consensus"])
@pytest.mark.parametrize("delay", [1, 2, 5])
def test_every_action_is_meant_for_its_tick_and_made_at_least_d_ticks_before(mode, delay):
    # chunks longer than the run: no aligned chunk runs out (test_plain_chunking_holds_...)
    acts, ex, _ = _run(mode, delay, chunk_size=64, action_scale=1.0)
    ticks = np.arange(acts.shape[0])
    # every candidate for tick t says t (aligned), so any weighted rule executes exactly t
    np.testing.assert_allclose(acts[:, :, 0], np.repeat(ticks[:, None], 2, axis=1), atol=1e-9)
    # made from observations at least d ticks old (the reset's awaited chunk excepted)
    made = acts[:, :, 1]
    assert (made <= np.maximum(ticks - delay, 0)[:, None] + 1e-9).all()
    # one inference in flight: a batched call every d ticks after the awaited first one
    assert ex.n_policy_calls == 1 + len(range(1, acts.shape[0], delay))


def test_plain_chunking_holds_once_its_late_chunk_runs_out():
    acts, _, _ = _run("none", 5)
    target = acts[:, 0, 0]
    ticks = np.arange(len(target))
    assert (target[:H] == ticks[:H]).all()  # the awaited first chunk, whole
    # the next chunk is 5 to 9 ticks old when taken: its last entry is held for the rest
    assert (target <= ticks).all() and (target < ticks).any()
    staleness = ticks - acts[:, 0, 1]
    assert staleness[H:].min() >= 5


def test_synchronous_and_async():
    acts, ex, _ = _run("none", 0)  # d = 0: the synchronous loop, a chunk of the very tick
    ticks = np.arange(30)
    assert (acts[:, 0, 0] == ticks).all() and (acts[:, 0, 1] == ticks // H * H).all()
    native = wall_clock_executor("async", TickChunks(), 3)
    assert isinstance(native, TemporalEnsembleWrapper)
    assert native.params["delay_steps"] == 3
    assert isinstance(wall_clock_executor("none", TickChunks(), 0), TemporalEnsembleWrapper)
    assert isinstance(wall_clock_executor("none", TickChunks(), 2), WallClockExecutor)


def test_refusals():
    assert not runs_on_wall_clock("bid") and runs_on_wall_clock("consensus")
    with pytest.raises(ModeError, match="no wall-clock variant"):
        wall_clock_executor("bid", TickChunks(), 2)
    with pytest.raises(ValueError, match="delay must be an int >= 0"):
        WallClockExecutor(TickChunks(), "none", -1)
    with pytest.raises(TypeError, match="predict_chunk"):
        WallClockExecutor(object(), "none", 1)


def test_an_env_that_starts_over_awaits_its_first_chunk_again():
    ex = WallClockExecutor(TickChunks(64), "fixed", 4, action_scale=1.0)
    for t in range(10):
        ex.predict(_obs([t, t]), episode_start=np.array([t == 0, t == 0]))
    # env 1 starts a new episode at tick 10, its observation says 0 again
    a, _ = ex.predict(_obs([10, 0]), episode_start=np.array([False, True]))
    assert a[1, 0] == 0 and a[1, 1] == 0  # its own reset chunk, entry 0
    assert a[0, 0] == 10 and a[0, 1] <= 6


def test_suite_runs_the_wall_clock_condition(tmp_path):
    from dataclasses import replace

    from oneact_gym.experiments.bench.execution_suite import ExecutionSuite, run_execution_suite
    from oneact_gym.experiments.bench.grid import BUDGETS

    tiny = replace(BUDGETS["smoke"], demos=(3,), episodes=2, steps={"push": 2}, n_envs=2,
                   max_steps=12)  # fmt: skip
    suite = ExecutionSuite(bench=tiny, rules=("none", "fixed", "async", "bid"),
                           perturbations=("clean", "wallclock"),
                           sizes={"wallclock": (2,)})  # fmt: skip
    run_execution_suite(suite, tmp_path, progress_bar=False, verbose=False)
    rows = list(csv.DictReader(open(tmp_path / "execution_results.csv")))
    clock = {r["rule"] for r in rows if r["perturbation"] == "wallclock"}
    assert clock == {"none", "fixed", "async"}  # bid has no wall-clock variant
    assert all(r["size"] == "2" and r["jerk_rms"] for r in rows if r["perturbation"] == "wallclock")
    assert "wallclock_2" in (tmp_path / "execution_results.md").read_text()
