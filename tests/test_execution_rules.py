"""The field's execution rules (chunk_m, cogact, async, bid) against straight reference code."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from act_helpers import TINY, _one_torch_thread  # noqa: F401
from oneact_gym.wrappers.bidirectional import (
    BidirectionalDecodingWrapper,
    ChunkSampler,
    bid_select,
)
from oneact_gym.wrappers.temporal_ensemble import TemporalEnsembleWrapper

from oneact_gym.execution.presets import EXECUTION_MODES
from oneact_gym.execution.rules import (
    AGGREGATE_FUNCTIONS,
    AsyncChunkQueue,
    CogACTEnsembler,
)


# ---------------------------------------------------------------------- references
def cogact_reference(chunks, alpha, scale, offset, horizon):
    """CogACT's rule for one stream, written the slow way: a deque of the last chunks."""
    hist: deque = deque(maxlen=horizon)
    out = []
    for c in chunks:
        hist.append(c)
        n = len(hist)
        cands = np.stack([hist[n - 1 - i][i] for i in range(n)])  # newest first
        u = (cands - offset) / scale
        ref = u[0]
        cos = [float(x @ ref) / (np.linalg.norm(x) * np.linalg.norm(ref) + 1e-7) for x in u]
        w = np.exp(alpha * np.array(cos))
        out.append((w[:, None] * cands).sum(0) / w.sum())
    return np.array(out)


def async_reference(chunks, H, threshold, delay, agg):
    """LeRobot's client queue for one stream: a dict step -> action, one chunk in flight."""
    w_old, w_new = AGGREGATE_FUNCTIONS[agg]
    queue: dict[int, np.ndarray] = {}
    pending = None
    last = None
    out, queried = [], []
    for t, chunk in enumerate(chunks):
        remaining = len([s for s in queue if s >= t])
        if pending is None and remaining / H <= threshold:
            queried.append(t)
            pending = (t, chunk, 0 if t == 0 else delay)
        if pending is not None and t >= pending[0] + pending[2]:
            t0, c, _ = pending
            new = {}
            for j in range(H):
                s = t0 + j
                if s < t:
                    continue
                new[s] = w_old * queue[s] + w_new * c[j] if s in queue else c[j]
            queue = new
            pending = None
        if t in queue:
            last = queue.pop(t)
        out.append(last)
    return np.array(out), queried


# ---------------------------------------------------------------------- cogact
@pytest.mark.parametrize("alpha,horizon", [(0.1, None), (5.0, 4), (0.0, 7)])
def test_cogact_matches_the_reference_on_random_streams(alpha, horizon):
    rng = np.random.default_rng(1)
    H, A, E, T = 8, 4, 3, 30
    scale, offset = rng.uniform(0.5, 2, A), rng.normal(size=A)
    chunks = rng.normal(size=(T, E, H, A))
    ens = CogACTEnsembler(H, A, E, alpha=alpha, horizon=horizon, action_scale=scale,
                          action_offset=offset)  # fmt: skip
    got = np.stack([ens.update(chunks[t]) for t in range(T)])
    for e in range(E):
        ref = cogact_reference(chunks[:, e], alpha, scale, offset, horizon or H)
        np.testing.assert_allclose(got[:, e], ref, rtol=1e-12, atol=1e-12)


def test_cogact_reset_starts_a_stream_over():
    rng = np.random.default_rng(2)
    H, A = 6, 4
    chunks = rng.normal(size=(20, 2, H, A))
    ens = CogACTEnsembler(H, A, 2)
    for t in range(10):
        ens.update(chunks[t])
    ens.reset([1])
    got = np.stack([ens.update(chunks[t]) for t in range(10, 20)])
    ref = cogact_reference(chunks[10:, 1], 0.1, np.ones(A), np.zeros(A), H)
    np.testing.assert_allclose(got[:, 1], ref, atol=1e-12)
    assert not np.allclose(got[:, 0], cogact_reference(chunks[10:, 0], 0.1, 1, 0, H))


def test_cogact_alpha_zero_is_the_plain_mean():
    ens = CogACTEnsembler(3, 1, 1, alpha=0.0)
    a = [ens.update(np.full((1, 3, 1), float(v)))[0, 0] for v in (1.0, 2.0, 3.0)]
    assert a == pytest.approx([1.0, 1.5, 2.0])


# ---------------------------------------------------------------------- async
@pytest.mark.parametrize("agg", sorted(AGGREGATE_FUNCTIONS))
@pytest.mark.parametrize("threshold,delay", [(0.5, 0), (0.5, 3), (0.8, 2), (0.2, 6), (1.0, 0)])
def test_async_matches_lerobot_queue_reference(agg, threshold, delay):
    rng = np.random.default_rng(3)
    H, A, E, T = 10, 4, 2, 60
    chunks = rng.normal(size=(T, E, H, A))
    q = AsyncChunkQueue(H, A, E, threshold=threshold, delay_steps=delay, aggregate=agg)
    got, asked = [], []
    for t in range(T):
        asked.append(q.needs_chunk().copy())
        got.append(q.update(chunks[t]))
    got = np.stack(got)
    for e in range(E):
        ref, queried = async_reference(chunks[:, e], H, threshold, delay, agg)
        np.testing.assert_allclose(got[:, e], ref, atol=1e-12)
        assert np.flatnonzero(np.array(asked)[:, e]).tolist() == queried


def test_async_defaults_are_lerobots_and_the_wrapper_queries_only_on_requests():
    assert EXECUTION_MODES["async"] == {
        "threshold": 0.5, "delay_steps": 0, "aggregate": "weighted_average"
    }  # fmt: skip
    assert AGGREGATE_FUNCTIONS["weighted_average"] == (0.3, 0.7)
    assert AGGREGATE_FUNCTIONS["conservative"] == (0.7, 0.3)
    calls = []

    def policy(obs):
        calls.append(1)
        return np.zeros((obs["state"].shape[0], 25, 4), np.float32)

    w = TemporalEnsembleWrapper(policy, mode="async")
    obs = {"state": np.zeros((2, 4), np.float32)}
    for t in range(52):
        w.predict(obs, episode_start=np.array([t == 0] * 2))
    # 25 actions, a request at <= 12 left: every 13 steps
    assert len(calls) == 4


def test_async_rejects_unknown_aggregate():
    with pytest.raises(ValueError, match="aggregate must be one of"):
        TemporalEnsembleWrapper(lambda o: None, mode="async", aggregate="median")


# ---------------------------------------------------------------------- chunk_m
@pytest.mark.parametrize("m", [1, 3, 5, 8])
def test_chunk_m_executes_the_first_m_actions_then_requeries(m):
    rng = np.random.default_rng(4)
    H, T = 8, 30
    stream = rng.normal(size=(T, 1, H, 4))
    t_now = [0]

    def policy(obs):
        return stream[t_now[0]]

    w = TemporalEnsembleWrapper(policy, mode="chunk_m", n_action_steps=m)
    obs = {"state": np.zeros((1, 4), np.float32)}
    for t in range(T):
        t_now[0] = t
        a, _ = w.predict(obs, episode_start=np.array([t == 0]))
        q = t - t % m
        np.testing.assert_allclose(a[0], stream[q, 0, t - q])
    assert w.n_policy_calls == -(-T // m)


def test_chunk_m_preset_is_plain_chunking_with_m_steps():
    assert EXECUTION_MODES["chunk_m"] == {"ensemble": False, "n_action_steps": 5}


# ---------------------------------------------------------------------- bid
def bid_reference(strong, weak, prior, rho, num_mode):
    """The rule of bidirectional.py with loops: backward filter, then forward contrast."""
    N = len(strong)

    def dist(x, y):
        return float(np.mean([np.linalg.norm(x[j] - y[j]) for j in range(len(x))]))

    if prior is not None:
        L = len(prior)
        w = np.array([rho**j for j in range(L)])
        w /= w.sum()
        b = [sum(w[j] * np.linalg.norm(s[j] - prior[j]) for j in range(L)) for s in strong]
        bw = [sum(w[j] * np.linalg.norm(s[j] - prior[j]) for j in range(L)) for s in weak]
        K = max(1, N // num_mode)
        ks = sorted(range(N), key=lambda i: (b[i], i))[:K]
        kw = sorted(range(N), key=lambda i: (bw[i], i))[:K]
    else:
        b, K, ks, kw = [0.0] * N, N, list(range(N)), list(range(N))
    best, best_score = None, np.inf
    for i in ks:
        dp = sorted(dist(strong[i], strong[k]) for k in ks if k != i)
        pos = float(np.mean(dp[: K // 2])) if K // 2 > 0 else 0.0
        dn = sorted(dist(strong[i], weak[k]) for k in kw)
        neg = float(np.mean(dn[: max(1, K // 2)]))
        score = b[i] + pos - neg
        if score < best_score - 1e-12:
            best, best_score = i, score
    return best


@pytest.mark.parametrize("seed", range(12))
def test_bid_select_matches_the_loop_reference(seed):
    rng = np.random.default_rng(seed)
    N = int(rng.integers(1, 13))
    H, A = 6, 4
    strong, weak = rng.normal(size=(N, H, A)), rng.normal(size=(N, H, A))
    prior = rng.normal(size=(H - 1, A)) if seed % 3 else None
    num_mode = int(rng.integers(1, 4))
    i, score = bid_select(strong, weak, prior, rho=0.9, num_mode=num_mode)
    assert i == bid_reference(strong, weak, prior, 0.9, num_mode)
    assert np.isfinite(score[i]) and score[i] == np.min(score)


def test_bid_prefers_the_coherent_sample_and_contrasts_the_weak_policy():
    H, A = 5, 1
    prior = np.zeros((H - 1, A))
    strong = np.stack([np.full((H, A), v) for v in (0.0, 0.05, 3.0)])
    weak = np.full((3, H, A), 3.0)
    i, _ = bid_select(strong, weak, prior, rho=1.0, num_mode=1)
    assert i in (0, 1)
    # without a prior, the sample far from the weak policy's wins
    weak2 = np.full((3, H, A), 0.0)
    i2, _ = bid_select(strong, weak2, None, num_mode=1)
    assert i2 == 2


class _Sampler:
    """A stub ChunkSampler: chunks are obs + noise drawn from the rng it is given."""

    def __init__(self, spread: float) -> None:
        self.spread = spread

    def sample_chunks(self, observation, n_samples, rng=None):
        rng = np.random.default_rng(rng)
        s = np.asarray(observation["state"], float)
        noise = rng.normal(0, self.spread, (s.shape[0], n_samples, 6, 4))
        return s[:, None, None, :] + noise


def test_bid_wrapper_is_seeded_and_follows_its_decisions():
    assert isinstance(_Sampler(1.0), ChunkSampler)
    obs = {"state": np.arange(8, dtype=np.float32).reshape(2, 4)}

    def run(seed):
        w = BidirectionalDecodingWrapper(_Sampler(0.1), _Sampler(1.0), seed=seed, n_samples=6)
        acts = [w.predict(obs, episode_start=np.array([t == 0] * 2))[0] for t in range(7)]
        return np.stack(acts), w

    a1, w1 = run(0)
    a2, _ = run(0)
    a3, _ = run(1)
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, a3)
    assert w1.n_decisions == 14 and w1.n_policy_calls == 14  # 2 samplers x 7 steps
    assert a1.shape == (7, 2, 4)
    single, _ = BidirectionalDecodingWrapper(_Sampler(0.1), _Sampler(1.0)).predict(
        {"state": np.zeros(4, np.float32)}
    )
    assert single.shape == (4,)


def test_bid_needs_sampling_policies():
    class NoSample:
        def predict_chunk(self, obs):
            return np.zeros((1, 4, 4))

    with pytest.raises(TypeError, match="sample_chunks"):
        BidirectionalDecodingWrapper(NoSample(), _Sampler(1.0))


# ---------------------------------------------------------------------- policy sampling
def test_act_policy_samples_chunks_from_the_prior_and_keeps_z0_predictions(tmp_path):
    import torch

    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    ds = write_synthetic_dataset(tmp_path / "ds", n_episodes=3, length=16)
    p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", **TINY)
    if p.stats is None:
        p.set_stats(p._training_data(ds, False).compute_stats())
    space = p.observation_space
    obs = {k: np.stack([space[k].sample() * 0 + 0.05] * 2) for k in space.spaces}
    s1 = p.sample_chunks(obs, 5, rng=0)
    s2 = p.sample_chunks(obs, 5, rng=0)
    assert s1.shape == (2, 5, TINY["chunk_size"], 4)
    np.testing.assert_array_equal(s1, s2)
    assert not np.allclose(s1[:, 0], s1[:, 1])  # different latents, different chunks
    # z = 0 is still what predict_chunk decodes, bit for bit
    inputs, _, _ = p.processor.observation_inputs(obs)
    with torch.inference_mode():
        z0 = torch.zeros(2, p.config.latent_dim)
        explicit = p.processor.action_chunk(p.model.eval()(**inputs, z=z0)[0])
    np.testing.assert_array_equal(p.predict_chunk(obs), explicit)
