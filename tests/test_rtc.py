"""``rtc`` (issue #28): ACT trained with the committed prefix as an input, and the rule that
passes the actions committed while the next chunk is computed (execution/rtc.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from oneact_gym.wrappers import TemporalEnsembleWrapper

from oneact_gym.execution.registry import get_mode, make_executor
from oneact_gym.execution.rtc import RTCQueue
from oneact_gym.execution.wallclock import wall_clock_executor
from oneact_gym.policies import ACTConfig, ActionChunkPolicy
from oneact_gym.policies.act import ACTModel, rtc_training_inputs
from oneact_gym.policies.synthetic import write_synthetic_dataset

H = 8
SMALL = dict(hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=H)


class TickChunks:
    """Entry j of the chunk made on tick t is ``[t + j, t, 100 * len, 0]`` (``len``: how many
    committed actions it was given); it records every prefix it was passed."""

    def __init__(self, chunk_size: int = H) -> None:
        self.chunk_size = chunk_size
        self.prefixes: list[tuple[np.ndarray, np.ndarray]] = []

    def predict_chunk(self, observation, prefix=None, prefix_len=None):
        t = np.asarray(observation["state"])[:, 0]
        n = len(t)
        lens = np.zeros(n) if prefix_len is None else np.asarray(prefix_len)
        if prefix is not None:
            self.prefixes.append((np.asarray(prefix).copy(), lens.copy()))
        out = np.zeros((n, self.chunk_size, 4))
        out[:, :, 0] = t[:, None] + np.arange(self.chunk_size)[None, :]
        out[:, :, 1] = t[:, None]
        out[:, :, 2] = 100 * lens[:, None]
        return out


def _obs(t: int, n: int = 1) -> dict:
    state = np.zeros((n, 4), dtype=np.float32)
    state[:, 0] = t
    return {"state": state}


def _drive(ex, n_ticks: int, n: int = 1) -> np.ndarray:
    """``(n_ticks, 4)`` actions of env 0 (all envs: ``(n_ticks, n, 4)`` for ``n > 1``)."""
    out = []
    for t in range(n_ticks):
        a, _ = ex.predict(_obs(t, n), episode_start=np.full(n, t == 0))
        out.append(np.asarray(a).reshape(n, 4))
    acts = np.stack(out)
    return acts[:, 0] if n == 1 else acts


def _policy_obs(policy: ActionChunkPolicy, n: int) -> dict:
    rng = np.random.default_rng(0)
    dims = policy.processor.dims
    return {k: rng.normal(size=(n, dims[k])).astype(np.float32) for k in ("state", "scene")}


# ---------------------------------------------------------------------- the rule
def test_rtc_without_delay_is_chunk_m_and_passes_no_prefix():
    a = _drive(make_executor("rtc", TickChunks()), 23, n=2)
    b = _drive(make_executor("chunk_m", TickChunks()), 23, n=2)
    np.testing.assert_array_equal(a, b)
    policy = TickChunks()
    _drive(make_executor("rtc", policy), 23)
    assert policy.prefixes == []  # d = 0: any chunk policy's plain call


@pytest.mark.parametrize("delay", [1, 3, 5])
def test_rtc_passes_the_committed_actions_and_continues_them(delay):
    policy = TickChunks(16)  # s + d <= H: no chunk runs out before the next arrives
    ex = make_executor("rtc", policy, delay_steps=delay)
    acts = _drive(ex, 40)
    # every action is the one meant for its tick (entry t - t_c of a chunk made at t_c)
    np.testing.assert_array_equal(acts[:, 0], np.arange(40))
    period = max(5, delay)
    # requests at 0 (no prefix), then every `period` ticks, each passing `delay` actions
    assert len(policy.prefixes) == (39 // period)
    for i, (prefix, lens) in enumerate(policy.prefixes):
        t = period * (i + 1)
        assert lens.tolist() == [delay] and prefix.shape == (1, delay, 4)
        # the committed actions are those the arm executes at t .. t + d - 1 ...
        np.testing.assert_array_equal(prefix[0, :, 0], t + np.arange(delay))
        np.testing.assert_array_equal(acts[t : t + delay, 0], prefix[0, :, 0])
        # ... and the chunk they went into is executed from t + d on
        if t + delay < 40:
            assert acts[t + delay, 1] == t and acts[t + delay, 2] == 100 * delay
    assert ex.last_diagnostics["new_chunk"].dtype == bool


def test_rtc_marks_the_tick_a_chunk_arrives_not_the_tick_it_is_asked_for():
    ex = make_executor("rtc", TickChunks(), delay_steps=2)
    new = []
    for t in range(12):
        ex.predict(_obs(t), episode_start=np.array([t == 0]))
        new.append(bool(ex.last_diagnostics["new_chunk"][0]))
    assert [t for t, x in enumerate(new) if x] == [0, 7]  # asked at 5, arrives at 7


def test_rtc_refuses_bad_parameters():
    with pytest.raises(TypeError, match="unknown rtc parameter"):
        RTCQueue(H, 4, 1, horizon=3)
    with pytest.raises(ValueError, match="delay_steps must be < chunk_size"):
        RTCQueue(H, 4, 1, delay_steps=H)
    with pytest.raises(ValueError, match="delay_steps"):
        RTCQueue(H, 4, 1, delay_steps=-1)


def test_rtc_on_the_wall_clock_runs_natively_with_the_clocks_delay():
    policy = TickChunks()
    ex = wall_clock_executor("rtc", policy, 3)
    acts = _drive(ex, 20)
    np.testing.assert_array_equal(acts[:, 0], np.arange(20))
    assert policy.prefixes and all(lens.tolist() == [3] for _, lens in policy.prefixes)
    assert dict(get_mode("rtc").policy_config) == {"rtc_max_prefix": 10, "rtc_prefix_dropout": 0.5}


# ---------------------------------------------------------------------- the policy
def test_rtc_max_prefix_is_validated():
    for bad in (-1, H, 2.0, True):
        with pytest.raises(ValueError, match="rtc_max_prefix"):
            ACTConfig(chunk_size=H, rtc_max_prefix=bad)


def test_the_prefix_input_leaves_plain_act_as_it_was():
    torch.manual_seed(0)
    plain = ACTModel(ACTConfig(**SMALL), state_dim=4, scene_dim=3)
    torch.manual_seed(0)
    rtc = ACTModel(ACTConfig(**SMALL, rtc_max_prefix=4), state_dim=4, scene_dim=3)
    assert plain.prefix_proj is None and rtc.prefix_proj is not None
    shared = plain.state_dict()
    for k, v in rtc.state_dict().items():
        if not k.startswith("prefix_proj"):
            torch.testing.assert_close(v, shared[k], rtol=0, atol=0)  # built last
    with pytest.raises(ValueError, match="trained without the committed-prefix input"):
        plain.eval()(
            torch.zeros(2, 4), torch.zeros(2, 3), prefix=torch.zeros(2, 1, 4),
            prefix_len=torch.ones(2),
        )  # fmt: skip


@pytest.fixture(scope="module")
def rtc_policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("rtc")
    data = write_synthetic_dataset(root / "data", n_episodes=4, length=16)
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu", rtc_max_prefix=4, **SMALL)
    policy.learn(data, 30, progress_bar=False, tensorboard_log=None)
    return policy.save(root / "policy"), data


def test_a_prefix_policy_trains_saves_and_reads_its_prefix(rtc_policy):
    folder, data = rtc_policy
    policy = ActionChunkPolicy.load(folder)
    assert policy.config.rtc_max_prefix == 4
    obs = _policy_obs(policy, 3)
    plain = policy.predict_chunk(obs)
    # a zero-length prefix is plain ACT; a real one changes the chunk
    prefix = np.tile(plain[:, :2], (1, 1, 1))
    same = policy.predict_chunk(obs, prefix=prefix, prefix_len=np.zeros(3, dtype=int))
    np.testing.assert_allclose(same, plain, atol=1e-6)
    other = policy.predict_chunk(obs, prefix=prefix + 0.05)
    assert np.abs(other - plain).max() > 1e-4
    with pytest.raises(ValueError, match="rtc_max_prefix=4"):
        policy.predict_chunk(obs, prefix=np.zeros((3, 5, 4)))
    with pytest.raises(ValueError, match="prefix must be"):
        policy.predict_chunk(obs, prefix=np.zeros((3, 2)))
    # the rule drives it inside the wrapper, with the prefix passed on late chunks
    wrapped = TemporalEnsembleWrapper(policy, mode="rtc", n_action_steps=5, delay_steps=2)
    wrapped.reset()
    for t in range(12):
        a, _ = wrapped.predict(obs, episode_start=np.full(3, t == 0))
        assert np.isfinite(a).all() and a.shape == (3, 4)


def test_a_policy_without_the_prefix_input_refuses_one_in_one_line(rtc_policy):
    _, data = rtc_policy
    plain = ActionChunkPolicy.from_dataset(data, preset="cpu", **SMALL)
    obs = _policy_obs(plain, 1)
    with pytest.raises(ValueError, match="rtc_max_prefix=0"):
        plain.predict_chunk(obs, prefix=np.zeros((1, 2, 4)))


def test_the_prefix_training_options_are_validated():
    for field, bad in (("rtc_prefix_dropout", -0.1), ("rtc_prefix_dropout", 1.5),
                       ("rtc_prefix_noise", -1.0), ("rtc_prefix_noise", float("nan")),
                       ("rtc_mask_prefix_loss", 1)):  # fmt: skip
        with pytest.raises(ValueError, match=field):
            ACTConfig(**SMALL, rtc_max_prefix=4, **{field: bad})
    with pytest.raises(ValueError, match="need rtc_max_prefix > 0"):
        ACTConfig(**SMALL, rtc_prefix_dropout=0.5)


def _training_inputs(rtc_policy, **options):
    """(prefix, prefix_len, loss padding, target) of one batch under ``options``."""
    _, data = rtc_policy
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu", rtc_max_prefix=4, **SMALL,
                                            **options)  # fmt: skip
    target = torch.randn(64, H, 4)
    pad = torch.zeros(64, H, dtype=torch.bool)
    pad[:, -1] = True
    torch.manual_seed(3)
    prefix, d, loss_pad = rtc_training_inputs(policy.config, target, pad)
    return prefix, d, loss_pad, target, pad


def test_prefix_dropout_noise_and_the_masked_loss_do_what_they_say(rtc_policy):
    prefix, d, loss_pad, target, pad = _training_inputs(rtc_policy)
    torch.testing.assert_close(prefix, target[:, :4], rtol=0, atol=0)  # the demo's actions
    assert set(d.tolist()) <= {0, 1, 2, 3, 4} and len(set(d.tolist())) > 1
    assert torch.equal(loss_pad, pad)  # every position in the loss
    # with no option set only d is drawn: the random stream of a plain rtc model is unchanged
    torch.manual_seed(3)
    torch.testing.assert_close(d, torch.randint(0, 5, (64,)), rtol=0, atol=0)

    _, d_all, _, _, _ = _training_inputs(rtc_policy, rtc_prefix_dropout=1.0)
    assert d_all.eq(0).all()
    _, d_half, _, _, _ = _training_inputs(rtc_policy, rtc_prefix_dropout=0.5)
    assert 0.45 < d_half.eq(0).float().mean() < 0.85  # 0.5 + 0.5 / 5 expected

    noisy, _, _, target, _ = _training_inputs(rtc_policy, rtc_prefix_noise=0.3)
    noise = noisy - target[:, :4]
    assert 0.2 < float(noise.std()) < 0.4 and abs(float(noise.mean())) < 0.05

    _, d, masked, _, pad = _training_inputs(rtc_policy, rtc_mask_prefix_loss=True)
    pos = torch.arange(H)[None, :]
    assert torch.equal(masked, pad | (pos < d[:, None]))
    assert masked.sum() > pad.sum()  # some committed positions left out


def test_a_masked_prefix_policy_trains(rtc_policy):
    _, data = rtc_policy
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu", rtc_max_prefix=4, **SMALL,
                                            rtc_prefix_dropout=0.5, rtc_prefix_noise=0.1,
                                            rtc_mask_prefix_loss=True)  # fmt: skip
    policy.learn(data, 10, progress_bar=False, tensorboard_log=None)
    assert policy.num_timesteps == 10 and np.isfinite(policy.train_result.best_val_l1)
