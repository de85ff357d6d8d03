"""Smoothness of executed targets: the formulas on known sequences, the chunk switches each rule
reports, and the metrics in evaluate_success, run's, bench's and the suite's reports."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from oneact_gym.wrappers import TemporalEnsembleWrapper

import oneact_gym  # noqa: F401
from oneact_gym.evaluation import EvalResult, evaluate_success
from oneact_gym.evaluation.smoothness import (
    SMOOTHNESS_METRICS,
    control_period_s,
    episode_smoothness,
    mean_smoothness,
    target_positions,
)

DT = 0.04
_EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "wrap_custom_chunk_policy.py"


def _chunker_class():
    spec = importlib.util.spec_from_file_location("wrap_example_smooth", _EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ScriptedPushChunker


ScriptedPushChunker = _chunker_class()


def test_constant_targets_are_perfectly_smooth():
    p = np.tile([0.1, -0.2, 0.3], (10, 1))
    m = episode_smoothness(p, DT, [True] + [False] * 4 + [True] + [False] * 4)
    assert m == {"jerk_rms": 0.0, "atv": 0.0, "max_step_m": 0.0, "switch_jump_m": 0.0}


def test_straight_line_at_constant_speed_has_no_jerk():
    step = np.array([0.003, -0.004, 0.0])  # 5 mm per step
    p = np.arange(12)[:, None] * step
    m = episode_smoothness(p, DT)
    assert m["jerk_rms"] == pytest.approx(0.0, abs=1e-9)
    assert m["atv"] == pytest.approx(0.005) and m["max_step_m"] == pytest.approx(0.005)
    assert math.isnan(m["switch_jump_m"])  # no switches told


def test_cubic_gives_its_third_derivative():
    c = 1e-4  # p = c * t^3 [m], t in steps: the third difference is 6c every step
    t = np.arange(20, dtype=float)
    p = np.stack([c * t**3, np.zeros_like(t), np.zeros_like(t)], axis=1)
    m = episode_smoothness(p, DT)
    assert m["jerk_rms"] == pytest.approx(6 * c / DT**3)
    steps = np.abs(np.diff(c * t**3))
    assert m["atv"] == pytest.approx(steps.mean()) and m["max_step_m"] == pytest.approx(steps.max())


def test_switch_jump_is_the_step_into_each_new_chunk():
    p = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0.03, 0.04, 0], [0.03, 0.04, 0],
                  [0.03, 0.04, 0.01]], dtype=float)  # fmt: skip
    flags = [True, False, False, True, False, True]
    m = episode_smoothness(p, DT, flags)
    assert m["switch_jump_m"] == pytest.approx((0.05 + 0.01) / 2)
    assert m["max_step_m"] == pytest.approx(0.05)
    # the first step's chunk is no switch; no other: undefined
    only_first = episode_smoothness(p, DT, [True] + [False] * 5)
    assert math.isnan(only_first["switch_jump_m"])


def test_short_episodes_and_bad_input():
    m = episode_smoothness(np.zeros((3, 3)), DT)
    assert math.isnan(m["jerk_rms"]) and m["atv"] == 0.0
    m = episode_smoothness(np.zeros((1, 3)), DT)
    assert all(math.isnan(m[k]) for k in ("jerk_rms", "atv", "max_step_m"))
    assert math.isnan(episode_smoothness(np.zeros((8, 3)), None)["jerk_rms"])
    with pytest.raises(ValueError, match="new_chunk has 2 steps, positions 8"):
        episode_smoothness(np.zeros((8, 3)), DT, [True, False])
    with pytest.raises(ValueError, match=r"\(T, D\)"):
        episode_smoothness(np.zeros((2, 2, 2)), DT)


def test_positions_and_period_and_means():
    assert target_positions([1, 2, 3, 0.04]).tolist() == [1.0, 2.0, 3.0]
    assert target_positions([1, 2]).tolist() == [1.0, 2.0]

    class Env:
        dt = 0.02

    assert control_period_s(Env()) == 0.02
    assert control_period_s(object()) is None
    means = mean_smoothness({"jerk_rms": [1.0, math.nan, 3.0], "atv": []})
    assert means["jerk_rms"] == 2.0 and math.isnan(means["atv"])
    assert set(means) == set(SMOOTHNESS_METRICS)


def _evaluate(mode: str, **kw):
    policy = TemporalEnsembleWrapper(ScriptedPushChunker(chunk_size=10), mode=mode, **kw)
    return evaluate_success(policy, "OneAct/Push-v0", n_episodes=2, seed=3, n_envs=2,
                            max_steps=40), policy  # fmt: skip


def test_plain_chunking_switches_every_chunk_and_ensembling_every_step():
    none, wrapper = _evaluate("none")
    assert wrapper.last_diagnostics["new_chunk"].shape == (2,)
    per_ep = none.episode_smoothness
    assert set(per_ep) == set(SMOOTHNESS_METRICS) and len(per_ep["atv"]) == 2
    assert all(np.isfinite(per_ep[k]).all() for k in SMOOTHNESS_METRICS)
    assert 0 < none.smoothness["atv"] <= none.smoothness["max_step_m"]
    fixed, _ = _evaluate("fixed", action_scale=0.05)
    # a new chunk every step: the switch jump is the mean step
    for jump, atv in zip(fixed.episode_smoothness["switch_jump_m"],
                         fixed.episode_smoothness["atv"], strict=True):  # fmt: skip
        assert jump == pytest.approx(atv)
    assert "jerk_rms" in none.summary() and "switch_jump" in none.summary()


def test_eval_result_round_trip_and_old_results():
    res, _ = _evaluate("none")
    back = EvalResult.from_dict(res.to_dict())
    assert back.episode_smoothness == res.episode_smoothness
    assert res.to_dict()["smoothness"] == pytest.approx(res.smoothness)
    old = {k: v for k, v in res.to_dict().items() if k not in ("episode_smoothness", "smoothness")}
    legacy = EvalResult.from_dict(old)
    assert all(math.isnan(v) for v in legacy.smoothness.values())
    assert "jerk" not in legacy.summary()


def test_bid_reports_its_chunk_switches():
    from oneact_gym.wrappers.bidirectional import BidirectionalDecodingWrapper

    class Sampler:
        def sample_chunks(self, observation, n_samples, rng):
            chunk = ScriptedPushChunker(chunk_size=8).predict_chunk(observation)
            return np.repeat(chunk[:, None], n_samples, axis=1)

    bid = BidirectionalDecodingWrapper(Sampler(), Sampler(), n_samples=2, n_action_steps=4)
    res = evaluate_success(bid, "OneAct/Push-v0", n_episodes=1, seed=3, max_steps=20)
    assert np.isfinite(res.episode_smoothness["switch_jump_m"]).all()
