"""The training data of ACT: a whole dataset folder held in memory, sampled as action chunks.

Sampling follows ACT: a batch picks episodes, one random start step ``t`` in each (uniform over
the episode's steps), the observation at ``t`` and the actions ``t .. t + H - 1``; steps past the
episode's end repeat its last action and are flagged in ``is_pad`` (the loss ignores them, the
CVAE encoder masks them).

Everything is indexed with tensors, no per-sample Python: the low-dimensional arrays of all
episodes are concatenated once into ``(N, .)`` tensors (``N`` = total steps) and a batch is one
gather. Images, when used, are decoded once into one uint8 array ``(N, n_cams, h, w, 3)`` in RAM:
96 px x 2 cameras x 50 steps x 400 episodes is about 550 MB, cheaper than decompressing HDF5
chunks every step on a 2-core CPU. Larger image sets need more RAM; nothing is read lazily.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from oneact_gym.data import Episode, list_episodes, read_episode, read_meta

__all__ = ["ChunkBatch", "ChunkDataset", "MIN_STD", "normalization_stats", "split_episode_ids"]

#: lower clip of every normalisation std (ACT's 1e-2, here in metres)
MIN_STD = 1e-2


@dataclass
class ChunkBatch:
    """One batch of training samples, physical units (metres).

    Attributes:
        state: (B, 4) EE xyz + finger width at the start step.
        scene: (B, S) object/goal positions at the start step.
        images: (B, n_cams, h, w, 3) uint8 at the start step, or ``None`` without cameras.
        action: (B, H, 4) the next H commanded actions (padding repeats the last one).
        is_pad: (B, H) bool, True past the episode's end.
        episode: (B,) episode index of each sample.
        start: (B,) start step of each sample.
        image_points: (B, n_cams, K, 2) keypoints of the images from a frozen encoder's cache
            (:mod:`oneact_gym.policies.feature_cache`), which the network then reads instead
            of ``images``; ``None`` otherwise.
    """

    state: Tensor
    scene: Tensor
    images: Tensor | None
    action: Tensor
    is_pad: Tensor
    episode: Tensor
    start: Tensor
    image_points: Tensor | None = None

    def to(self, device: torch.device | str) -> ChunkBatch:
        """The batch on ``device`` (non-blocking copies)."""

        def mv(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.to(device, non_blocking=True)

        return ChunkBatch(
            state=mv(self.state),
            scene=mv(self.scene),
            images=mv(self.images),
            action=mv(self.action),
            is_pad=mv(self.is_pad),
            episode=self.episode,
            start=self.start,
            image_points=mv(self.image_points),
        )

    def __len__(self) -> int:
        return int(self.state.shape[0])

    def rows(self, lo: int, hi: int) -> ChunkBatch:
        """Samples ``lo .. hi - 1`` (views, no copy)."""
        return ChunkBatch(
            state=self.state[lo:hi],
            scene=self.scene[lo:hi],
            images=None if self.images is None else self.images[lo:hi],
            action=self.action[lo:hi],
            is_pad=self.is_pad[lo:hi],
            episode=self.episode[lo:hi],
            start=self.start[lo:hi],
            image_points=None if self.image_points is None else self.image_points[lo:hi],
        )

    def select_cameras(self, index: Tensor | None) -> ChunkBatch:
        """Keep the cameras ``index`` (positions in the loaded ones, in the policy's order);
        ``None`` or the identity order keeps the images as they are."""
        if index is None or self.images is None:
            return self
        n_loaded = self.images.shape[1]
        if len(index) == n_loaded and torch.equal(index, torch.arange(n_loaded)):
            return self
        return dataclasses.replace(self, images=self.images[:, index])


def normalization_stats(
    arrays: dict[str, np.ndarray], min_std: float = MIN_STD
) -> dict[str, dict[str, np.ndarray]]:
    """Per-column mean and std (clipped to >= ``min_std``) of each ``(N, D)`` array, float32."""
    out = {}
    for key, x in arrays.items():
        x = np.asarray(x, dtype=np.float64)
        out[key] = {
            "mean": x.mean(axis=0).astype(np.float32),
            "std": np.maximum(x.std(axis=0), min_std).astype(np.float32),
        }
    return out


def split_episode_ids(n: int, val_fraction: float, seed: int = 0) -> tuple[Tensor, Tensor]:
    """The random split of ``n`` episodes :meth:`ChunkDataset.split` draws: ``(train_ids,
    val_ids)``, ``round(val_fraction * n)`` of them (at least 1 when ``val_fraction > 0`` and
    ``n >= 2``, at most ``n - 1``) for validation."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = max(1, n_val)
    n_val = min(n_val, n - 1)
    g = torch.Generator().manual_seed(int(seed))
    perm = torch.randperm(n, generator=g)
    return perm[n_val:].sort().values, perm[:n_val].sort().values


class ChunkDataset:
    """All episodes of a dataset in memory, sampled as ACT action chunks.

    Args:
        episodes: the episodes (see :class:`oneact_gym.data.Episode`).
        cameras: camera images to keep (each episode must have them); ``()`` keeps none.
        task: task name (from ``meta.json``), stored with a trained policy.
        source: where the data came from (a folder path), for messages.
    """

    def __init__(
        self,
        episodes: Sequence[Episode],
        cameras: Sequence[str] = (),
        task: str | None = None,
        source: str | None = None,
    ) -> None:
        if not episodes:
            raise ValueError(f"{source or 'dataset'}: no episodes")
        self.task = task
        self.source = source
        self.cameras = tuple(cameras)
        scene_dims = {ep.scene.shape[1] for ep in episodes}
        if len(scene_dims) != 1:
            raise ValueError(f"{source or 'dataset'}: episodes disagree on scene size {scene_dims}")
        lengths = np.array([len(ep) for ep in episodes], dtype=np.int64)
        self.lengths = torch.from_numpy(lengths)
        self.offsets = torch.from_numpy(np.concatenate(([0], np.cumsum(lengths)[:-1])))
        self.state = torch.from_numpy(
            np.concatenate([ep.qpos for ep in episodes]).astype(np.float32)
        )
        self.scene = torch.from_numpy(
            np.concatenate([ep.scene for ep in episodes]).astype(np.float32)
        )
        self.action = torch.from_numpy(
            np.concatenate([ep.action for ep in episodes]).astype(np.float32)
        )
        self.images: Tensor | None = None
        self.image_size: tuple[int, int] | None = None
        if self.cameras:
            for i, ep in enumerate(episodes):
                missing = [c for c in self.cameras if c not in ep.images]
                if missing:
                    raise ValueError(
                        f"{source or 'dataset'}: episode {i} has no images for cameras {missing} "
                        f"(it has {sorted(ep.images)}); choose cameras among those"
                    )
            h, w = episodes[0].images[self.cameras[0]].shape[1:3]
            self.image_size = (int(h), int(w))
            n = int(lengths.sum())
            arr = np.empty((n, len(self.cameras), h, w, 3), dtype=np.uint8)
            for ep, off in zip(episodes, self.offsets.tolist(), strict=True):
                for j, cam in enumerate(self.cameras):
                    img = ep.images[cam]
                    if img.shape[1:3] != (h, w):
                        raise ValueError(
                            f"{source or 'dataset'}: camera {cam!r} images are "
                            f"{img.shape[1:3]}, others {(h, w)}; all images must share one size"
                        )
                    arr[off : off + len(ep), j] = img
            self.images = torch.from_numpy(arr)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_folder(
        cls,
        path: str | os.PathLike,
        cameras: Sequence[str] | None = None,
        progress: bool = False,
        n_episodes: int | None = None,
    ) -> ChunkDataset:
        """Load a dataset folder (``episode_<i>.hdf5`` + ``meta.json``) into memory.

        Args:
            path: the dataset folder.
            cameras: cameras to load; ``None`` loads those listed in ``meta.json``, ``()`` none
                (the state-input variant: images are not even decompressed).
            progress: show a tqdm bar while reading.
            n_episodes: load only the first ``n_episodes`` episodes (``episode_0`` ..); the
                dataset's :attr:`source` is then ``"<path>[:<n>]"``. ``None`` loads all.
        """
        path = Path(path)
        if n_episodes is not None and (
            isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1
        ):
            raise ValueError(f"n_episodes must be an integer >= 1 or None, got {n_episodes!r}")
        meta = read_meta(path)
        files = list_episodes(path)
        if not files:
            raise FileNotFoundError(f"{path}: no episode_<i>.hdf5 files in the dataset folder")
        source = str(path)
        if n_episodes is not None:
            if len(files) < n_episodes:
                raise ValueError(
                    f"{path}: has {len(files)} episodes, {n_episodes} requested: augment more "
                    "(the same command with a larger --demos tops the folder up) or ask for fewer"
                )
            files = files[:n_episodes]
            source = f"{path}[:{n_episodes}]"
        if cameras is None:
            cameras = tuple(meta.get("cameras", []) or ())
        cameras = tuple(cameras)
        listed = tuple(meta.get("cameras", []) or ())
        unknown = [c for c in cameras if c not in listed]
        if unknown:
            raise ValueError(
                f"{path}: cameras {unknown} are not in the dataset (meta.json lists "
                f"{list(listed)}); record it with those cameras or choose among the listed ones"
            )
        it: Any = files
        if progress:
            from oneact_gym._progress import progress as progress_bar

            it = progress_bar(files, desc=f"loading {path.name}", unit="ep", leave=False)
        episodes = [read_episode(f, load_images=bool(cameras)) for f in it]
        return cls(episodes, cameras=cameras, task=meta.get("task"), source=source)

    # ------------------------------------------------------------------ description
    @property
    def n_episodes(self) -> int:
        """Number of episodes."""
        return int(self.lengths.numel())

    @property
    def n_steps(self) -> int:
        """Total number of steps over all episodes."""
        return int(self.lengths.sum())

    @property
    def state_dim(self) -> int:
        """Size of the state vector (4)."""
        return int(self.state.shape[1])

    @property
    def scene_dim(self) -> int:
        """Size of the scene vector (6 push/pick_and_place, 12 stack)."""
        return int(self.scene.shape[1])

    @property
    def action_dim(self) -> int:
        """Size of one action (4)."""
        return int(self.action.shape[1])

    def fingerprint(self) -> str:
        """A short hash of the low-dimensional data; a resumed run checks it is unchanged."""
        h = hashlib.sha256()
        for t in (self.lengths, self.state, self.scene, self.action):
            h.update(t.numpy().tobytes())
        h.update(repr(self.cameras).encode())
        return h.hexdigest()[:16]

    def __repr__(self) -> str:
        return (
            f"ChunkDataset({self.source or '<memory>'}: {self.n_episodes} episodes, "
            f"{self.n_steps} steps, task={self.task!r}, cameras={list(self.cameras)})"
        )

    # ------------------------------------------------------------------ statistics / split
    def compute_stats(
        self, episode_ids: Sequence[int] | None = None, min_std: float = MIN_STD
    ) -> dict[str, dict[str, np.ndarray]]:
        """Mean and clipped std [m] of ``state``, ``scene`` and ``action`` over all steps.

        Args:
            episode_ids: restrict to these episodes (default: all).
            min_std: lower clip of the std (ACT uses 1e-2).
        """
        if episode_ids is None:
            rows = slice(None)
        else:
            rows = torch.cat(
                [
                    torch.arange(int(self.offsets[i]), int(self.offsets[i] + self.lengths[i]))
                    for i in episode_ids
                ]
            )
        return normalization_stats(
            {
                "state": self.state[rows].numpy(),
                "scene": self.scene[rows].numpy(),
                "action": self.action[rows].numpy(),
            },
            min_std=min_std,
        )

    def split(self, val_fraction: float, seed: int = 0) -> tuple[Tensor, Tensor]:
        """Random episode split ``(train_ids, val_ids)``.

        ``round(val_fraction * n)`` episodes (at least 1 when ``val_fraction > 0`` and there are
        two or more episodes) go to validation; the rest train.
        """
        return split_episode_ids(self.n_episodes, val_fraction, seed)

    # ------------------------------------------------------------------ sampling
    def frame_rows(self, episode_ids: Tensor) -> Tensor:
        """Row indices, into the concatenated arrays (``state``, ``images``, ...), of every
        step of the episodes ``episode_ids``, in order."""
        ids = episode_ids.tolist()
        rows = [torch.arange(int(self.lengths[e])) + int(self.offsets[e]) for e in ids]
        return torch.cat(rows) if rows else torch.zeros(0, dtype=torch.long)

    def gather(self, episode: Tensor, start: Tensor, chunk_size: int) -> ChunkBatch:
        """The samples starting at step ``start[i]`` of episode ``episode[i]`` (int64 tensors)."""
        episode = episode.long()
        start = start.long()
        length = self.lengths[episode]
        if bool((start < 0).any() or (start >= length).any()):
            raise IndexError("a start step lies outside its episode")
        offset = self.offsets[episode]
        steps = start[:, None] + torch.arange(chunk_size)[None, :]  # (B, H)
        is_pad = steps >= length[:, None]
        rows = offset[:, None] + torch.minimum(steps, length[:, None] - 1)
        obs_rows = offset + start
        return ChunkBatch(
            state=self.state[obs_rows],
            scene=self.scene[obs_rows],
            images=None if self.images is None else self.images[obs_rows],
            action=self.action[rows],
            is_pad=is_pad,
            episode=episode,
            start=start,
        )

    def sample(
        self,
        batch_size: int,
        chunk_size: int,
        generator: torch.Generator,
        episode_pool: Tensor | None = None,
    ) -> ChunkBatch:
        """A random batch: episodes uniformly (with replacement) from ``episode_pool``, a uniform
        start step in each; all randomness from ``generator``."""
        pool = torch.arange(self.n_episodes) if episode_pool is None else episode_pool.long()
        if pool.numel() == 0:
            raise ValueError("cannot sample from an empty episode pool")
        pick = torch.randint(0, pool.numel(), (batch_size,), generator=generator)
        episode = pool[pick]
        u = torch.rand(batch_size, generator=generator, dtype=torch.float64)
        start = (u * self.lengths[episode].double()).long()
        start = torch.minimum(start, self.lengths[episode] - 1)
        return self.gather(episode, start, chunk_size)

    def fixed_samples(
        self, episode_ids: Tensor, chunk_size: int, max_samples: int = 512, seed: int = 0
    ) -> ChunkBatch:
        """A fixed set of samples from ``episode_ids`` (every step, or a seeded subset of at most
        ``max_samples``), for validation."""
        eps, starts = [], []
        for i in episode_ids.tolist():
            n = int(self.lengths[i])
            eps.append(torch.full((n,), i, dtype=torch.long))
            starts.append(torch.arange(n))
        episode = torch.cat(eps)
        start = torch.cat(starts)
        if episode.numel() > max_samples:
            g = torch.Generator().manual_seed(int(seed))
            keep = torch.randperm(episode.numel(), generator=g)[:max_samples].sort().values
            episode, start = episode[keep], start[keep]
        return self.gather(episode, start, chunk_size)
