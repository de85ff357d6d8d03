"""Baselines from the ``imitation`` library, on our augmented datasets (state input).

* :func:`to_trajectories` exports a dataset folder to a list of ``imitation.data.types.
  Trajectory``: observations flattened to ``state (4) + scene (S)`` float32 vectors (imitation's
  serializer rejects dict observations), actions the recorded absolute EE targets [m] + widths [m].
  Our episodes store one observation per action; a Trajectory needs one more observation than
  actions, so the last action of each episode is dropped.
* :func:`train_bc` fits imitation's behaviour cloning (an MLP that predicts one action per step,
  no chunks, no ensembling) on normalized observations and actions, and returns a
  :class:`BCPolicy` with SB3's ``predict`` on our Dict observations, ready for
  :func:`oneact_gym.evaluation.rollouts.evaluate_success`.

Needs the extra: ``pip install "oneact-gym[imitation]"`` (it pins gymnasium 0.29).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BCPolicy",
    "evaluate_bc_cached",
    "flatten_observation",
    "require_imitation",
    "to_trajectories",
    "train_bc",
]

INSTALL_HINT = 'the imitation baselines need the extra: pip install "oneact-gym[imitation]"'


def require_imitation() -> Any:
    """Import ``imitation`` or raise ``ImportError`` with the install hint."""
    try:
        import imitation  # noqa: F401
        from imitation.algorithms import bc
    except ImportError as exc:
        raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
    return bc


def flatten_observation(observation: Mapping[str, Any]) -> np.ndarray:
    """``state`` and ``scene`` of a (single or batched) Dict observation, concatenated on the
    last axis as float32 (positions in metres)."""
    if "scene" not in observation:
        raise KeyError(
            "observation has no 'scene' key: the imitation baselines use state input; build "
            "the env with obs_mode='state'"
        )
    state = np.asarray(observation["state"], dtype=np.float32)
    scene = np.asarray(observation["scene"], dtype=np.float32)
    return np.concatenate([state, scene], axis=-1)


def _episodes(dataset_dir: str | os.PathLike, n_episodes: int | None) -> list[Any]:
    from oneact_gym.data import list_episodes, read_episode

    files = list_episodes(dataset_dir)
    if n_episodes is not None:
        if len(files) < n_episodes:
            raise ValueError(f"{dataset_dir}: has {len(files)} episodes, {n_episodes} requested")
        files = files[:n_episodes]
    return [read_episode(f, load_images=False) for f in files]


def to_trajectories(dataset_dir: str | os.PathLike, n_episodes: int | None = None) -> list[Any]:
    """The first ``n_episodes`` episodes (all when ``None``) as imitation ``Trajectory`` values.

    Each has ``obs`` ``(T, 4 + S)`` (flattened ``state`` + ``scene``), ``acts`` ``(T - 1, 4)``,
    ``infos=None`` and ``terminal=True``; ``imitation.data.serialize.save`` accepts the list.
    """
    require_imitation()
    from imitation.data.types import Trajectory

    trajs = []
    for ep in _episodes(dataset_dir, n_episodes):
        if len(ep) < 2:
            continue
        obs = np.concatenate([ep.qpos, ep.scene], axis=1).astype(np.float32)
        trajs.append(
            Trajectory(obs=obs, acts=ep.action[:-1].astype(np.float32), infos=None, terminal=True)
        )
    return trajs


class BCPolicy:
    """An imitation BC policy behind SB3's ``predict`` on our Dict observations.

    Args:
        sb3_policy: the trained SB3 ``ActorCriticPolicy`` (on normalized inputs and outputs).
        obs_mean, obs_std: observation normalization, ``(4 + S,)``.
        act_mean, act_std: action normalization, ``(4,)``.
    """

    def __init__(
        self,
        sb3_policy: Any,
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        act_mean: np.ndarray,
        act_std: np.ndarray,
    ) -> None:
        self.sb3_policy = sb3_policy
        self.obs_mean, self.obs_std = obs_mean, obs_std
        self.act_mean, self.act_std = act_mean, act_std

    def predict(
        self,
        observation: Mapping[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """One absolute EE target [m] + width [m] per env (``(4,)`` for a single observation)."""
        flat = flatten_observation(observation)
        single = flat.ndim == 1
        x = (np.atleast_2d(flat) - self.obs_mean) / self.obs_std
        act, _ = self.sb3_policy.predict(x.astype(np.float32), deterministic=deterministic)
        act = np.asarray(act, dtype=np.float64) * self.act_std + self.act_mean
        return (act[0] if single else act).astype(np.float32), state


def train_bc(
    dataset_dir: str | os.PathLike,
    n_episodes: int | None = None,
    *,
    n_batches: int = 3000,
    batch_size: int = 64,
    net_arch: tuple[int, ...] = (256, 256),
    lr: float = 1e-3,
    seed: int = 0,
    device: str = "cpu",
) -> BCPolicy:
    """Fit imitation's BC (MLP ``net_arch``, one action per step) on a dataset folder.

    Observations and actions are normalized with the dataset mean / std (std floored at 1e-2)
    so the Gaussian policy sees unit-scale numbers. ``n_batches`` gradient steps of
    ``batch_size`` transitions, learning rate ``lr``.
    """
    bc = require_imitation()
    import gymnasium as gym
    from imitation.data.types import Trajectory
    from stable_baselines3.common.policies import ActorCriticPolicy

    trajs = to_trajectories(dataset_dir, n_episodes)
    if not trajs:
        raise ValueError(f"{dataset_dir}: no episodes with at least two steps")
    obs_all = np.concatenate([t.obs for t in trajs])
    act_all = np.concatenate([t.acts for t in trajs])
    obs_mean, obs_std = obs_all.mean(0), np.maximum(obs_all.std(0), 1e-2)
    act_mean, act_std = act_all.mean(0), np.maximum(act_all.std(0), 1e-2)
    norm = [
        Trajectory(
            obs=((t.obs - obs_mean) / obs_std).astype(np.float32),
            acts=((t.acts - act_mean) / act_std).astype(np.float32),
            infos=None,
            terminal=True,
        )
        for t in trajs
    ]
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_all.shape[1],), dtype=np.float32)
    act_space = gym.spaces.Box(-10.0, 10.0, shape=(act_all.shape[1],), dtype=np.float32)
    import torch

    torch.manual_seed(seed)
    policy = ActorCriticPolicy(
        obs_space, act_space, lr_schedule=lambda _: lr, net_arch=list(net_arch)
    )
    import tempfile

    from imitation.util.logger import configure

    # imitation's default logger writes log.txt and progress.csv into a new
    # $TMPDIR/imitation-<time> folder per run and leaves it there; ours goes with the run
    with tempfile.TemporaryDirectory(prefix="oneact-gym-bc-") as log_dir:
        trainer = bc.BC(
            observation_space=obs_space,
            action_space=act_space,
            demonstrations=norm,
            rng=np.random.default_rng(seed),
            batch_size=batch_size,
            policy=policy,
            device=device,
            custom_logger=configure(log_dir, format_strs=[]),
        )
        trainer.train(n_batches=n_batches, progress_bar=False, log_interval=max(n_batches, 1))
    return BCPolicy(trainer.policy, obs_mean, obs_std, act_mean, act_std)


def evaluate_bc_cached(
    dataset_dir: str | os.PathLike,
    n_episodes: int,
    cache_path: str | os.PathLike,
    *,
    task: str,
    seed: int = 0,
    n_batches: int = 3000,
    episodes: int = 50,
    eval_seed: int = 0,
    n_envs: int = 1,
    env_kwargs: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
) -> Any:
    """Train BC on the first ``n_episodes`` and evaluate it, unless ``cache_path`` already holds
    the result for the same settings. Returns an
    :class:`~oneact_gym.evaluation.rollouts.EvalResult`.

    The cache goes through :func:`oneact_gym.experiments.stages.evaluate_cached` like every ACT
    cell; its
    settings name the data and the BC training instead of saved weights (BC is retrained
    rather than saved, as it takes seconds).
    """
    from oneact_gym.data import list_episodes
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.experiments.stages import evaluate_cached
    from oneact_gym.tasks import TASKS

    require_imitation()
    kw = dict(env_kwargs or {})
    if kw.get("obs_mode", "state") != "state":
        kw["obs_mode"] = "state"  # the BC baseline is a state-input MLP
    files = [p.name for p in list_episodes(dataset_dir)[:n_episodes]]
    key = {
        "baseline": "bc_mlp",
        "data": [str(Path(dataset_dir).resolve()), files[-1] if files else ""],
        "n_episodes": n_episodes,
        "seed": seed,
        "n_batches": n_batches,
        "episodes": episodes,
        "eval_seed": eval_seed,
        "env": kw,
        "max_steps": max_steps,
    }

    def evaluate() -> Any:
        policy = train_bc(dataset_dir, n_episodes, n_batches=n_batches, seed=seed)
        return evaluate_success(
            policy,
            TASKS[task].env_id,
            episodes,
            seed=eval_seed,
            n_envs=n_envs,
            env_kwargs=kw,
            max_steps=max_steps,
        )

    result, _ = evaluate_cached(cache_path, key, evaluate)
    return result
