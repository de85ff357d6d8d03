"""Datasets of recorded episodes (HDF5, one file per episode, ACT-compatible keys).

:mod:`~oneact_gym.data.episodes` is the on-disk format (with checksums). Filling a folder with
replays is :mod:`oneact_gym.augment`.
"""

from oneact_gym._lazy import lazy_exports
from oneact_gym.data.episodes import (
    CHECKSUM_ATTR,
    DATASET_VERSION,
    DatasetError,
    Episode,
    array_digest,
    episode_path,
    list_episodes,
    read_episode,
    read_meta,
    validate_dataset,
    write_episode,
    write_meta,
)

__all__ = [
    "CHECKSUM_ATTR",
    "DATASET_VERSION",
    "DatasetError",
    "Episode",
    "array_digest",
    "episode_path",
    "list_episodes",
    "read_episode",
    "read_meta",
    "validate_dataset",
    "write_episode",
    "write_meta",
]

# Filling a dataset with replays moved to oneact_gym.augment (one release of grace).
_MOVED = {
    name: "oneact_gym.augment.generation"
    for name in ("IDENTITY_KEYS", "AugmentationReport", "ResumePoint", "attempt_seed",
                 "check_dataset_matches", "find_resume_point", "generate_dataset")
}  # fmt: skip
_MOVED.update(ReplayPool="oneact_gym.augment.replay_pool",
              ReplayWorkerError="oneact_gym.augment.replay_pool")  # fmt: skip
__getattr__, __dir__ = lazy_exports(__name__, {}, __all__, moved=_MOVED)
