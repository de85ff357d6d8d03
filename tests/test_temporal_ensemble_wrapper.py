"""Tests of TemporalEnsembleWrapper: the SB3 ``predict`` contract around any chunking policy."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from oneact_gym.wrappers import TemporalEnsembleWrapper

from oneact_gym.envs.spaces import observation_space
from oneact_gym.execution import TemporalEnsembler

H = 8

# The scripted chunkers here have no action_stats: the warning about it has its own test below.
pytestmark = pytest.mark.filterwarnings("ignore:TemporalEnsembleWrapper\\(mode=:UserWarning")


class TinyReachEnv(gym.Env):
    """A Dict-observation env shaped like OneAct's: the state moves toward the commanded target.

    Observation ``{"state": (4,) xyz + width, "scene": (6,) goal xyz + padding}``; action (4,)
    absolute target; episodes are truncated after ``length`` steps (drawn per episode from
    ``lengths``), so envs of a vector end episodes at different times.
    """

    def __init__(self, lengths: tuple[int, ...] = (9, 13)) -> None:
        self.observation_space = gym.spaces.Dict(
            {
                "state": gym.spaces.Box(-10, 10, (4,), np.float32),
                "scene": gym.spaces.Box(-10, 10, (6,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-10, 10, (4,), np.float32)
        self.lengths = lengths
        self.episode_lengths: list[int] = []

    def _obs(self) -> dict[str, np.ndarray]:
        return {"state": self.state.astype(np.float32), "scene": self.scene.astype(np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.2, 0.2, 4)
        self.scene = np.r_[self.np_random.uniform(-0.3, 0.3, 3), np.zeros(3)]
        self.length = int(self.np_random.choice(self.lengths))
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.state = self.state + 0.5 * (np.asarray(action, dtype=float) - self.state)
        self.t += 1
        truncated = self.t >= self.length
        if truncated:
            self.episode_lengths.append(self.t)
        reward = -float(np.linalg.norm(self.state[:3] - self.scene[:3]))
        return self._obs(), reward, False, truncated, {}


class ScriptedChunker:
    """A chunking policy: H targets on the line from the current state to the goal, plus noise."""

    def __init__(self, chunk_size: int = H, noise: float = 0.0, seed: int = 0) -> None:
        self.chunk_size = chunk_size
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.calls = 0

    def predict_chunk(self, observation):
        state = np.asarray(observation["state"], dtype=np.float64)
        goal = np.asarray(observation["scene"], dtype=np.float64)[..., :3]
        single = state.ndim == 1
        state, goal = np.atleast_2d(state), np.atleast_2d(goal)
        frac = np.arange(1, self.chunk_size + 1)[None, :, None] / self.chunk_size
        pos = state[:, None, :3] + frac * (goal - state[:, :3])[:, None, :]
        width = np.broadcast_to(state[:, None, 3:], pos.shape[:2] + (1,))
        chunk = np.concatenate([pos, width], axis=2)
        chunk = chunk + self.noise * self.rng.standard_normal(chunk.shape)
        self.calls += 1
        return chunk[0].astype(np.float32) if single else chunk.astype(np.float32)


class RecordingPolicy(ScriptedChunker):
    """Scripted chunker that keeps every chunk it returned (to replay them elsewhere)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.chunks: list[np.ndarray] = []

    def predict_chunk(self, observation):
        chunk = super().predict_chunk(observation)
        self.chunks.append(np.array(chunk, dtype=np.float64))
        return chunk


def run_vector_loop(venv, wrapper, steps):
    """A hand-written SB3-style loop: episode_start marks the first observation of an episode."""
    obs, _ = venv.reset(seed=0)
    starts = np.ones(venv.num_envs, dtype=bool)
    actions, start_log = [], []
    for _ in range(steps):
        action, _ = wrapper.predict(obs, episode_start=starts)
        actions.append(action)
        start_log.append(starts.copy())
        obs, _, terminated, truncated, _ = venv.step(action)
        starts = terminated | truncated
    return np.array(actions), np.array(start_log)


def same_step_vector_env(fns):
    """A vector env whose done step returns the new episode's first observation."""
    if not hasattr(gym.vector, "AutoresetMode"):  # gymnasium 0.29: same-step autoreset only
        return gym.vector.SyncVectorEnv(fns)
    mode = gym.vector.AutoresetMode.SAME_STEP
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


# --------------------------------------------------------------------------- the contract


def test_single_and_batched_dict_observations():
    env = TinyReachEnv()
    obs, _ = env.reset(seed=1)
    single = TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive+reset")
    action, state = single.predict(obs)
    assert action.shape == (4,) and state is None and action.dtype == np.float32
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    batched = TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive+reset")
    actions, _ = batched.predict(batch, episode_start=np.array([True, True]))
    assert actions.shape == (2, 4)
    np.testing.assert_allclose(actions[0], action)
    # with an observation space the wrapper adds the batch axis itself
    policy = ScriptedChunker()
    spaced = TemporalEnsembleWrapper(policy, observation_space=env.observation_space)
    assert spaced.predict(obs)[0].shape == (4,)
    assert spaced.ensembler.n_envs == 1


def test_callable_and_torch_policies():
    torch = pytest.importorskip("torch")
    chunker = ScriptedChunker()
    obs, _ = TinyReachEnv().reset(seed=2)
    batch = {key: value[None] for key, value in obs.items()}
    from_callable = TemporalEnsembleWrapper(chunker.predict_chunk, mode="fixed")
    from_torch = TemporalEnsembleWrapper(
        lambda o: torch.as_tensor(chunker.predict_chunk(o)), mode="fixed"
    )
    a1, _ = from_callable.predict(batch)
    a2, _ = from_torch.predict(batch)
    np.testing.assert_allclose(a1, a2)
    with pytest.raises(TypeError, match="predict_chunk"):
        TemporalEnsembleWrapper(object())


def test_construction_errors_are_raised_early():
    with pytest.raises(ValueError, match="unknown execution mode"):
        TemporalEnsembleWrapper(ScriptedChunker(), mode="mean")
    with pytest.raises(TypeError, match="unknown ensembler parameter"):
        TemporalEnsembleWrapper(ScriptedChunker(), mode="fixed", kk=1)
    with pytest.raises(ValueError, match="beta must be"):
        TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive", beta=-1)


def test_params_override_the_preset():
    wrapper = TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive+reset", beta=0.25)
    obs, _ = TinyReachEnv().reset(seed=3)
    wrapper.predict(obs)
    cfg = wrapper.ensembler.config
    assert (cfg.beta, cfg.adaptive, cfg.reset, cfg.cutoff) == (0.25, True, True, 0.5)


def test_policy_action_stats_become_the_normalization():
    policy = ScriptedChunker()
    policy.action_stats = {
        "mean": np.array([0.1, 0.2, 0.3, 0.04]),
        "std": np.array([0.2, 0.0, 20, 1]),
    }
    obs, _ = TinyReachEnv().reset(seed=4)
    wrapper = TemporalEnsembleWrapper(policy, mode="adaptive+reset")
    wrapper.predict(obs)
    np.testing.assert_allclose(wrapper.ensembler.action_scale, [0.2, 0.01, 10.0, 1.0])
    np.testing.assert_allclose(wrapper.ensembler.action_offset, [0.1, 0.2, 0.3, 0.04])
    assert wrapper.action_stats_source == "policy.action_stats"
    explicit = TemporalEnsembleWrapper(policy, mode="adaptive+reset", action_scale=2.0)
    explicit.predict(obs)
    np.testing.assert_allclose(explicit.ensembler.action_scale, [2.0] * 4)
    assert explicit.action_stats_source == "params"


def test_plain_chunking_does_not_query_between_chunks():
    env = TinyReachEnv(lengths=(100,))
    obs, _ = env.reset(seed=5)
    policy = ScriptedChunker()
    wrapper = TemporalEnsembleWrapper(policy, mode="none")
    first = policy.predict_chunk(obs)
    policy.calls = 0
    for t in range(2 * H + 3):
        action, _ = wrapper.predict(obs)
        if t < H:
            np.testing.assert_allclose(action, first[t])  # open loop: the first chunk, in order
        obs, *_ = env.step(action)
    assert policy.calls == wrapper.n_policy_calls == 3  # steps 0, H, 2H
    quick = TemporalEnsembleWrapper(ScriptedChunker(), mode="none", n_action_steps=2)
    for _ in range(5):
        quick.predict(obs)
    assert quick.n_policy_calls == 3


# --------------------------------------------------------------------------- vectorized envs


@pytest.mark.parametrize("mode", ["fixed", "adaptive", "reset", "adaptive+reset"])
def test_sync_vector_env_with_different_episode_lengths(mode):
    """Equivalent of SB3's evaluate_policy loop without SB3: gymnasium's SyncVectorEnv."""
    venv = same_step_vector_env([lambda: TinyReachEnv((7, 11)), lambda: TinyReachEnv((5, 9))])
    policy = RecordingPolicy(noise=0.05, seed=1)
    wrapper = TemporalEnsembleWrapper(policy, mode=mode)
    actions, starts = run_vector_loop(venv, wrapper, steps=40)
    lengths = [env.episode_lengths for env in venv.envs]
    assert lengths[0][:2] != lengths[1][:2]  # the two envs end episodes at different times
    assert len(policy.chunks) == 40

    # The recorded chunks, replayed per env through an independent one-stream ensembler reset
    # at each of that env's episode starts, give the same actions.
    for e in range(2):
        alone = TemporalEnsembler.from_mode(mode, H, 4)
        for t in range(len(actions)):
            if starts[t, e]:
                alone.reset()
            expected = alone.update(policy.chunks[t][e : e + 1])[0]
            np.testing.assert_allclose(actions[t, e], expected, atol=1e-6)
    finished = wrapper.finished_episodes
    for e in range(2):
        steps = [ep["steps"] for ep in finished if ep["env"] == e]
        assert steps == lengths[e][: len(steps)] and len(steps) >= 2
    assert all(
        {"env", "steps", "resets", "mean_k_position", "mean_k"} <= set(ep) for ep in finished
    )


def test_plain_chunking_in_a_vector_env_replays_each_envs_own_chunk():
    venv = same_step_vector_env([lambda: TinyReachEnv((7,)), lambda: TinyReachEnv((5,))])
    policy = RecordingPolicy()
    wrapper = TemporalEnsembleWrapper(policy, mode="none", n_action_steps=3)
    actions, starts = run_vector_loop(venv, wrapper, steps=20)
    # Rebuild which chunk each env executes: a new one at each episode start and every 3 steps.
    calls = 0
    current = [None, None]
    offset = [0, 0]
    for t in range(20):
        need = [starts[t, e] or offset[e] >= 3 for e in range(2)]
        if any(need):
            chunk = policy.chunks[calls]
            calls += 1
            for e in range(2):
                if need[e]:
                    current[e], offset[e] = chunk[e], 0
        for e in range(2):
            np.testing.assert_allclose(actions[t, e], current[e][offset[e]], atol=1e-6)
            offset[e] += 1
    assert calls == len(policy.chunks) == wrapper.n_policy_calls < 20


def test_episode_start_resets_only_flagged_streams_and_records_them():
    rng = np.random.default_rng(6)
    chunks = rng.normal(size=(30, 2, H, 4)).astype(np.float32)
    step = iter(range(30))
    wrapper = TemporalEnsembleWrapper(lambda obs: chunks[next(step)], mode="adaptive+reset")
    for t in range(30):
        wrapper.predict(np.zeros((2, 3)), episode_start=np.array([t == 0, t in (0, 12, 20)]))
    assert [(ep["env"], ep["steps"]) for ep in wrapper.finished_episodes] == [(1, 12), (1, 8)]
    assert wrapper.episode_stats["steps"].tolist() == [30, 10]
    assert wrapper.reset_counts.shape == (2,)
    assert set(wrapper.last_diagnostics) >= {"k", "n_candidates", "reset_triggered"}
    wrapper.reset()
    assert [ep["steps"] for ep in wrapper.finished_episodes][-2:] == [30, 10]
    with pytest.raises(ValueError, match="episode_start has 3 entries"):
        wrapper.predict(np.zeros((3, 3)), episode_start=np.array([True, False, False]))


def _oneact_env_fns(lengths):
    try:
        import oneact_gym  # noqa: F401  (registers the ids)

        gym.make("OneAct/Push-v0").close()
    except Exception as err:  # the envs are built by another engineer; skip until they exist
        pytest.skip(f"OneAct/Push-v0 not available: {err}")
    return [
        (lambda n=n: gym.make("OneAct/Push-v0", max_episode_steps=n, disable_env_checker=True))
        for n in lengths
    ]


class ReachObjectChunker:
    """Scripted chunker for OneAct envs: move the hand toward the object ("scene"[:3])."""

    def predict_chunk(self, observation):
        state = np.asarray(observation["state"], dtype=np.float64)
        target = np.asarray(observation["scene"], dtype=np.float64)[:, :3] + [0, 0, 0.05]
        frac = np.arange(1, H + 1)[None, :, None] / H
        pos = state[:, None, :3] + frac * (target - state[:, :3])[:, None, :]
        width = np.full(pos.shape[:2] + (1,), 0.08)
        return np.concatenate([pos, width], axis=2).astype(np.float32)


def test_oneact_envs_in_a_sync_vector_env():
    venv = same_step_vector_env(_oneact_env_fns((6, 9)))
    wrapper = TemporalEnsembleWrapper(ReachObjectChunker(), mode="adaptive+reset")
    actions, starts = run_vector_loop(venv, wrapper, steps=20)
    assert actions.shape == (20, 2, 4) and np.isfinite(actions).all()
    assert starts[6, 0] and starts[9, 1] and not starts[6, 1]
    assert [ep["steps"] for ep in wrapper.finished_episodes if ep["env"] == 0][:3] == [6, 6, 6]
    assert [ep["steps"] for ep in wrapper.finished_episodes if ep["env"] == 1][:2] == [9, 9]
    venv.close()


# --------------------------------------------------------------------------- stable-baselines3


def test_sb3_evaluate_policy_with_dummy_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    try:
        fns, policy = _oneact_env_fns((6, 9, 14)), ReachObjectChunker()
    except pytest.skip.Exception:
        fns = [lambda n=n: TinyReachEnv((n,)) for n in (6, 9, 14)]
        policy = ScriptedChunker()
    venv = DummyVecEnv([lambda f=f: Monitor(f()) for f in fns])
    wrapper = TemporalEnsembleWrapper(policy, mode="adaptive+reset")
    _, lengths = evaluate_policy(
        wrapper, venv, n_eval_episodes=6, deterministic=True, return_episode_rewards=True
    )
    assert sorted(lengths) == [6, 6, 9, 9, 14, 14]
    # evaluate_policy stops updating episode_start of an env once it has its share of episodes
    # (2 here), so only that env's first 2 records are its counted episodes; the last env's
    # last episode is never followed by an episode start: it is still in episode_stats.
    running = wrapper.episode_stats["steps"]
    for e, monitor in enumerate(venv.envs):
        steps = [ep["steps"] for ep in wrapper.finished_episodes if ep["env"] == e]
        steps.append(int(running[e]))
        assert steps[:2] == monitor.get_episode_lengths()[:2] == [(6, 9, 14)[e]] * 2


# --------------------------------------------------------------------------- bad input (#17)


def _caught(fn):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn()
    return [w for w in caught if issubclass(w.category, UserWarning)]


def test_a_policy_without_action_stats_warns_once_in_the_modes_that_use_the_std():
    obs, _ = TinyReachEnv().reset(seed=7)
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    wrapper = TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive+reset")
    with pytest.warns(UserWarning, match=r"no action_stats.*cutoff \(0\.5\).*pass action_scale="):
        wrapper.predict(obs)
    assert wrapper.action_stats_source is None
    np.testing.assert_array_equal(wrapper.ensembler.action_scale, np.ones(4))  # unchanged: raw
    # once per wrapper: not on later steps, nor when a new number of envs rebuilds the ensembler
    assert _caught(lambda: wrapper.predict(obs)) == []
    assert _caught(lambda: wrapper.predict(batch, episode_start=np.ones(2, bool))) == []
    assert wrapper.ensembler.n_envs == 2
    for mode in ("adaptive", "reset"):
        assert (
            len(_caught(lambda m=mode: TemporalEnsembleWrapper(ScriptedChunker(), m).predict(obs)))
            == 1
        )
    quiet = [
        TemporalEnsembleWrapper(ScriptedChunker(), mode="fixed"),
        TemporalEnsembleWrapper(ScriptedChunker(), mode="none"),
        TemporalEnsembleWrapper(ScriptedChunker(), mode="adaptive+reset", action_scale=0.1),
    ]
    with_stats = ScriptedChunker()
    with_stats.action_stats = {"mean": np.zeros(4), "std": np.full(4, 0.1)}
    quiet.append(TemporalEnsembleWrapper(with_stats, mode="adaptive+reset"))
    for wrapper in quiet:
        assert _caught(lambda w=wrapper: w.predict(obs)) == [], wrapper


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.uint8, bool])
@pytest.mark.parametrize("mode", ["none", "fixed", "adaptive+reset"])
def test_integer_chunks_give_float32_actions(dtype, mode):
    rng = np.random.default_rng(8)
    chunks = rng.integers(0, 3, size=(12, 2, H, 4)).astype(dtype)
    calls = iter(range(12))
    wrapper = TemporalEnsembleWrapper(lambda obs: chunks[next(calls)], mode=mode, action_scale=1)
    alone = TemporalEnsembler.from_mode(mode, H, 4, n_envs=2, action_scale=1)
    actions = []
    for _ in range(12):
        n_calls = wrapper.n_policy_calls
        action, _ = wrapper.predict(np.zeros((2, 3)))
        assert action.dtype == np.float32
        fed = chunks[n_calls].astype(np.float32) if wrapper.n_policy_calls > n_calls else None
        np.testing.assert_array_equal(action, alone.update(fed).astype(np.float32))
        actions.append(action)
    if mode == "fixed":  # averages of integers: not rounded to integers
        assert not np.array_equal(actions, np.round(actions))


def test_non_real_chunks_are_refused_with_the_fix():
    for chunk in (np.zeros((1, H, 4), complex), np.full((1, H, 4), "0.1")):
        wrapper = TemporalEnsembleWrapper(lambda obs, c=chunk: c, mode="fixed")
        with pytest.raises(TypeError, match=r"chunks of dtype .*: return real numbers"):
            wrapper.predict(np.zeros((1, 3)))


def test_chunk_rows_that_do_not_match_the_envs_name_the_mismatch():
    rows = {"n": 3}
    wrapper = TemporalEnsembleWrapper(lambda obs: np.zeros((rows["n"], H, 4)), mode="fixed")
    starts = np.array([True, False])
    with pytest.raises(ValueError, match=r"3 chunk rows for 2 envs \(episode_start has 2 entries"):
        wrapper.predict(np.zeros((2, 3)), episode_start=starts)
    rows["n"] = 2  # right at first, then one row too many: still the rows, not episode_start
    wrapper.predict(np.zeros((2, 3)), episode_start=starts)
    rows["n"] = 3
    with pytest.raises(ValueError, match="3 chunk rows for 2 envs"):
        wrapper.predict(np.zeros((2, 3)), episode_start=~starts)
    # with an observation space, the batch size of the observation is the number of envs
    env = TinyReachEnv()
    obs, _ = env.reset(seed=9)
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    spaced = TemporalEnsembleWrapper(
        lambda o: np.zeros((3, H, 4)), observation_space=env.observation_space
    )
    with pytest.raises(ValueError, match=r"3 chunk rows for 2 envs \(the observation batch\)"):
        spaced.predict(batch)
    with pytest.raises(ValueError, match=r"3 chunk rows for 1 env \(a single observation\)"):
        spaced.predict(obs)


def test_single_or_batched_is_the_observation_contracts_one_test():
    space = observation_space(scene_dim=6)  # the OneAct Dict space: state (4,), scene (6,)
    policy = ScriptedChunker()
    wrapper = TemporalEnsembleWrapper(policy, observation_space=space)
    obs, _ = TinyReachEnv().reset(seed=10)
    assert wrapper._is_single(obs) is True
    assert wrapper._is_single({key: value[None] for key, value in obs.items()}) is False
    with pytest.raises(ValueError, match=r"observation\['state'\] must be \(4,\) or \(n, 4\)"):
        wrapper.predict({"state": np.zeros((2, 5)), "scene": np.zeros((2, 6))})
    # a space of another shape (a Box) still compares the observation's shape with its own
    boxed = TemporalEnsembleWrapper(
        lambda o: np.zeros((len(o), H, 2)), observation_space=gym.spaces.Box(-1, 1, (3,))
    )
    assert boxed.predict(np.zeros(3))[0].shape == (2,)
    assert boxed.predict(np.zeros((1, 3)), episode_start=[True])[0].shape == (1, 2)
