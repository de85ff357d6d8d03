"""The demonstration's file formats: our JSON, and the One ACT Play authors' published JSON.

Each reader turns a parsed file into the *fields* of a demonstration: a dict of the keyword
arguments of :class:`~oneact_gym.demo.value.Demonstration` (``task``, ``ee_positions``,
``gripper_widths``, ``times``, ``anchors``, ``end_wait_portion``, ``source``, ``metadata``). The
value builds itself from those fields and validates them (``Demonstration.load``,
``from_dict``, ``from_one_act_play_json``); this module checks only the shape of each file and
never imports the value, as imitation keeps ``data/serialize.py`` apart from ``data/types.py``.

* our format (``{"format": "oneact-gym-demo", "version": 1, ...}``): :func:`fields_from_dict`
  reads it, :func:`write_demo_file` writes it;
* the published format (``{"task_name", "anchor_points", "data", ...}``):
  :func:`one_act_play_fields` reads it (:func:`is_one_act_play` detects it).

``docs/demo_format.md`` describes both, field by field. Units: metres and seconds.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._io import atomic_write_text
from oneact_gym.demo.checks import DemonstrationError, as_float_array, canonical_task, prefixed

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "OPTIONAL_KEYS",
    "PUBLISHED_KEYS",
    "REQUIRED_KEYS",
    "fields_from_dict",
    "is_one_act_play",
    "one_act_play_fields",
    "read_json",
    "write_demo_file",
]

#: ``format`` tag of our own JSON files.
FORMAT_NAME = "oneact-gym-demo"
#: Newest file version this code reads and the one it writes.
FORMAT_VERSION = 1
#: Keys every version-1 file of ours has.
REQUIRED_KEYS = ("task", "times", "ee_positions", "gripper_widths", "anchors", "end_wait_portion")
#: Keys a version-1 file of ours may have.
OPTIONAL_KEYS = ("source", "metadata")
#: Keys every published One ACT Play file has.
PUBLISHED_KEYS = ("task_name", "anchor_points", "data")


def read_json(path: Path) -> Any:
    """The parsed JSON of a demo file.

    Raises:
        FileNotFoundError: the file does not exist.
        DemonstrationError: the file is not UTF-8 text or not JSON (the message starts with the
            path).
    """
    raw = path.read_bytes()  # FileNotFoundError propagates as is
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DemonstrationError(
            f"{path}: not a demonstration file (not UTF-8 text: {exc.reason} at byte"
            f" {exc.start}); expected JSON written by Demonstration.save"
        ) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DemonstrationError(
            f"{path}: not a JSON file ({exc.msg} at line {exc.lineno} column {exc.colno});"
            " expected JSON written by Demonstration.save or the published One ACT Play format"
        ) from None


def is_one_act_play(data: Any) -> bool:
    """Whether parsed JSON is in the published format: no ``format``, has ``anchor_points`` and
    ``data``. Anything else is read as our format (whose errors then say what is wrong)."""
    return (
        isinstance(data, Mapping)
        and "format" not in data
        and all(k in data for k in ("anchor_points", "data"))
    )


# --------------------------------------------------------------------------- our format
def fields_from_dict(data: Any, *, where: str) -> dict[str, Any]:
    """The demo fields of our format's top-level object; ``where`` prefixes error messages.

    Checks the envelope (format tag, version, required and unknown keys, the anchor objects'
    keys); the fields themselves are checked when the demonstration is built from them.
    """
    if not isinstance(data, Mapping):
        raise DemonstrationError(
            f"{where}: expected a JSON object at the top level, got {type(data).__name__}"
        )
    fmt = data.get("format")
    if fmt != FORMAT_NAME:
        what = "has no 'format' key" if "format" not in data else f"has format {fmt!r}"
        raise DemonstrationError(
            f"{where}: format: the file {what}; expected 'format': {FORMAT_NAME!r} (files"
            " written by Demonstration.save) or the published One ACT Play format (keys"
            " 'task_name', 'anchor_points', 'data')"
        )
    version = data.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise DemonstrationError(f"{where}: version: expected a positive integer, got {version!r}")
    if version > FORMAT_VERSION:
        raise DemonstrationError(
            f"{where}: version: the file has version {version}, newer than the version"
            f" {FORMAT_VERSION} this oneact-gym reads; upgrade oneact-gym"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise DemonstrationError(
            f"{where}: missing key(s) {missing}; a version-{FORMAT_VERSION} file has"
            f" {list(REQUIRED_KEYS)} (and optionally {list(OPTIONAL_KEYS)})"
        )
    known = {"format", "version", *REQUIRED_KEYS, *OPTIONAL_KEYS}
    unknown = sorted(k for k in data if k not in known)
    if unknown:
        raise DemonstrationError(
            f"{where}: unknown key(s) {unknown}; a version-{FORMAT_VERSION} file has only"
            f" {sorted(known)} (check the spelling)"
        )
    anchors = data["anchors"]
    if not isinstance(anchors, list):
        raise DemonstrationError(
            f"{where}: anchors: expected a list of {{'body', 'index', 'position'}} objects"
        )
    for i, a in enumerate(anchors):
        if not isinstance(a, Mapping) or set(a) != {"body", "index", "position"}:
            raise DemonstrationError(
                f"{where}: anchors[{i}]: expected an object with keys 'body', 'index',"
                f" 'position', got {a!r}"
            )
    return {
        "task": data["task"],
        "ee_positions": data["ee_positions"],
        "gripper_widths": data["gripper_widths"],
        "times": data["times"],
        "anchors": tuple(anchors),
        "end_wait_portion": data["end_wait_portion"],
        "source": data.get("source", ""),
        "metadata": data.get("metadata", {}),
    }


def write_demo_file(path: str | os.PathLike[str], data: Mapping[str, Any]) -> Path:
    """Write our format's top-level object ``data`` to ``path``, atomically.

    One EE row and one anchor per line, so diffs stay readable; floats by their shortest
    round-trip repr, so reading the file back gives the same numbers exactly. Returns the path.
    """
    path = Path(path)
    parts = []
    for key, value in data.items():
        if key in ("ee_positions", "anchors"):
            rows = ",\n".join("    " + json.dumps(r, allow_nan=False) for r in value)
            text = "[\n" + rows + "\n  ]"
        elif key == "metadata":
            text = json.dumps(value, indent=2, sort_keys=True, allow_nan=False)
            text = text.replace("\n", "\n  ")
        else:
            text = json.dumps(value, allow_nan=False)
        parts.append(f"  {json.dumps(key)}: {text}")
    return atomic_write_text(path, "{\n" + ",\n".join(parts) + "\n}\n")


# --------------------------------------------------------------------------- published format
def one_act_play_fields(
    data: Any,
    *,
    where: str,
    file_name: str,
    time_unit_s: float = 1.0,
    end_wait_portion: float | None = None,
) -> dict[str, Any]:
    """The demo fields of a parsed published One ACT Play file.

    ``{"task_name", "end_wait_portion", "offset": [dx, dy, dz, dg],
    "anchor_points": [[body, index, [x, y, z]], ...], "data": [[t, [x, y, z], grip], ...]}``

    * ``offset`` (optional, default zeros) is added to every data row: xyz and grip [m].
      Anchor positions are body positions and are taken as they are.
    * An anchor index past the last row means "the end" and is clamped to T-1.
    * Times [s] are the ``t`` column times ``time_unit_s``; a ``t`` column that is not strictly
      increasing is replaced by times spread uniformly over ``[t_first, t_last]``, with a
      ``UserWarning`` (see ``Demonstration.from_one_act_play_json``).

    ``where`` (the path) prefixes error messages; ``file_name`` names the file in ``source``
    and ``metadata``. ``end_wait_portion`` overrides the file's value (default 0.1).
    """

    def err(msg: str) -> DemonstrationError:
        return DemonstrationError(f"{where}: {msg}")

    if not isinstance(data, Mapping):
        raise err(f"expected a JSON object at the top level, got {type(data).__name__}")
    missing = [k for k in PUBLISHED_KEYS if k not in data]
    if missing:
        raise err(
            f"missing key(s) {missing}; the published One ACT Play format has"
            f" {list(PUBLISHED_KEYS)} (and optionally 'end_wait_portion', 'offset')"
        )
    try:
        task = canonical_task(data["task_name"])
    except DemonstrationError as exc:
        raise err(str(exc).replace("task:", "task_name:", 1)) from None

    offset = data.get("offset", [0.0, 0.0, 0.0, 0.0])
    offset_arr = prefixed(where, lambda: as_float_array(offset, "offset", (4,), "[dx, dy, dz, dg]"))
    t_col, ee, grip = _published_rows(data["data"], where)
    ee = ee + offset_arr[:3]
    grip = grip + offset_arr[3]

    unit = float(time_unit_s)
    if not (math.isfinite(unit) and unit > 0):
        raise DemonstrationError(f"time_unit_s: must be positive and finite, got {time_unit_s!r}")
    times, times_from, bad = _published_times(t_col, unit)
    if bad:
        warnings.warn(
            f"{where}: the t column is not strictly increasing ({bad} repeated or backward"
            " steps); keeping every row and spacing times uniformly over the recording",
            UserWarning,
            # attributed to the caller of Demonstration.load / from_one_act_play_json
            stacklevel=3,
        )
    anchors, raw_indices = _published_anchors(data["anchor_points"], ee.shape[0], where)

    ewp = data.get("end_wait_portion", 0.1) if end_wait_portion is None else end_wait_portion
    return {
        "task": task,
        "ee_positions": ee,
        "gripper_widths": grip,
        "times": times,
        "anchors": tuple(anchors),
        "end_wait_portion": ewp,
        "source": f"one_act_play_json:{file_name}",
        "metadata": {
            "imported_from": "one_act_play_json",
            "file": file_name,
            "offset": offset_arr.tolist(),
            "anchor_indices_in_file": raw_indices,
            "times_from": times_from,
            "time_unit_s": unit,
        },
    }


def _published_rows(rows: Any, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``t`` column, (T, 3) positions [m] and (T,) grips [m] of the ``data`` rows."""
    if not isinstance(rows, list) or len(rows) < 2:
        raise DemonstrationError(
            f"{where}: data: expected a list of at least 2 rows [t, [x, y, z], grip], got"
            f" {len(rows) if isinstance(rows, list) else type(rows).__name__}"
        )
    ts, xyz, grip = [], [], []
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != 3:
            raise DemonstrationError(
                f"{where}: data[{i}]: expected a row [t, [x, y, z], grip], got {row!r}"
            )
        ts.append(row[0])
        xyz.append(row[1])
        grip.append(row[2])
    t_arr = prefixed(where, lambda: as_float_array(ts, "data[:][0] (t)", (None,), "numbers"))
    ee = prefixed(
        where,
        lambda: as_float_array(xyz, "data[:][1] (position)", (None, 3), "[x, y, z] rows, m"),
    )
    g = prefixed(where, lambda: as_float_array(grip, "data[:][2] (grip)", (None,), "widths, m"))
    return t_arr, ee, g


def _published_times(t_arr: np.ndarray, unit: float) -> tuple[np.ndarray, str, int]:
    """Sample times [s], how they were made, and the count of non-increasing ``t`` steps.

    A ``t`` column that does not strictly increase (repeated VR timestamps) keeps every row and
    spreads them uniformly over ``[t_first, t_last]`` (one unit per row if it does not increase
    at all): dropping rows would move every anchor index after them, and the published replay
    walks the rows evenly anyway.
    """
    n = t_arr.shape[0]
    if np.all(np.diff(t_arr) > 0):
        return t_arr * unit, "t column", 0
    bad = int(np.count_nonzero(np.diff(t_arr) <= 0))
    span = float(t_arr[-1] - t_arr[0])
    if span > 0:
        times = (t_arr[0] + np.arange(n) * (span / (n - 1))) * unit
    else:
        times = np.arange(n, dtype=np.float64) * unit
    times_from = f"uniform over rows (t column not strictly increasing at {bad} of {n - 1} steps)"
    return times, times_from, bad


def _published_anchors(
    points: Any, n: int, where: str
) -> tuple[list[tuple[Any, int, Any]], list[int]]:
    """``(body, index, position)`` triples (index clamped to ``n - 1``) and the file's indices."""
    if not isinstance(points, list):
        raise DemonstrationError(
            f"{where}: anchor_points: expected a list of [body_name, index, [x, y, z]]"
        )
    anchors = []
    raw_indices = []
    for i, p in enumerate(points):
        if not isinstance(p, list) or len(p) != 3:
            raise DemonstrationError(
                f"{where}: anchor_points[{i}]: expected [body_name, index, [x, y, z]], got {p!r}"
            )
        body, index, pos = p
        if isinstance(index, float) and index.is_integer():
            index = int(index)
        if isinstance(index, bool) or not isinstance(index, int):
            raise DemonstrationError(
                f"{where}: anchor_points[{i}] index: expected an integer row index, got {index!r}"
            )
        raw_indices.append(index)
        anchors.append((body, min(index, n - 1), pos))
    return anchors, raw_indices
