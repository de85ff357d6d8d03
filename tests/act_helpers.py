"""Shared pieces of the ACT tests: a tiny model size, one torch thread, and the small camera
dataset, policy and observation of the camera-lever tests."""

from __future__ import annotations

import pytest
import torch

#: the two cameras of the sim tasks
CAMS = ("wrist", "iso")

#: A model small enough that a training step takes milliseconds.
TINY = dict(
    hidden_dim=32,
    n_heads=2,
    dim_feedforward=64,
    n_encoder_layers=1,
    n_vae_encoder_layers=1,
    chunk_size=8,
    latent_dim=8,
    batch_size=16,
    dropout=0.0,
)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Tiny models gain nothing from intra-op threads, and on a shared 2-core machine two
    OpenMP threads per process oversubscribe the CPU (10x slower steps measured)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def pixel_dataset(folder, n_episodes: int, length: int):
    """A synthetic 32 px two-camera dataset in ``folder``, loaded."""
    from oneact_gym.policies import ChunkDataset
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    d = write_synthetic_dataset(folder, n_episodes=n_episodes, length=length, cameras=CAMS,
                                image_size=32)  # fmt: skip
    return ChunkDataset.from_folder(d)


def pixel_policy(ds, **fields):
    """A tiny ``cpu-pixels`` policy of ``ds`` (4 keypoints, seed 3) with ``fields`` on top."""
    from oneact_gym.policies import ActionChunkPolicy

    kw = {**TINY, "n_keypoints": 4, "random_shift": 0, "lr_backbone": 1e-3, **fields}
    return ActionChunkPolicy.from_dataset(ds, preset="cpu-pixels", device="cpu", seed=3, **kw)


def camera_obs(ds, rows):
    """The observations of dataset rows ``rows`` as a camera policy reads them (no scene)."""
    return {
        "state": ds.state[rows].numpy(),
        "pixels": {c: ds.images[rows, j].numpy() for j, c in enumerate(ds.cameras)},
    }
