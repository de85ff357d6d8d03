"""Synthetic push-like episodes for tests and benchmarks (no simulator needed).

The hand moves from a random start above a random object, closes, carries it to a random goal
and opens; ``qpos`` follows the commanded action with a one-step lag as a P controller would.
Images, when asked for, are coloured squares drawn where the object is, so a camera policy has
something to look at. The numbers are not physics; they have the dataset's shapes and scales.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from oneact_gym.data import Episode, write_episode, write_meta

__all__ = ["synthetic_episode", "write_synthetic_dataset"]


def synthetic_episode(
    rng: np.random.Generator,
    length: int = 50,
    cameras: Sequence[str] = (),
    image_size: int = 64,
    task: str = "push",
) -> Episode:
    """One push-like episode of ``length`` steps (positions in metres)."""
    ee0 = np.array([0.0, 0.0, 0.2]) + rng.uniform(-0.05, 0.05, 3)
    obj = np.array([*rng.uniform(-0.15, 0.15, 2), 0.02])
    goal = np.array([*rng.uniform(-0.15, 0.15, 2), 0.02])
    k = np.linspace(0.0, 1.0, length)
    # waypoints: above object (0-0.3), grasp (0.3-0.4), carry to goal (0.4-0.9), hold
    pos = np.empty((length, 3))
    width = np.empty(length)
    for i, s in enumerate(k):
        if s < 0.3:
            a = s / 0.3
            pos[i] = (1 - a) * ee0 + a * obj
            width[i] = 0.08
        elif s < 0.4:
            pos[i] = obj
            width[i] = 0.08 - 0.06 * (s - 0.3) / 0.1
        elif s < 0.9:
            a = (s - 0.4) / 0.5
            pos[i] = (1 - a) * obj + a * goal
            width[i] = 0.02
        else:
            pos[i] = goal
            width[i] = 0.02
    action = np.concatenate([pos, width[:, None]], axis=1).astype(np.float32)
    qpos = np.vstack([np.concatenate([ee0, [0.08]]), action[:-1]]).astype(np.float32)
    carried = k >= 0.4
    obj_track = np.where(carried[:, None], qpos[:, :3], obj)
    obj_track[:, 2] = 0.02
    scene = np.concatenate([obj_track, np.tile(goal, (length, 1))], axis=1).astype(np.float32)
    if task == "stack":
        scene = np.concatenate([scene, scene + 0.04], axis=1).astype(np.float32)
    images = {}
    for j, cam in enumerate(cameras):
        img = np.zeros((length, image_size, image_size, 3), dtype=np.uint8)
        img[..., j % 3] = 40
        for t in range(length):
            cx = int((obj_track[t, 0] + 0.2) / 0.4 * (image_size - 1))
            cy = int((obj_track[t, 1] + 0.2) / 0.4 * (image_size - 1))
            r = max(1, image_size // 16)
            img[t, max(cy - r, 0) : cy + r, max(cx - r, 0) : cx + r] = (220, 60, 60)
        images[cam] = img
    return Episode(
        qpos=qpos,
        action=action,
        scene=scene,
        images=images,
        attrs={"task": task, "success": True, "seed": int(rng.integers(1 << 31))},
    )


def write_synthetic_dataset(
    directory: str | os.PathLike,
    n_episodes: int = 8,
    length: int = 50,
    cameras: Sequence[str] = (),
    image_size: int = 64,
    task: str = "push",
    seed: int = 0,
    lengths: Sequence[int] | None = None,
) -> Path:
    """Write a synthetic dataset folder (``episode_<i>.hdf5`` + ``meta.json``); returns it.

    Args:
        lengths: per-episode lengths (overrides ``length``) to exercise padding.
    """
    rng = np.random.default_rng(seed)
    directory = Path(directory)
    for i in range(n_episodes):
        n = lengths[i % len(lengths)] if lengths else length
        write_episode(directory, i, synthetic_episode(rng, n, cameras, image_size, task))
    write_meta(
        directory,
        {
            "task": task,
            "cameras": list(cameras),
            "image_size": image_size,
            "control_period_s": 0.04,
            "n_episodes": n_episodes,
            "synthetic": True,
        },
    )
    return directory
