"""Tests of the TemporalEnsembler algorithm against small reference implementations.

The references are written here from the description in shared/reference/FACTS.md
("Temporal ensembling"), naively and independently of the vectorized ring buffer:

* ``act_buffer_reference``: ACT's original T x (T + H) buffer of every prediction.
* ``OnlineAverage``: a running weighted average per stream (LeRobot's approach, with one count per
  stream instead of one for the whole batch).
* ``rule_reference``: the whole rule (adaptive k, warm-up, reset replay) for one stream, with
  explicit candidate lists.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oneact_gym.execution import TemporalEnsembler
from oneact_gym.execution.ensembler import default_reset_steps, ensemble_weights
from oneact_gym.execution.presets import (
    ENSEMBLE_MODES,
    ENSEMBLE_VARIANTS,
    PAPER_VARIANTS,
    TABLE1_KEYS,
    mode_params,
)

# --------------------------------------------------------------------------- references


def act_buffer_reference(chunks: np.ndarray, k: float, weigh: str = "oldest") -> np.ndarray:
    """ACT's eval loop: a (T, T + H, A) buffer, row t holds the chunk predicted at step t."""
    T, H, A = chunks.shape
    all_time = np.zeros((T, T + H, A))
    filled = np.zeros((T, T + H), dtype=bool)
    out = np.empty((T, A))
    for t in range(T):
        all_time[t, t : t + H] = chunks[t]
        filled[t, t : t + H] = True
        cands = all_time[filled[:, t], t]  # ascending prediction step: oldest first
        i = np.arange(len(cands), dtype=float)
        if weigh == "newest":
            i = i[::-1]
        w = np.exp(-k * i)
        out[t] = (w / w.sum()) @ cands
    return out


class OnlineAverage:
    """Running weighted average of the predictions for the next H steps, one count per stream."""

    def __init__(self, n_envs: int, chunk_size: int, k: float) -> None:
        self.w = np.exp(-k * np.arange(chunk_size))
        self.cum = np.cumsum(self.w)
        self.avg: list[np.ndarray | None] = [None] * n_envs
        self.count: list[np.ndarray | None] = [None] * n_envs

    def reset(self, e: int) -> None:
        self.avg[e] = self.count[e] = None

    def update(self, chunks: np.ndarray) -> np.ndarray:
        out = []
        for e, chunk in enumerate(chunks):
            if self.avg[e] is None:
                avg, count = chunk.copy(), np.ones(len(chunk), dtype=int)
            else:
                c = self.count[e]
                old = self.avg[e] * self.cum[c - 1][:, None]
                new = (old + chunk[:-1] * self.w[c][:, None]) / self.cum[c][:, None]
                avg = np.concatenate([new, chunk[-1:]])
                count = np.concatenate([c + 1, [1]])
            out.append(avg[0])
            self.avg[e], self.count[e] = avg[1:], count[1:]
        return np.array(out)


def rule_reference(
    chunks: np.ndarray,
    *,
    k: float = 0.01,
    weigh: str = "oldest",
    adaptive: bool = False,
    beta: float = 1.0,
    groups=((0, 1, 2), (3,)),
    reset: bool = False,
    cutoff: float = 0.5,
    reset_steps: int | None = None,
    reset_group: int = 0,
    min_samples: int = 5,
    warmup_k: float | None = None,
    action_scale=1.0,
    action_offset=None,
    ensemble: bool = True,
) -> dict[str, list]:
    """The rule of one stream's episode, written step by step with explicit candidate lists."""
    T, H, A = chunks.shape
    warmup_k = k if warmup_k is None else warmup_k
    reset_steps = min(H // 2 + 2, H) if reset_steps is None else reset_steps
    scale = np.broadcast_to(np.asarray(action_scale, dtype=float), (A,))
    window_start = 0
    replay_step, replay_chunk = None, None
    rec = {"action": [], "resets": [], "replayed": [], "n": [], "k": []}
    for t in range(T):
        cands = np.array([chunks[s][t - s] for s in range(max(window_start, t - H + 1), t + 1)])
        n = len(cands)
        rec["n"].append(n)
        if replay_step is not None and t - replay_step < reset_steps:
            rec["action"].append(replay_chunk[t - replay_step])
            rec["replayed"].append(t)
            rec["k"].append([warmup_k] * len(groups))
            continue
        replay_step = None
        ks = [warmup_k] * len(groups)
        if n > min_samples:
            std = (cands / scale).std(axis=0, ddof=1) if n > 1 else np.zeros(A)
            k_adaptive = [beta * max(std[list(g)]) for g in groups]
            if reset and k_adaptive[reset_group] > cutoff:
                window_start, replay_step, replay_chunk = t, t, chunks[t]
                rec["resets"].append(t)
                rec["replayed"].append(t)
                rec["action"].append(chunks[t][0])
                rec["k"].append([warmup_k] * len(groups))
                continue
            ks = k_adaptive if adaptive else [k] * len(groups)
        action = np.empty(A)
        for g, kg in zip(groups, ks, strict=True):
            w = ensemble_weights(n, kg, weigh)
            action[list(g)] = w @ cands[:, list(g)]
        rec["action"].append(action)
        rec["k"].append(ks)
    rec["action"] = np.array(rec["action"])
    return rec


def run_ensembler(ens: TemporalEnsembler, chunks: np.ndarray, resets: np.ndarray | None = None):
    """Feed (T, n_envs, H, A) chunks; ``resets[t, e]`` resets stream e before step t."""
    outs, diags = [], []
    for t in range(chunks.shape[0]):
        if resets is not None and resets[t].any():
            ens.reset(np.flatnonzero(resets[t]))
        outs.append(ens.update(chunks[t]))
        diags.append(ens.diagnostics)
    return np.array(outs), diags


def episodes_of(resets_e: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) step ranges of the episodes of one stream, given its reset flags."""
    starts = [0] + [t for t in range(1, len(resets_e)) if resets_e[t]]
    return list(zip(starts, starts[1:] + [len(resets_e)], strict=True))


def mind_change_stream(rng, T, H, switch_steps, jump=2.0, noise=1e-3, oscillate=False):
    """One stream whose predictions jump in x at ``switch_steps`` (built to trip resets)."""
    level = np.zeros(T)
    for s in switch_steps:
        level[s:] += jump
    if oscillate:  # after the first switch, every other chunk predicts the other mode
        s0 = switch_steps[0]
        level[s0:] = np.where(np.arange(s0, T) % 2 == 0, jump, -jump)
    chunks = noise * rng.standard_normal((T, H, 4))
    chunks[:, :, 0] += level[:, None]
    chunks[:, :, 3] += 0.04
    return chunks


# --------------------------------------------------------------------------- 1. equivalence


@pytest.mark.parametrize("weigh", ["oldest", "newest"])
@pytest.mark.parametrize("H", [1, 4, 25])
def test_fixed_mode_equals_act_buffer_and_online_average_with_resets(weigh, H):
    rng = np.random.default_rng(H)
    T, E, A = 90, 3, 4
    chunks = rng.normal(size=(T, E, H, A))
    resets = rng.random((T, E)) < 0.06
    resets[0] = False
    ens = TemporalEnsembler.from_mode("fixed", H, A, n_envs=E, weigh=weigh)
    out, _ = run_ensembler(ens, chunks, resets)

    for e in range(E):
        for start, stop in episodes_of(resets[:, e]):
            ref = act_buffer_reference(chunks[start:stop, e], k=0.01, weigh=weigh)
            np.testing.assert_allclose(out[start:stop, e], ref, atol=1e-6, rtol=0)
    if weigh == "oldest":  # the online average is defined for oldest-first weights
        online = OnlineAverage(E, H, k=0.01)
        for t in range(T):
            for e in np.flatnonzero(resets[t]):
                online.reset(e)
            np.testing.assert_allclose(out[t], online.update(chunks[t]), atol=1e-6, rtol=0)


def test_fixed_mode_ignores_predictions_older_than_the_chunk():
    rng = np.random.default_rng(1)
    chunks = rng.normal(size=(300, 1, 5, 2))
    out, diags = run_ensembler(TemporalEnsembler(5, 2), chunks)
    np.testing.assert_allclose(out[:, 0], act_buffer_reference(chunks[:, 0], 0.01), atol=1e-9)
    assert [d["n_candidates"][0] for d in diags[:7]] == [1, 2, 3, 4, 5, 5, 5]


# --------------------------------------------------------------------------- 2. published rule


def test_published_rule_step_by_step_single_reset():
    """H = 25, one change of mind at step 10: reset at 10, replay c_10[0..13], resume at 24."""
    rng = np.random.default_rng(0)
    T, H = 40, 25
    chunks = mind_change_stream(rng, T, H, switch_steps=[10])
    ens = TemporalEnsembler.from_mode("adaptive+reset", H, 4)
    out, diags = run_ensembler(ens, chunks[:, None])
    ref = rule_reference(chunks, **mode_params("adaptive+reset"))

    assert ref["resets"] == [10]
    assert [t for t, d in enumerate(diags) if d["reset_triggered"][0]] == [10]
    replayed = [t for t, d in enumerate(diags) if d["reset_active"][0]]
    assert replayed == list(range(10, 24)) == ref["replayed"]
    for o in range(14):  # chunk entries 0..13 of the trigger step, verbatim
        assert np.array_equal(out[10 + o, 0], chunks[10, o])
    assert diags[24]["n_candidates"][0] == 15  # ensembling resumes on c_10 .. c_24
    assert not np.allclose(out[24, 0], chunks[10, 14])
    assert diags[10]["n_candidates"][0] == 11  # the window that tripped: c_0 .. c_10
    assert diags[9]["k_adaptive"][0, 0] < 0.5 < diags[10]["k_adaptive"][0, 0]
    assert diags[-1]["reset_count"][0] == 1
    np.testing.assert_allclose(out[:, 0], ref["action"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(
        [d["k"][0] for d in diags if not d["reset_active"][0]],
        [kk for t, kk in enumerate(ref["k"]) if t not in ref["replayed"]],
        rtol=1e-9,
    )
    # published warm-up: k = 0.1 while there are 5 or fewer candidates
    assert [d["k"][0, 0] for d in diags[:5]] == pytest.approx([0.1] * 5)
    assert diags[5]["k"][0, 0] != pytest.approx(0.1)


def test_published_rule_repeated_resets_when_predictions_oscillate():
    rng = np.random.default_rng(3)
    T, H = 75, 25
    chunks = mind_change_stream(rng, T, H, switch_steps=[10], oscillate=True)
    ens = TemporalEnsembler.from_mode("adaptive+reset", H, 4)
    out, diags = run_ensembler(ens, chunks[:, None])
    ref = rule_reference(chunks, **mode_params("adaptive+reset"))
    assert ref["resets"] == [10, 24, 38, 52, 66]  # re-armed on the step ensembling resumes
    assert [t for t, d in enumerate(diags) if d["reset_triggered"][0]] == ref["resets"]
    np.testing.assert_allclose(out[:, 0], ref["action"], atol=1e-9, rtol=0)
    for t in ref["replayed"]:  # replayed entries are copied verbatim
        assert np.array_equal(out[t, 0], ref["action"][t])
    assert ens.episode_stats["resets"][0] == 5


def test_no_trigger_during_warm_up_and_window_counts_since_reset():
    rng = np.random.default_rng(4)
    chunks = mind_change_stream(rng, 30, 25, switch_steps=[3])  # n = 4 <= min_samples at 3
    ens = TemporalEnsembler.from_mode("adaptive+reset", 25, 4)
    _, diags = run_ensembler(ens, chunks[:, None])
    ref = rule_reference(chunks, **mode_params("adaptive+reset"))
    assert [t for t, d in enumerate(diags) if d["reset_triggered"][0]] == ref["resets"]
    assert 3 not in ref["resets"]


@pytest.mark.parametrize("H, expected", [(25, 14), (100, 52), (4, 4), (1, 1), (2, 2), (3, 3)])
def test_default_replay_length(H, expected):
    assert default_reset_steps(H) == expected
    assert TemporalEnsembler(H, 4, reset=True).reset_steps == expected


def test_only_reset_mode_uses_fixed_weights_and_adaptive_trigger():
    rng = np.random.default_rng(5)
    chunks = mind_change_stream(rng, 60, 25, switch_steps=[12, 40], noise=0.05)
    out, diags = run_ensembler(TemporalEnsembler.from_mode("reset", 25, 4), chunks[:, None])
    ref = rule_reference(chunks, **mode_params("reset"))
    assert ref["resets"] == [12, 41]  # at 40 the jump is still within the cutoff
    assert [t for t, d in enumerate(diags) if d["reset_triggered"][0]] == ref["resets"]
    np.testing.assert_allclose(out[:, 0], ref["action"], atol=1e-9, rtol=0)
    ensembled = [d["k"][0, 0] for d in diags if not d["reset_active"][0]]
    assert set(np.round(ensembled, 12)) == {0.01}


def test_normalization_scales_the_std():
    rng = np.random.default_rng(6)
    chunks = mind_change_stream(rng, 40, 25, switch_steps=[10])
    for scale, n_resets in ((1.0, 1), (10.0, 0)):
        ens = TemporalEnsembler.from_mode("adaptive+reset", 25, 4, action_scale=scale)
        run_ensembler(ens, chunks[:, None])
        assert ens.episode_stats["resets"][0] == n_resets
    ens = TemporalEnsembler.from_mode(
        "adaptive+reset", 25, 4, action_scale=[1.0, 1, 1, 1], action_offset=[5.0, 0, 0, 0]
    )
    _, diags = run_ensembler(ens, chunks[:, None])
    assert diags[-1]["reset_count"][0] == 1  # the offset does not change a std


# --------------------------------------------------------------------------- randomized


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    H=st.integers(1, 12),
    mode=st.sampled_from(["fixed", "adaptive", "reset", "adaptive+reset"]),
    weigh=st.sampled_from(["oldest", "newest"]),
    groups=st.sampled_from([((0, 1, 2), (3,)), ((0, 3), (1, 2)), ((2,), (0,), (1, 3))]),
    beta=st.sampled_from([0.25, 0.5, 1.0, 3.0]),
    min_samples=st.integers(0, 6),
)
def test_vectorized_rule_equals_reference(seed, H, mode, weigh, groups, beta, min_samples):
    rng = np.random.default_rng(seed)
    T = 45
    chunks = mind_change_stream(rng, T, H, sorted(rng.choice(T, 3, replace=False)), noise=0.2)
    params = mode_params(
        mode,
        weigh=weigh,
        groups=groups,
        beta=beta,
        min_samples=min_samples,
        reset_group=len(groups) - 1,
        action_scale=[0.5, 1.0, 2.0, 1.0],
    )
    out, diags = run_ensembler(TemporalEnsembler(H, 4, **params), chunks[:, None])
    ref = rule_reference(chunks, **params)
    np.testing.assert_allclose(out[:, 0], ref["action"], atol=1e-9, rtol=0)
    assert [t for t, d in enumerate(diags) if d["reset_triggered"][0]] == ref["resets"]
    assert [d["n_candidates"][0] for d in diags] == ref["n"]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), mode=st.sampled_from(list(ENSEMBLE_MODES)))
def test_streams_in_a_batch_are_independent(seed, mode):
    rng = np.random.default_rng(seed)
    T, E, H = 50, 3, 8
    chunks = np.stack(
        [mind_change_stream(rng, T, H, [int(rng.integers(T))], noise=0.3) for _ in range(E)], 1
    )
    resets = rng.random((T, E)) < 0.05
    batched, _ = run_ensembler(TemporalEnsembler.from_mode(mode, H, 4, n_envs=E), chunks, resets)
    for e in range(E):
        alone, _ = run_ensembler(
            TemporalEnsembler.from_mode(mode, H, 4), chunks[:, e : e + 1], resets[:, e : e + 1]
        )
        np.testing.assert_allclose(batched[:, e], alone[:, 0], atol=1e-12, rtol=0)


# --------------------------------------------------------------------------- properties


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 300),
    k=st.floats(0, 100, allow_nan=False),
    weigh=st.sampled_from(["oldest", "newest"]),
)
def test_weights_sum_to_one_and_favour_the_chosen_end(n, k, weigh):
    w = ensemble_weights(n, k, weigh)
    assert w.shape == (n,)
    assert abs(w.sum() - 1.0) < 1e-12
    assert (w >= 0).all()
    favoured = 0 if weigh == "oldest" else n - 1
    assert w[favoured] == w.max()


@settings(max_examples=25, deadline=None)
@given(
    value=st.lists(st.floats(-5, 5, allow_nan=False), min_size=4, max_size=4),
    mode=st.sampled_from(list(ENSEMBLE_MODES)),
    H=st.integers(1, 30),
    seed=st.integers(0, 1000),
)
def test_constant_stream_returns_the_constant(value, mode, H, seed):
    rng = np.random.default_rng(seed)
    T, E = 40, 2
    chunks = np.broadcast_to(np.array(value), (T, E, H, 4))
    resets = rng.random((T, E)) < 0.1
    out, _ = run_ensembler(TemporalEnsembler.from_mode(mode, H, 4, n_envs=E), chunks, resets)
    np.testing.assert_allclose(out, np.broadcast_to(value, out.shape), atol=1e-12, rtol=1e-12)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), H=st.integers(1, 20))
def test_k_zero_gives_the_plain_mean(seed, H):
    rng = np.random.default_rng(seed)
    chunks = rng.normal(size=(40, 1, H, 3))
    fixed, _ = run_ensembler(TemporalEnsembler(H, 3, k=0.0), chunks)
    adaptive, _ = run_ensembler(
        TemporalEnsembler(H, 3, adaptive=True, beta=0.0, warmup_k=0.0), chunks
    )
    mean = [
        np.mean([chunks[s, 0, t - s] for s in range(max(0, t - H + 1), t + 1)], axis=0)
        for t in range(40)
    ]
    np.testing.assert_allclose(fixed[:, 0], mean, atol=1e-12)
    np.testing.assert_allclose(adaptive[:, 0], mean, atol=1e-12)


def test_large_adaptive_k_is_finite_and_picks_one_end():
    rng = np.random.default_rng(7)
    chunks = 100.0 * rng.normal(size=(30, 1, 10, 4))
    for weigh, age in (("oldest", -1), ("newest", 0)):
        ens = TemporalEnsembler(10, 4, adaptive=True, beta=1e6, min_samples=0, weigh=weigh)
        out, _ = run_ensembler(ens, chunks)
        assert np.isfinite(out).all()
        t = 20  # candidates c_11..c_20 for step 20: the oldest is c_11[9], the newest c_20[0]
        s = 11 if age == -1 else 20
        np.testing.assert_allclose(out[t, 0], chunks[s, 0, t - s])


# --------------------------------------------------------------------------- plain chunking


def test_plain_chunking_executes_open_loop_and_asks_every_n_steps():
    rng = np.random.default_rng(8)
    H = 5
    chunks = rng.normal(size=(12, 2, H, 4))
    ens = TemporalEnsembler.from_mode("none", H, 4, n_envs=2, n_action_steps=3)
    asked = []
    for t in range(12):
        if t == 7:
            ens.reset([1])
        need = ens.needs_chunk()
        asked.append(need.copy())
        rows = np.where(need[:, None, None], chunks[t], np.nan)  # unused rows are ignored
        out = ens.update(rows)
        for e in range(2):
            start = max(s for s in range(t + 1) if asked[s][e])
            np.testing.assert_array_equal(out[e], chunks[start, e, t - start])
    assert [t for t in range(12) if asked[t][0]] == [0, 3, 6, 9]
    assert [t for t in range(12) if asked[t][1]] == [0, 3, 6, 7, 10]
    with pytest.raises(ValueError, match="need a new chunk"):
        ens.update(None)


# --------------------------------------------------------------------------- state, diagnostics


def test_reset_some_streams_and_episode_stats():
    rng = np.random.default_rng(9)
    ens = TemporalEnsembler.from_mode("adaptive+reset", 25, 4, n_envs=2)
    chunks = np.stack([mind_change_stream(rng, 30, 25, [10]), 0.01 * rng.normal(size=(30, 25, 4))])
    for t in range(30):
        ens.update(chunks[:, t])
    stats = ens.episode_stats
    assert stats["steps"].tolist() == [30, 30]
    assert stats["resets"].tolist() == [1, 0]
    assert stats["mean_k"].shape == (2, 2)
    ens.reset([0])
    stats = ens.episode_stats
    assert stats["steps"].tolist() == [0, 30] and stats["resets"].tolist() == [0, 0]
    assert np.isnan(stats["mean_k"][0]).all()
    ens.update(chunks[:, 0])
    assert ens.diagnostics["n_candidates"].tolist() == [1, 25]
    ens.reset(np.array([False, True]))
    ens.reset()
    assert ens.episode_stats["steps"].tolist() == [0, 0]


def test_memory_does_not_grow_with_episode_length():
    rng = np.random.default_rng(10)
    chunk = rng.normal(size=(2, 25, 4))
    peaks = []
    for steps in (50, 500):
        ens = TemporalEnsembler.from_mode("adaptive+reset", 25, 4, n_envs=2)
        tracemalloc.start()
        for _ in range(steps):
            ens.update(chunk)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.2 * peaks[0] + 4096


# --------------------------------------------------------------------------- validation


def test_chunk_validation_names_the_argument():
    ens = TemporalEnsembler(25, 4, n_envs=2)
    good = np.zeros((2, 25, 4))
    with pytest.raises(ValueError, match=r"chunks must have shape.*chunks\[None\]"):
        TemporalEnsembler(25, 4).update(np.zeros((25, 4)))
    with pytest.raises(ValueError, match="n_envs=2"):
        ens.update(np.zeros((3, 25, 4)))
    ens.update(good)
    with pytest.raises(ValueError, match="chunk_size=25.*cannot change mid-episode"):
        ens.update(np.zeros((2, 30, 4)))
    with pytest.raises(ValueError, match="action_dim=4"):
        ens.update(np.zeros((2, 25, 3)))
    for bad in (np.nan, np.inf, -np.inf):
        chunks = good.copy()
        chunks[1, 3, 2] = bad
        with pytest.raises(ValueError, match=r"NaN or inf for env\(s\) \[1\]"):
            ens.update(chunks)
    huge = np.full((2, 25, 4), 1e308)  # finite, but its sum overflows: must be accepted
    with np.errstate(over="ignore"):
        assert np.isfinite(TemporalEnsembler(25, 4, n_envs=2).update(huge)).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"k": -1.0}, "k must be"),
        ({"k": float("nan")}, "k must be"),
        ({"beta": -0.1}, "beta must be"),
        ({"warmup_k": float("inf")}, "warmup_k must be"),
        ({"weigh": "middle"}, "weigh must be"),
        ({"groups": ((0, 1), (1, 2, 3))}, "groups must partition"),
        ({"groups": ((0, 1, 2),)}, "groups must partition"),
        ({"reset_group": 2}, "reset_group"),
        ({"reset_steps": 26}, "reset_steps"),
        ({"reset_steps": 0}, "reset_steps"),
        ({"min_samples": -1}, "min_samples"),
        ({"n_action_steps": 3}, "n_action_steps only applies"),
        ({"ensemble": False, "n_action_steps": 30}, "n_action_steps must be <="),
        ({"action_scale": [1.0, 0.0, 1.0, 1.0]}, "action_scale must be > 0"),
        ({"action_scale": [1.0, 1.0]}, r"action_scale must be a scalar or have shape \(4,\)"),
        ({"action_offset": [np.nan] * 4}, "action_offset must be finite"),
    ],
)
def test_parameter_validation(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        TemporalEnsembler(25, 4, **kwargs)


def test_constructor_and_reset_validation():
    with pytest.raises(TypeError, match="unknown ensembler parameter"):
        TemporalEnsembler(25, 4, temperature=0.1)
    for bad in ({"chunk_size": 0}, {"action_dim": 0}, {"n_envs": 0}):
        args = {"chunk_size": 25, "action_dim": 4, "n_envs": 1, **bad}
        with pytest.raises(ValueError, match=next(iter(bad))):
            TemporalEnsembler(**args)
    ens = TemporalEnsembler(25, 4, n_envs=2)
    with pytest.raises(ValueError, match="env_indices"):
        ens.reset([2])
    with pytest.raises(ValueError, match="env_indices"):
        ens.reset(np.array([True]))
    with pytest.raises(ValueError, match="mode must be one of"):
        TemporalEnsembler.from_mode("average", 25, 4)
    assert TemporalEnsembler(5, 3).groups == ((0, 1, 2),)
    assert TemporalEnsembler(5, 4).groups == ((0, 1, 2), (3,))


# --------------------------------------------------------------------------- presets


def test_presets_and_paper_variants():
    assert list(ENSEMBLE_MODES) == ["none", "fixed", "adaptive", "reset", "adaptive+reset"]
    for name, (mode, params) in ENSEMBLE_VARIANTS.items():
        ens = TemporalEnsembler.from_mode(mode, 25, 4, **params)
        assert ens.config.ensemble == (mode != "none"), name
    assert set(PAPER_VARIANTS) == set(TABLE1_KEYS)
    assert len(PAPER_VARIANTS) == 8
    mode, params = PAPER_VARIANTS["reset_and_adaptive_k_beta_1"]
    best = TemporalEnsembler.from_mode(mode, 25, 4, **params)
    cfg = best.config
    assert (cfg.adaptive, cfg.reset, cfg.beta, cfg.cutoff, best.warmup_k, cfg.min_samples) == (
        True,
        True,
        1.0,
        0.5,
        0.1,
        5,
    )
    base = TemporalEnsembler(25, 4).config
    assert (base.k, base.weigh, base.adaptive, base.reset) == (0.01, "oldest", False, False)


def test_old_import_paths_give_the_same_objects():
    """Code written against the one-module layout (benchmark.py, user scripts) keeps working."""
    from oneact_gym.wrappers import temporal_ensemble

    from oneact_gym.execution import ensembler
    from oneact_gym.execution import presets as ensemble_modes

    for name in ensemble_modes.__all__:
        assert getattr(temporal_ensemble, name) is getattr(ensemble_modes, name), name
    for name in ensembler.__all__:
        assert getattr(temporal_ensemble, name) is getattr(ensembler, name), name
    assert set(temporal_ensemble.__all__) >= set(ensemble_modes.__all__) | set(ensembler.__all__)


def test_the_rule_modules_import_only_numpy_and_the_standard_library():
    """The rule stays numpy only (no gymnasium, no torch), so any policy code can use it."""
    import ast
    from pathlib import Path

    from oneact_gym.execution import ensembler
    from oneact_gym.execution import presets as ensemble_modes

    allowed = {"__future__", "math", "collections", "dataclasses", "typing", "numpy"}
    for module in (ensembler, ensemble_modes):
        tree = ast.parse(Path(module.__file__).read_text())
        imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        roots = {name.split(".")[0] for name in imported} - {"oneact_gym"}
        assert roots <= allowed, (module.__name__, roots - allowed)
        ours = {name for name in imported if name.startswith("oneact_gym")}
        assert ours <= {"oneact_gym.execution.presets", "oneact_gym.execution.registry"}, (
            module.__name__,
            ours,
        )
