"""What every exporter reads from one of our dataset folders: its meta, its task and its episodes.

A oneact-gym dataset (:mod:`oneact_gym.data.episodes`) is ``meta.json`` + ``episode_<i>.hdf5``.
:class:`ExportSource` checks the folder once (every episode file present and valid, the task
registered) and hands the exporters the facts they write into the other formats: the frame rate
from the control period, the task's description, the feature names of ``state``, ``scene`` and
``action`` from the task registry (:mod:`oneact_gym.tasks`), the cameras and the image size.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from oneact_gym.data.episodes import (
    DatasetError,
    Episode,
    list_episodes,
    read_episode,
    read_meta,
    validate_dataset,
)
from oneact_gym.tasks import TASKS, TaskSpec

__all__ = [
    "ACTION_NAMES",
    "STATE_NAMES",
    "ExportSource",
    "check_new_output",
    "scene_names",
]

#: names of the 4 entries of ``state`` (metres)
STATE_NAMES: tuple[str, ...] = ("ee.x", "ee.y", "ee.z", "gripper.width")
#: names of the 4 entries of ``action``: the commanded absolute EE target and width (metres)
ACTION_NAMES: tuple[str, ...] = ("target.ee.x", "target.ee.y", "target.ee.z", "target.width")


def scene_names(spec: TaskSpec) -> tuple[str, ...]:
    """Names of the ``scene`` vector's entries: ``<body>.x|y|z`` per body, in the task's order."""
    return tuple(f"{body}.{axis}" for body in spec.bodies for axis in "xyz")


def check_new_output(out: str | os.PathLike) -> Path:
    """``out`` as a path that does not exist yet (an exporter never writes over a folder or file).

    Raises:
        FileExistsError: ``out`` exists, with the fix in the message.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(
            f"{out}: already exists; export writes a new folder/file: remove it or pick another OUT"
        )
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out.parent}: the folder OUT goes in does not exist")
    return out


@dataclass(frozen=True)
class ExportSource:
    """A checked dataset folder and the facts the exporters need.

    Attributes:
        directory: the dataset folder.
        meta: its ``meta.json``.
        spec: the task's :class:`~oneact_gym.tasks.TaskSpec`.
        files: the episode files, in index order.
        cameras: camera names stored in every episode (empty for a state dataset).
        fps: frames per second, ``1 / control_period_s`` (an integer, as LeRobot requires).
    """

    directory: Path
    meta: dict[str, Any]
    spec: TaskSpec
    files: tuple[Path, ...]
    cameras: tuple[str, ...]
    fps: int

    @classmethod
    def open(cls, directory: str | os.PathLike) -> ExportSource:
        """Check ``directory`` (:func:`~oneact_gym.data.episodes.validate_dataset`) and read it.

        Raises:
            DatasetError: the folder is not a valid dataset, its task is not registered, or its
                control period is not 1 / (a whole number of frames per second).
        """
        directory = Path(directory)
        n, problem = validate_dataset(directory)
        if problem is not None:
            raise DatasetError(f"cannot export: {problem}")
        meta = read_meta(directory)
        task = meta.get("task")
        if task not in TASKS:
            raise DatasetError(
                f"{directory}/meta.json: task {task!r} is not registered; register it "
                "(oneact_gym.tasks.register_task) before exporting"
            )
        period = float(meta.get("control_period_s", 0.0))
        fps = round(1.0 / period) if period > 0 else 0
        if fps < 1 or abs(fps * period - 1.0) > 1e-6:
            raise DatasetError(
                f"{directory}/meta.json: control_period_s={period} is not 1/N s for a whole N; "
                "LeRobot datasets need an integer fps"
            )
        return cls(
            directory=directory,
            meta=meta,
            spec=TASKS[task],
            files=tuple(list_episodes(directory)[:n]),
            cameras=tuple(meta.get("cameras", [])),
            fps=fps,
        )

    @property
    def n_episodes(self) -> int:
        """Number of episodes."""
        return len(self.files)

    @property
    def image_size(self) -> int:
        """Camera image side [px] (``meta.json``'s ``image_size``)."""
        return int(self.meta.get("image_size", 0))

    @property
    def task_text(self) -> str:
        """The task string of the exported frames: the registry's description, else the name."""
        return self.spec.description or self.spec.name

    def episodes(self, load_images: bool = True) -> Iterator[Episode]:
        """The episodes in index order, each read (and checksum-verified) when reached."""
        for path in self.files:
            yield read_episode(path, load_images=load_images)
