"""Datasets of recorded episodes (HDF5, one file per episode, ACT-compatible keys)."""

from oneact_gym.data.episodes import (
    DATASET_VERSION,
    DatasetError,
    Episode,
    episode_path,
    list_episodes,
    read_episode,
    read_meta,
    validate_dataset,
    write_episode,
    write_meta,
)

__all__ = [
    "DATASET_VERSION",
    "DatasetError",
    "Episode",
    "episode_path",
    "list_episodes",
    "read_episode",
    "read_meta",
    "validate_dataset",
    "write_episode",
    "write_meta",
]
