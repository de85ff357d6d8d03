"""Export a dataset as a LeRobotDataset v3.0 folder, written with pyarrow and PyAV (no lerobot).

Layout of ``OUT/`` (``N`` episodes, ``F`` frames in all; every episode in one file of each kind)::

    meta/info.json                          codebase_version "v3.0", fps, features, totals, paths
    meta/stats.json                         per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                      the one task string (index) -> task_index 0
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, tasks, frame range,
                                            data/video file indices, video time range
    data/chunk-000/file-000.parquet         one row per frame: observation.state (4),
                                            observation.environment_state (S), action (4),
                                            timestamp, frame_index, episode_index, index, task_index
    videos/observation.images.<camera>/chunk-000/file-000.mp4   camera datasets: every episode's
                                            frames back to back, ``fps`` frames per second

Features (names from :mod:`oneact_gym.export.source`, units metres): ``observation.state`` is
our ``state`` (EE position + finger width), ``observation.environment_state`` our ``scene``
vector (``<body>.x|y|z`` per body of the task), ``action`` the commanded absolute target, and
``observation.images.<camera>`` each camera (``video``, ``(H, W, 3)``). ``fps`` is
``1 / control_period_s``; the task string is the task's description in the registry.

Statistics are computed over every frame (vectors: exact quantiles with numpy, where LeRobot's
writer estimates them from histograms); images per channel, scaled to [0, 1], shape ``(3, 1, 1)``,
per episode and then merged as LeRobot's ``aggregate_stats`` does (quantiles: frame-weighted
mean of the episodes'). Videos are H.264 (or the first encoder of
:data:`VIDEO_CODECS` that this PyAV build has), ``yuv420p``, a key frame every 2 frames so that
random access is cheap; images come back equal up to that codec.

The folder is written under a temporary name next to ``OUT`` and renamed into place at the end,
so a killed export leaves no half-written dataset behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._io import disk_full_error, is_disk_full, remove_stale_temps, temp_prefix
from oneact_gym._outputs import writes_output
from oneact_gym.export.source import (
    ACTION_NAMES,
    STATE_NAMES,
    ExportSource,
    check_new_output,
    scene_names,
)

__all__ = [
    "CODEBASE_VERSION",
    "INSTALL_HINT",
    "QUANTILES",
    "VIDEO_CODECS",
    "export_lerobot",
    "feature_stats",
    "require_export_deps",
]

CODEBASE_VERSION = "v3.0"
INSTALL_HINT = 'the LeRobot export needs pyarrow and PyAV: pip install "oneact-gym[export]"'
#: quantiles written to stats.json (LeRobot's defaults), as (key, q)
QUANTILES: tuple[tuple[str, float], ...] = (
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
)
#: video encoders tried in order (the first this PyAV build has is used)
VIDEO_CODECS: tuple[str, ...] = ("libx264", "libopenh264", "libsvtav1", "libaom-av1", "mpeg4")
_DATA_FILE = "data/chunk-000/file-000.parquet"
_EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
_VIDEO_FILE = "videos/{key}/chunk-000/file-000.mp4"


def require_export_deps() -> tuple[Any, Any]:
    """Import ``pyarrow`` and ``av`` or raise ``ImportError`` with the install hint."""
    try:
        import av
        import pyarrow
    except ImportError as exc:
        raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
    return pyarrow, av


def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, list]:
    """LeRobot's per-feature statistics of ``values``.

    Args:
        values: ``(F, D)`` vectors, or ``(F, H, W, 3)`` uint8 images when ``image``.
        image: per-channel statistics of the pixels scaled to [0, 1], each of shape (3, 1, 1).

    Returns:
        ``{"min", "max", "mean", "std", "count", "q01", ..., "q99"}`` as nested lists.
    """
    if image:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64) / 255.0
    else:
        flat = np.asarray(values, dtype=np.float64)
    out = {
        "min": flat.min(axis=0),
        "max": flat.max(axis=0),
        "mean": flat.mean(axis=0),
        "std": flat.std(axis=0),
    }
    for key, q in QUANTILES:
        out[key] = np.quantile(flat, q, axis=0)
    stats = {k: (v.reshape(-1, 1, 1) if image else v).tolist() for k, v in out.items()}
    stats["count"] = [int(len(values))]
    return stats


def _pick_codec(av: Any) -> str:
    available = set(av.codecs_available)
    for name in VIDEO_CODECS:
        if name in available:
            return name
    raise RuntimeError(f"this PyAV build has none of the video encoders {VIDEO_CODECS}")


class _VideoWriter:
    """One camera's mp4: frames appended episode after episode, pts = global frame index."""

    def __init__(self, av: Any, path: Path, fps: int, size: tuple[int, int], codec: str) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._av = av
        self.container = av.open(str(path), mode="w")
        options = {"g": "2"}
        if codec == "libx264":
            options.update(crf="10", preset="medium")
        self.stream = self.container.add_stream(codec, rate=fps, options=options)
        self.stream.height, self.stream.width = size
        self.stream.pix_fmt = "yuv420p"
        self.stream.time_base = Fraction(1, fps)
        self.frames = 0

    def add(self, images: np.ndarray) -> None:
        for img in images:
            frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self.stream.encode(frame):
                self.container.mux(packet)

    def close(self) -> dict[str, Any]:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        return {
            "video.height": self.stream.height,
            "video.width": self.stream.width,
            "video.codec": self.stream.codec_context.codec.canonical_name,
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": int(self.stream.codec_context.framerate or 0),
            "video.channels": 3,
            "has_audio": False,
        }


def _features(source: ExportSource) -> dict[str, dict[str, Any]]:
    scene = scene_names(source.spec)
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [4], "names": list(STATE_NAMES)},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": [len(scene)],
            "names": list(scene),
        },
        "action": {"dtype": "float32", "shape": [4], "names": list(ACTION_NAMES)},
    }
    for cam in source.cameras:
        side = source.image_size
        feats[f"observation.images.{cam}"] = {
            "dtype": "video",
            "shape": [side, side, 3],
            "names": ["height", "width", "channels"],
        }
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _vector_column(pa: Any, rows: np.ndarray) -> Any:
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(rows.reshape(-1)), rows.shape[1])


def _write_tasks(pa: Any, pq: Any, path: Path, task: str) -> None:
    # pandas' own metadata, so that pd.read_parquet (LeRobot's reader) restores the task
    # string as the index, as LeRobot's writer (DataFrame.to_parquet) leaves it
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    table = pa.table({"task_index": pa.array([0], pa.int64()), "__index_level_0__": [task]})
    table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _write_frames(source: ExportSource, tmp: Path, pa: Any, pq: Any, av: Any) -> dict[str, Any]:
    """data parquet + videos; returns the per-episode rows, the stats inputs and the video info."""
    fps = source.fps
    size = (source.image_size, source.image_size)
    codec = _pick_codec(av) if source.cameras else ""
    videos = {
        cam: _VideoWriter(
            av, tmp / _VIDEO_FILE.format(key=f"observation.images.{cam}"), fps, size, codec
        )
        for cam in source.cameras
    }
    cols: dict[str, list[np.ndarray]] = {"state": [], "scene": [], "action": [], "ep": [], "fi": []}
    image_stats: dict[str, list[dict]] = {cam: [] for cam in source.cameras}
    episodes: list[dict[str, Any]] = []
    start = 0
    for i, ep in enumerate(source.episodes()):
        t = len(ep)
        cols["state"].append(ep.qpos)
        cols["scene"].append(ep.scene)
        cols["action"].append(ep.action)
        cols["ep"].append(np.full(t, i, dtype=np.int64))
        cols["fi"].append(np.arange(t, dtype=np.int64))
        row: dict[str, Any] = {
            "episode_index": i,
            "tasks": [source.task_text],
            "length": t,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": start,
            "dataset_to_index": start + t,
        }
        for cam, writer in videos.items():
            row[f"videos/observation.images.{cam}/chunk_index"] = 0
            row[f"videos/observation.images.{cam}/file_index"] = 0
            row[f"videos/observation.images.{cam}/from_timestamp"] = start / fps
            row[f"videos/observation.images.{cam}/to_timestamp"] = (start + t) / fps
            writer.add(ep.images[cam])
            image_stats[cam].append(feature_stats(ep.images[cam], image=True))
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        episodes.append(row)
        start += t
    video_info = {cam: w.close() for cam, w in videos.items()}
    arrays = {k: np.concatenate(v) for k, v in cols.items()}
    n = len(arrays["ep"])
    table = pa.table(
        {
            "observation.state": _vector_column(pa, arrays["state"]),
            "observation.environment_state": _vector_column(pa, arrays["scene"]),
            "action": _vector_column(pa, arrays["action"]),
            "timestamp": pa.array((arrays["fi"] / fps).astype(np.float32)),
            "frame_index": pa.array(arrays["fi"]),
            "episode_index": pa.array(arrays["ep"]),
            "index": pa.array(np.arange(n, dtype=np.int64)),
            "task_index": pa.array(np.zeros(n, dtype=np.int64)),
        }
    )
    (tmp / _DATA_FILE).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, tmp / _DATA_FILE, compression="snappy")
    return {"episodes": episodes, "arrays": arrays, "images": image_stats, "video": video_info}


def _merge_image_stats(per_episode: list[dict], counts: list[int]) -> dict[str, list]:
    """Dataset statistics of one camera from per-episode ones (quantiles: frame-weighted mean)."""
    w = np.asarray(counts, dtype=np.float64)
    w = w / w.sum()
    arr = {k: np.asarray([s[k] for s in per_episode], dtype=np.float64) for k in per_episode[0]}
    mean = np.tensordot(w, arr["mean"], axes=1)
    second = np.tensordot(w, arr["std"] ** 2 + arr["mean"] ** 2, axes=1)
    out = {
        "min": arr["min"].min(axis=0),
        "max": arr["max"].max(axis=0),
        "mean": mean,
        "std": np.sqrt(np.maximum(second - mean**2, 0.0)),
    }
    for key, _ in QUANTILES:
        out[key] = np.tensordot(w, arr[key], axes=1)
    stats = {k: v.tolist() for k, v in out.items()}
    stats["count"] = [int(sum(counts))]
    return stats


@writes_output("out", folder=False)  # one exporter per OUT (the lock lies beside it)
def export_lerobot(data: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the dataset folder ``data`` as the LeRobotDataset v3.0 folder ``out``.

    Args:
        data: a oneact-gym dataset folder (checked first).
        out: the new folder (must not exist); load it with ``LeRobotDataset(repo_id, root=out)``
            (any ``repo_id``: LeRobot reads a local ``root`` without the hub).

    Returns:
        ``out``.
    """
    pa, av = require_export_deps()
    import pyarrow.parquet as pq

    out = check_new_output(out)
    source = ExportSource.open(data)
    remove_stale_temps(out.parent, (out.name,))  # what a killed export of OUT left
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(out.name), suffix=".tmp", dir=out.parent))
    try:
        written = _write_frames(source, tmp, pa, pq, av)
        episodes, arrays = written["episodes"], written["arrays"]
        feats = _features(source)
        for cam, info in written["video"].items():
            feats[f"observation.images.{cam}"]["info"] = info
        stats = {
            "observation.state": feature_stats(arrays["state"]),
            "observation.environment_state": feature_stats(arrays["scene"]),
            "action": feature_stats(arrays["action"]),
            "timestamp": feature_stats((arrays["fi"] / source.fps)[:, None]),
            "frame_index": feature_stats(arrays["fi"][:, None]),
            "episode_index": feature_stats(arrays["ep"][:, None]),
            "index": feature_stats(np.arange(len(arrays["ep"]))[:, None]),
            "task_index": feature_stats(np.zeros((len(arrays["ep"]), 1))),
        }
        counts = [row["length"] for row in episodes]
        for cam, per_episode in written["images"].items():
            stats[f"observation.images.{cam}"] = _merge_image_stats(per_episode, counts)
        n_frames = int(sum(counts))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": source.spec.env_id,
            "total_episodes": len(episodes),
            "total_frames": n_frames,
            "total_tasks": 1,
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": source.fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": (
                "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
                if source.cameras
                else None
            ),
            "features": feats,
        }
        (tmp / "meta").mkdir(parents=True, exist_ok=True)
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=4) + "\n")
        _write_tasks(pa, pq, tmp / "meta/tasks.parquet", source.task_text)
        (tmp / _EPISODES_FILE).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes), tmp / _EPISODES_FILE)
        os.chmod(tmp, 0o777 & ~_umask())
        os.replace(tmp, out)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_disk_full(exc, out):
            raise disk_full_error(out) from exc  # one line naming OUT and the full disk
        raise
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
