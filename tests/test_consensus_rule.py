"""The ``consensus`` execution rule (ours, issue #14) against a straight reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from oneact_gym.wrappers import TemporalEnsembleWrapper
from test_temporal_ensemble_wrapper import (
    ScriptedChunker,
    TinyReachEnv,
    run_vector_loop,
    same_step_vector_env,
)

from oneact_gym.execution import ConsensusEnsembler
from oneact_gym.execution.consensus import ConsensusConfig
from oneact_gym.execution.presets import EXECUTION_MODES
from oneact_gym.execution.rules import RULE_CLASSES


# ---------------------------------------------------------------------- the reference
def consensus_reference(chunks, starts, m, tol, horizon=None, align=0):
    """The rule for one stream, the slow way: a list of ``(s, o, chunk)``, emptied at each start.

    ``chunks[t]`` is the chunk the policy would return at global step ``t`` (read only when the
    stream queries); ``starts[t]`` marks the first step of an episode.
    """
    from oneact_gym.execution.consensus import ALIGN_SLACK

    H = chunks.shape[1]
    stored: list[tuple[int, int, np.ndarray]] = []
    out, n_used, queried, shifts = [], [], [], []
    t = 0  # the stream's step since its episode start
    for g, chunk in enumerate(chunks):
        if starts[g]:
            stored, t = [], 0
        if t % m == 0:
            o = 0
            if align and stored:
                s_p, o_p, c_p = stored[-1]
                r = c_p[t - s_p + o_p]
                dist = [np.linalg.norm(chunk[k] - r) for k in range(min(align, H - m - 1) + 1)]
                o = next(k for k, d in enumerate(dist) if d <= min(dist) + ALIGN_SLACK)
            stored.append((t, o, chunk))
            queried.append(g)
            shifts.append(o)
        newest_k = stored if horizon is None else stored[-horizon:]
        cands = [c[t - s + o] for s, o, c in newest_k if t - s + o <= H - 1]
        newest = cands[-1]
        used = [a for a in cands if np.linalg.norm(a[:3] - newest[:3]) <= tol]
        out.append(np.mean(used, axis=0))
        n_used.append(len(used))
        t += 1
    return np.array(out), n_used, queried, shifts


def random_streams(rng, T, E, H, A, jitter):
    """Chunks along a slow random trajectory with per-query jitter (metres) and rare jumps."""
    traj = np.cumsum(rng.normal(0, 0.01, (T + H, A)), axis=0)
    chunks = np.stack([traj[t : t + H] for t in range(T)])[:, None]  # (T, 1, H, A)
    chunks = chunks + rng.normal(0, jitter, (T, E, H, A))
    jumps = rng.random((T, E)) < 0.1
    chunks[jumps] += rng.normal(0, 0.2, (int(jumps.sum()), 1, A))
    return chunks


def run_rule(ens, chunks, starts):
    """Drive a rule over ``chunks (T, E, H, A)``, resetting stream ``e`` where ``starts[t, e]``."""
    got, n_used, asked = [], [], []
    for t in range(len(chunks)):
        if starts[t].any():
            ens.reset(np.flatnonzero(starts[t]))
        asked.append(ens.needs_chunk().copy())
        got.append(ens.update(chunks[t]))
        n_used.append(ens.diagnostics["n_candidates"])
    return np.stack(got), np.stack(n_used), np.stack(asked)


# ---------------------------------------------------------------------- (a) the reference
@pytest.mark.parametrize("m", [1, 3, 5])
@pytest.mark.parametrize("tol", [0.005, 0.03, 0.3])
@pytest.mark.parametrize("horizon", [None, 2])
def test_consensus_matches_the_reference_on_random_streams(m, tol, horizon):
    rng = np.random.default_rng(100 * m + int(1000 * tol) + (horizon or 0))
    H, A, E, T = 10, 4, 3, 70
    chunks = random_streams(rng, T, E, H, A, jitter=0.01)
    starts = rng.random((T, E)) < 0.06
    starts[0] = True
    ens = ConsensusEnsembler(H, A, E, n_action_steps=m, tol=tol, horizon=horizon)
    got, n_used, asked = run_rule(ens, chunks, starts)
    some_dropped = False
    for e in range(E):
        ref, ref_n, queried, _ = consensus_reference(chunks[:, e], starts[:, e], m, tol, horizon)
        np.testing.assert_allclose(got[:, e], ref, rtol=1e-12, atol=1e-12)
        assert n_used[:, e].tolist() == ref_n
        assert np.flatnonzero(asked[:, e]).tolist() == queried
        cover = [min(-(-H // m), horizon or H) for _ in ref_n]
        some_dropped |= any(n < c for n, c in zip(ref_n, cover, strict=True))
    if m < H and tol < 0.1:
        assert some_dropped  # the streams exercise the tolerance, not only the plain mean


@pytest.mark.parametrize("m", [1, 3, 5])
@pytest.mark.parametrize("align", [2, 6, 50])
@pytest.mark.parametrize("horizon", [None, 2])
def test_aligned_consensus_matches_the_reference_on_random_streams(m, align, horizon):
    rng = np.random.default_rng(10 * m + align + (horizon or 0))
    H, A, E, T = 12, 4, 3, 80
    chunks = random_streams(rng, T, E, H, A, jitter=0.005)
    starts = rng.random((T, E)) < 0.05
    starts[0] = True
    ens = ConsensusEnsembler(H, A, E, n_action_steps=m, tol=0.03, horizon=horizon, align=align)
    assert ens.align == min(align, H - m - 1)
    got, n_used, asked = run_rule(ens, chunks, starts)
    all_shifts = []
    for e in range(E):
        ref, ref_n, queried, shifts = consensus_reference(
            chunks[:, e], starts[:, e], m, 0.03, horizon, align=align
        )
        np.testing.assert_allclose(got[:, e], ref, rtol=1e-12, atol=1e-12)
        assert n_used[:, e].tolist() == ref_n
        assert np.flatnonzero(asked[:, e]).tolist() == queried
        all_shifts += shifts
    assert max(all_shifts) > 0  # the streams exercise the shift, not only o = 0


def _delayed_loop(m, d, align, steps=60, H=25, v=0.01):
    """A closed loop: the 'policy' plans at speed ``v`` [m/step] on from the action executed
    ``d + 1`` steps ago (what an observation ``d`` steps old shows); returns the actions."""
    ens = ConsensusEnsembler(H, 3, 1, n_action_steps=m, tol=0.1, align=align)
    executed: list[np.ndarray] = []
    for t in range(steps):
        chunks = None
        if ens.needs_chunk()[0]:
            seen = executed[t - d - 1] if t - d - 1 >= 0 else np.zeros(3)
            chunks = (seen + v * np.arange(1, H + 1)[:, None] * np.array([1.0, 0, 0]))[None]
        executed.append(ens.update(chunks)[0])
    return np.array(executed), ens


@pytest.mark.parametrize("d", [2, 5])
def test_align_makes_up_an_observation_delay_and_changes_nothing_without_one(d):
    # no delay: the shift stays 0 and the rule is the unaligned one, action for action
    a0, _ = _delayed_loop(5, 0, align=0)
    a1, ens = _delayed_loop(5, 0, align=10)
    np.testing.assert_allclose(a1, a0, atol=1e-12)
    assert ens._off.max() == 0 and ens.diagnostics["start_shift"].tolist() == [0]
    # a delay of d steps: without align each new chunk restarts from the stale view and the arm
    # falls behind the plan's speed; with align the shift finds d and the arm keeps its speed
    slow, _ = _delayed_loop(5, d, align=0)
    fast, ens = _delayed_loop(5, d, align=10)
    speed_slow = np.diff(slow[20:, 0]).mean()
    np.testing.assert_allclose(np.diff(fast[20:, 0]), 0.01, atol=1e-9)
    assert speed_slow < 0.01 * 0.9
    assert set(ens._off.ravel().tolist()) == {d}
    assert ens.diagnostics["start_shift"].tolist() == [d]


def test_consensus_matches_the_reference_with_chunk_size_not_a_multiple_of_m():
    rng = np.random.default_rng(7)
    H, A, E, T, m = 7, 5, 2, 40, 3  # 3 chunks cover offset 0, 2 cover offsets 1 and 2
    chunks = random_streams(rng, T, E, H, A, jitter=0.02)
    starts = np.zeros((T, E), dtype=bool)
    starts[[0, 11, 23]] = True
    ens = ConsensusEnsembler(H, A, E, n_action_steps=m, tol=0.04)
    got, _, _ = run_rule(ens, chunks, starts)
    for e in range(E):
        ref, *_ = consensus_reference(chunks[:, e], starts[:, e], m, 0.04)
        np.testing.assert_allclose(got[:, e], ref, atol=1e-12)
    assert ens.horizon == 3


# ---------------------------------------------------------------------- (b) the limits
@pytest.mark.parametrize("m", [1, 3, 5])
def test_huge_tol_is_the_uniform_mean_of_all_covering_chunks(m):
    rng = np.random.default_rng(m)
    H, A, E, T = 8, 4, 2, 30
    chunks = rng.normal(size=(T, E, H, A))  # metres apart: only a huge tol keeps them all
    starts = np.zeros((T, E), dtype=bool)
    starts[0] = True
    for tol in (1e9, math.inf):
        got, n_used, _ = run_rule(ConsensusEnsembler(H, A, E, n_action_steps=m, tol=tol),
                                  chunks, starts)  # fmt: skip
        for t in range(T):
            cover = [s for s in range(0, t + 1, m) if t - s < H]
            mean = np.mean([chunks[s, :, t - s] for s in cover], axis=0)
            np.testing.assert_allclose(got[t], mean, atol=1e-12)
            assert (n_used[t] == len(cover)).all()


@pytest.mark.parametrize("m", [1, 3, 5])
def test_tiny_tol_is_chunk_m(m):
    """Same policy, same env: consensus with tol ~ 0 executes exactly what chunk_m does."""
    H, T = 8, 40

    def run(mode, **params):
        venv = same_step_vector_env([lambda: TinyReachEnv((9, 13))] * 2)
        w = TemporalEnsembleWrapper(ScriptedChunker(H, noise=0.05, seed=3), mode=mode, **params)
        actions, _ = run_vector_loop(venv, w, T)
        return actions, w.n_policy_calls

    a_chunk, calls_chunk = run("chunk_m", n_action_steps=m)
    a_cons, calls_cons = run("consensus", n_action_steps=m, tol=1e-12, align=0)
    np.testing.assert_array_equal(a_cons, a_chunk)
    assert calls_cons == calls_chunk


# ---------------------------------------------------------------------- the wrapper
def test_wrapper_runs_consensus_with_its_preset_and_queries_like_chunk_m():
    assert EXECUTION_MODES["consensus"] == {"n_action_steps": 5, "tol": 0.1, "align": 10}
    assert RULE_CLASSES["consensus"] is ConsensusEnsembler
    H = 10

    def run(**params):
        env = TinyReachEnv(lengths=(100,))
        obs, _ = env.reset(seed=5)
        policy = ScriptedChunker(H, noise=0.004, seed=1)
        w = TemporalEnsembleWrapper(policy, mode="consensus",
                                    observation_space=env.observation_space, **params)  # fmt: skip
        used = []
        for t in range(23):
            action, _ = w.predict(obs, episode_start=np.array([t == 0]))
            assert action.shape == (4,) and action.dtype == np.float32
            d = w.last_diagnostics
            assert 1 <= d["n_candidates"][0] <= d["n_covering"][0] <= -(-H // 5)
            used.append(int(d["n_candidates"][0]))
            obs, *_ = env.step(action)
        assert policy.calls == w.n_policy_calls == 5  # steps 0, 5, 10, 15, 20
        assert w.episode_stats["queries"].tolist() == [5]
        return w, used

    w, _ = run()
    cfg = w.ensembler.config
    assert (cfg.n_action_steps, cfg.tol, w.ensembler.horizon) == (5, 0.1, 2)
    assert isinstance(w.ensembler, ConsensusEnsembler) and "consensus" in repr(w)
    # the scripted chunker re-plans from where the arm is (cm away from the old plan): with a
    # 20 cm tolerance the older chunk agrees and both are averaged on steps 5-9, 10-14, ...
    # (without the start shift, which shortens what an older chunk still covers)
    _, used = run(tol=0.2, align=0)
    assert used == [1] * 5 + [2] * 18


def test_consensus_averages_out_jitter_but_follows_a_jump():
    H, A = 10, 4
    ens = ConsensusEnsembler(H, A, 1, n_action_steps=5, tol=0.01)
    base = np.zeros((1, H, A))
    a0 = [ens.update(base + 0.002) for _ in range(5)]  # steps 0-4: one chunk
    a1 = ens.update(base - 0.002)  # step 5: 6.9 mm from it (within 1 cm) -> the mean of both
    np.testing.assert_allclose(a0[-1], 0.002)
    np.testing.assert_allclose(a1, 0.0, atol=1e-15)
    assert ens.diagnostics["n_candidates"].tolist() == [2]
    for _ in range(4):
        ens.update(None)
    jumped = base.copy()
    jumped[..., 0] = 0.05  # step 10: x moved 5 cm (a displaced object) -> the newest plan only
    np.testing.assert_allclose(ens.update(jumped), jumped[:, 0])
    assert ens.diagnostics["n_candidates"].tolist() == [1]
    assert ens.diagnostics["n_covering"].tolist() == [2]


def test_the_gripper_dim_is_averaged_but_not_compared():
    ens = ConsensusEnsembler(4, 4, 1, n_action_steps=2, tol=0.01)
    ens.update(np.zeros((1, 4, 4)))
    ens.update(None)
    c = np.zeros((1, 4, 4))
    c[..., 3] = 1.0  # width differs by 1 m, position agrees: still used
    np.testing.assert_allclose(ens.update(c), [[0.0, 0.0, 0.0, 0.5]])


# ---------------------------------------------------------------------- (c) bad parameters
@pytest.mark.parametrize(
    "params,error,match",
    [
        ({"n_action_steps": 0}, ValueError, "n_action_steps must be an int >= 1"),
        ({"n_action_steps": 2.5}, ValueError, "n_action_steps must be an int >= 1"),
        ({"n_action_steps": True}, ValueError, "n_action_steps must be an int >= 1"),
        ({"tol": 0.0}, ValueError, "tol must be > 0"),
        ({"tol": -0.01}, ValueError, "tol must be > 0"),
        ({"tol": math.nan}, ValueError, "tol must be > 0"),
        ({"tol": "1cm"}, TypeError, "tol must be a number"),
        ({"tol": True}, TypeError, "tol must be a number"),
        ({"horizon": 0}, ValueError, "horizon must be an int >= 1"),
        ({"horizon": 1.0}, ValueError, "horizon must be an int >= 1"),
        ({"align": -1}, ValueError, "align must be an int >= 0"),
        ({"align": 2.0}, ValueError, "align must be an int >= 0"),
    ],
)
def test_bad_parameters_raise_with_the_message(params, error, match):
    with pytest.raises(error, match=match):
        ConsensusConfig(**params)
    with pytest.raises(error, match=match):
        TemporalEnsembleWrapper(ScriptedChunker(), mode="consensus", **params)


def test_bad_shapes_and_unknown_parameters_raise():
    with pytest.raises(TypeError, match="unknown consensus parameter"):
        TemporalEnsembleWrapper(ScriptedChunker(), mode="consensus", alpha=0.1)
    with pytest.raises(TypeError, match="unknown consensus parameter"):
        ConsensusEnsembler(8, 4, 1, k=0.01)
    with pytest.raises(ValueError, match="n_action_steps must be <= chunk_size=8"):
        ConsensusEnsembler(8, 4, 1, n_action_steps=9)
    with pytest.raises(ValueError, match="action_dim must be >= 3"):
        ConsensusEnsembler(8, 2, 1)
    ens = ConsensusEnsembler(8, 4, 2)
    with pytest.raises(ValueError, match="chunks is None"):
        ens.update(None)
    with pytest.raises(ValueError, match="chunks must have shape"):
        ens.update(np.zeros((2, 7, 4)))
    assert ConsensusEnsembler(8, 4, 1, horizon=50).horizon == 2  # = ceil(8 / 5): all covering
    # the wrapper passes a policy's action_stats on; consensus accepts and ignores them
    ConsensusEnsembler(8, 4, 1, action_scale=np.ones(4), action_offset=np.zeros(4))


# ---------------------------------------------------------------------- (d) query counts
@pytest.mark.parametrize("m", [1, 3, 5])
def test_queries_are_ceil_steps_over_m_per_episode(m):
    rng = np.random.default_rng(m)
    H, A, E, T = 8, 4, 3, 60
    ens = ConsensusEnsembler(H, A, E, n_action_steps=m)
    chunks = rng.normal(size=(T, E, H, A))
    for t in range(T):
        ends = rng.random(E) < 0.1
        if ends.any():
            ens.reset(np.flatnonzero(ends))
        ens.update(chunks[t])
        stats = ens.episode_stats
        assert (stats["queries"] == -(-stats["steps"] // m)).all()


@pytest.mark.parametrize("m", [1, 3, 5])
def test_wrapper_queries_ceil_steps_over_m_in_every_episode_of_a_vector_env(m):
    venv = same_step_vector_env([lambda: TinyReachEnv((9, 13))] * 3)
    w = TemporalEnsembleWrapper(ScriptedChunker(8, noise=0.003), mode="consensus",
                                n_action_steps=m)  # fmt: skip
    obs, _ = venv.reset(seed=0)
    starts = np.ones(3, dtype=bool)
    ended = 0
    for _ in range(50):
        if w.ensembler is not None and starts.any():
            stats = w.episode_stats
            for i in np.flatnonzero(starts):
                assert stats["queries"][i] == -(-int(stats["steps"][i]) // m)
                ended += 1
        action, _ = w.predict(obs, episode_start=starts)
        obs, _, terminated, truncated, _ = venv.step(action)
        starts = terminated | truncated
    assert ended >= 6
    assert {ep["steps"] for ep in w.finished_episodes} <= {9, 13}
