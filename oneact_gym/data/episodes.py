"""The on-disk dataset: one HDF5 file per accepted episode, ACT-compatible keys.

Layout of ``DIR/episode_<i>.hdf5`` (``T`` control steps, one row per step)::

    /observations/qpos          (T, 4)  float32  EE x, y, z [m] + finger width [m]
    /observations/scene         (T, S)  float32  object/goal positions [m] (privileged)
    /observations/images/<cam>  (T, H, W, 3) uint8, chunked + gzip compressed (pixel datasets)
    /action                     (T, 4)  float32  commanded absolute EE target [m] + width [m]
    attrs: task, seed, success, demo_hash, version, attempt, control_period_s, final_error_m,
           checksums (JSON: sha256 of every dataset and of the other attributes)

``DIR/meta.json`` describes the whole set (task, cameras, image size, control period, demo
source, counts). Each episode is written to a temporary name in the same folder and renamed into
place (``os.replace`` is atomic on POSIX), so a killed run leaves only complete episodes.

The ``checksums`` attribute catches what atomic writes cannot: bytes that change on disk later
(a bad sector, a copy cut short, a stray write). :func:`read_episode` recomputes the digest of
every dataset it loads and of the attributes and raises :class:`DatasetError` on a mismatch.
Files written before checksums existed (no such attribute) still load, unchecked. The arrays and
the other attributes are exactly what they were before checksums were added.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from oneact_gym._inputs import InputFileError, read_text
from oneact_gym._io import atomic_write, hdf5_in_memory

__all__ = [
    "CHECKSUM_ATTR",
    "DATASET_VERSION",
    "DatasetError",
    "Episode",
    "EpisodeDamaged",
    "EpisodeTooNew",
    "EpisodeUnavailable",
    "array_digest",
    "episode_path",
    "list_episodes",
    "read_episode",
    "write_episode",
    "read_meta",
    "write_meta",
    "validate_dataset",
]

DATASET_VERSION = 1
_EPISODE_RE = re.compile(r"^episode_(\d+)\.hdf5$")
#: file attribute holding the checksums; not part of :attr:`Episode.attrs`
CHECKSUM_ATTR = "checksums"
_STATE_KEYS = ("observations/qpos", "observations/scene", "action")


class DatasetError(ValueError):
    """A dataset file or folder is missing, malformed or inconsistent."""


class EpisodeDamaged(DatasetError):
    """An episode file whose damage is proven: its checksums do not match, or it is not (or no
    longer) readable as HDF5 (truncated, overwritten). A resume may redo it."""


class EpisodeUnavailable(DatasetError):
    """An episode file that cannot be opened now (another process holds it open for writing,
    no permission, an I/O error): nothing says it is damaged, so nothing may remove it."""


class EpisodeTooNew(DatasetError):
    """An episode file of a newer format version than this oneact-gym reads."""


@dataclass(frozen=True)
class Episode:
    """One recorded episode in memory.

    Attributes:
        qpos: (T, 4) float32, EE position [m] and finger width [m] at each step.
        action: (T, 4) float32, commanded absolute EE target [m] and gripper width [m].
        scene: (T, S) float32, positions of objects and goals [m].
        images: camera name -> (T, H, W, 3) uint8; empty for state-only datasets.
        attrs: file attributes (task, seed, success, demo_hash, version, ...).
    """

    qpos: np.ndarray
    action: np.ndarray
    scene: np.ndarray
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    attrs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = len(self.qpos)
        if t < 1:
            raise DatasetError("episode has no steps")
        if self.qpos.ndim != 2 or self.qpos.shape[1] != 4:
            raise DatasetError(f"qpos must be (T, 4), got {self.qpos.shape}")
        if self.action.shape != (t, 4):
            raise DatasetError(f"action must be ({t}, 4) like qpos, got {self.action.shape}")
        if self.scene.ndim != 2 or len(self.scene) != t:
            raise DatasetError(f"scene must be ({t}, S), got {self.scene.shape}")
        for cam, img in self.images.items():
            if img.dtype != np.uint8 or img.ndim != 4 or img.shape[0] != t or img.shape[3] != 3:
                raise DatasetError(
                    f"images/{cam} must be uint8 ({t}, H, W, 3), got {img.dtype} {img.shape}"
                )
        for name in ("qpos", "action", "scene"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise DatasetError(f"{name} contains NaN or inf")

    def __len__(self) -> int:
        return len(self.qpos)


def episode_path(directory: str | os.PathLike, index: int) -> Path:
    """Path of episode ``index`` inside ``directory`` (``episode_<index>.hdf5``)."""
    return Path(directory) / f"episode_{index}.hdf5"


def list_episodes(directory: str | os.PathLike) -> list[Path]:
    """Complete episode files in ``directory``, sorted by index (temporary files are skipped)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{directory}: not a dataset folder (it does not exist)")
    found = []
    for p in directory.iterdir():
        m = _EPISODE_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def write_episode(
    directory: str | os.PathLike,
    index: int,
    episode: Episode,
    compression_level: int = 4,
) -> Path:
    """Write ``episode`` atomically as ``directory/episode_<index>.hdf5``.

    The file is written under a temporary name in the same folder, flushed, fsync'ed and renamed
    into place, so readers (and a resumed run) only ever see complete files.
    """
    directory = Path(directory)
    final = episode_path(directory, index)

    def write(tmp: str) -> None:
        digests: dict[str, str] = {}
        # built in memory: a full disk is one OSError, not a crash of the HDF5 library
        with hdf5_in_memory(tmp) as f:
            obs = f.create_group("observations")
            for key, data in (
                ("observations/qpos", episode.qpos.astype(np.float32)),
                ("observations/scene", episode.scene.astype(np.float32)),
            ):
                f.create_dataset(key, data=data)
                digests[key] = array_digest(data)
            if episode.images:
                grp = obs.create_group("images")
                for cam, img in episode.images.items():
                    grp.create_dataset(
                        cam,
                        data=img,
                        chunks=(1, *img.shape[1:]),
                        compression="gzip",
                        compression_opts=compression_level,
                    )
                    digests[f"observations/images/{cam}"] = array_digest(img)
            action = episode.action.astype(np.float32)
            f.create_dataset("action", data=action)
            digests["action"] = array_digest(action)
            for key, value in episode.attrs.items():
                if key != CHECKSUM_ATTR:  # a re-written episode gets fresh checksums
                    f.attrs[key] = value
            f.attrs.setdefault("version", DATASET_VERSION)
            # digest the attributes as a reader will see them (h5py's types, not the caller's)
            attrs = {k: _py(v) for k, v in f.attrs.items()}
            record = {"algorithm": "sha256", "datasets": digests, "attrs": _attrs_digest(attrs)}
            # a fixed-length string lives in the object header; a variable-length one would grow
            # HDF5's global heap, whose damaged free space can make the HDF5 library loop forever
            f.attrs[CHECKSUM_ATTR] = np.bytes_(json.dumps(record, sort_keys=True))

    atomic_write(final, write)
    return final


def append_episode(directory: str | os.PathLike, meta: dict[str, Any], episode: Episode) -> Path:
    """Write ``episode`` as the folder's next one (index ``meta["n_episodes"]``), then count it
    in ``meta`` and ``meta.json``; a ``meta.json`` that cannot be written (a full disk) takes the
    episode file back out, so the folder never holds an episode its meta does not count."""
    index = int(meta["n_episodes"])
    written = write_episode(directory, index, episode)
    meta["n_episodes"] = index + 1
    try:
        write_meta(directory, meta)
    except OSError:
        written.unlink(missing_ok=True)
        meta["n_episodes"] = index
        raise
    return written


def read_episode(path: str | os.PathLike, load_images: bool = True) -> Episode:
    """Read one episode file; raises :class:`DatasetError` naming the path and the problem.

    Every loaded dataset and the attributes are checked against the file's checksums (images
    only when ``load_images``); a file without checksums (written before they existed) loads
    unchecked.
    """
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            _refuse_newer(path, f.attrs.get("version", None))
            for key in _STATE_KEYS:
                if key not in f:
                    # every checksummed file was written with it: its loss is proven damage
                    error = EpisodeDamaged if CHECKSUM_ATTR in f.attrs else DatasetError
                    raise error(f"{path}: missing dataset /{key}")
            arrays = {key: f[key][()] for key in _STATE_KEYS}
            images: dict[str, np.ndarray] = {}
            if load_images and "observations/images" in f:
                for cam in f["observations/images"]:
                    images[cam] = f["observations/images"][cam][()]
                    arrays[f"observations/images/{cam}"] = images[cam]
            attrs = {k: _py(v) for k, v in f.attrs.items()}
            checksums = attrs.pop(CHECKSUM_ATTR, None)
            if checksums is not None:
                _verify(path, checksums, arrays, attrs, set(_dataset_names(f)))
            version = attrs.get("version", None)
            if version is None or int(version) > DATASET_VERSION:
                raise DatasetError(
                    f"{path}: dataset version {version!r} is not supported "
                    f"(this oneact-gym reads version <= {DATASET_VERSION})"
                )
            return Episode(
                qpos=arrays["observations/qpos"],
                action=arrays["action"],
                scene=arrays["observations/scene"],
                images=images,
                attrs=attrs,
            )
    except DatasetError as exc:
        if str(path) in str(exc):
            raise
        raise DatasetError(f"{path}: {exc}") from exc
    except OSError as exc:
        if exc.errno is not None:  # the system refused (a lock, permissions, I/O): not damage
            raise EpisodeUnavailable(_unavailable(path, exc)) from exc
        raise EpisodeDamaged(f"{path}: not a readable HDF5 episode ({exc})") from exc
    except (KeyError, ValueError, RuntimeError) as exc:
        # h5py reports damaged metadata as OSError, KeyError or RuntimeError (bad B-tree or heap
        # signatures, unreadable attribute messages)
        raise EpisodeDamaged(f"{path}: not a readable HDF5 episode ({exc})") from exc


def _refuse_newer(path: Path, version: Any) -> None:
    try:
        newer = version is not None and int(version) > DATASET_VERSION
    except (TypeError, ValueError):
        return  # not a number: the checksums decide
    if newer:
        raise EpisodeTooNew(
            f"{path}: written by a newer oneact-gym (format {int(version)}; this one reads "
            f"format <= {DATASET_VERSION}); upgrade oneact-gym (pip install -U oneact-gym)"
        )


def _unavailable(path: Path, exc: OSError) -> str:
    """One line: why ``path`` cannot be opened now, that nothing changed, and the fix."""
    if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK) or "lock" in str(exc):
        why = "another process holds it open for writing (HDF5 file lock)"
        fix = "let that process finish (or stop it), then rerun"
    elif exc.errno in (errno.EACCES, errno.EPERM):
        why = "permission denied"
        fix = "give this user read access to it (chmod u+r), then rerun"
    else:
        why = exc.strerror or os.strerror(exc.errno or 0)
        fix = "check the file and the disk, then rerun"
    return f"{path}: cannot be opened now: {why}; nothing was changed: {fix}"


def array_digest(array: np.ndarray) -> str:
    """sha256 hex digest of an array's dtype, shape and bytes (C order)."""
    a = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.data)
    return h.hexdigest()


def _attrs_digest(attrs: Mapping[str, Any]) -> str:
    text = json.dumps(
        {k: v for k, v in attrs.items() if k != CHECKSUM_ATTR},
        sort_keys=True,
        default=lambda v: v.tolist() if isinstance(v, np.ndarray) else str(v),
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _dataset_names(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return names


def _verify(
    path: Path,
    checksums: Any,
    arrays: Mapping[str, np.ndarray],
    attrs: Mapping[str, Any],
    in_file: set[str],
) -> None:
    """Raise :class:`DatasetError` where ``path`` differs from what was written."""
    fix = "the file is corrupt: rerun the `oneact-gym augment` command that made it to redo it"
    try:
        record = json.loads(checksums)
        digests = dict(record["datasets"])
        attrs_digest = record["attrs"]
    except (TypeError, ValueError, KeyError) as exc:
        why = f"unreadable {CHECKSUM_ATTR} attribute ({exc})"
        raise EpisodeDamaged(f"{path}: {why}; {fix}") from exc
    if set(digests) != in_file:
        diff = sorted(set(digests) ^ in_file)
        raise EpisodeDamaged(f"{path}: datasets {diff} do not match the checksums; {fix}")
    for key, array in arrays.items():
        if array_digest(array) != digests[key]:
            raise EpisodeDamaged(f"{path}: checksum mismatch in /{key}; {fix}")
    if _attrs_digest(attrs) != attrs_digest:
        raise EpisodeDamaged(f"{path}: checksum mismatch in the file attributes; {fix}")


def _py(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode()
    return value


def write_meta(directory: str | os.PathLike, meta: Mapping[str, Any]) -> Path:
    """Write ``meta.json`` atomically."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    text = json.dumps(dict(meta), indent=2, sort_keys=True) + "\n"
    final = atomic_write(directory / "meta.json", lambda tmp: Path(tmp).write_text(text))
    return final


def read_meta(directory: str | os.PathLike) -> dict[str, Any]:
    """Read ``meta.json`` of a dataset folder."""
    path = Path(directory) / "meta.json"
    if not path.exists():
        raise DatasetError(f"{path}: missing (is {directory} a oneact-gym dataset folder?)")
    try:
        return json.loads(read_text(path, "dataset meta.json"))
    except InputFileError as exc:
        raise DatasetError(str(exc)) from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from exc


def validate_dataset(directory: str | os.PathLike) -> tuple[int, str | None]:
    """Check every episode file of a dataset folder.

    Returns:
        ``(n_valid, problem)``: the number of valid episodes and ``None``, or the count up to the
        first problem and a one-line description of it that names the offending path.
    """
    directory = Path(directory)
    try:
        meta = read_meta(directory)
        files = list_episodes(directory)
    except DatasetError as exc:
        return 0, str(exc)
    if not files:
        return 0, f"{directory}: no episode_<i>.hdf5 files"
    cams = list(meta.get("cameras", []))
    n = 0
    for expected, path in enumerate(files):
        if path.name != f"episode_{expected}.hdf5":
            return n, f"{directory / f'episode_{expected}.hdf5'}: missing (episode indices skip)"
        try:
            ep = read_episode(path)
        except DatasetError as exc:
            return n, str(exc)
        missing = [c for c in cams if c not in ep.images]
        if missing:
            return n, f"{path}: missing camera images {missing} listed in meta.json"
        if meta.get("task") and ep.attrs.get("task") != meta["task"]:
            return n, f"{path}: task {ep.attrs.get('task')!r} but meta.json says {meta['task']!r}"
        if not bool(ep.attrs.get("success", False)):
            return n, f"{path}: episode is not marked successful"
        n += 1
    expected_n = meta.get("n_episodes")
    if expected_n is not None and expected_n != n:
        return n, (
            f"{directory}/meta.json: says n_episodes={expected_n} but {n} files are valid "
            "(a run stopped between an episode and meta.json); rerun the `oneact-gym augment` "
            "command that made it to repair meta.json"
        )
    return n, None
