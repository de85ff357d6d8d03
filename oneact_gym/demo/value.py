"""The demonstration: one recorded human demo as a frozen, validated value.

A :class:`Demonstration` holds what the operator did (end-effector positions and gripper widths
over time) and where the scene's bodies were when the hand reached them (the *anchors*). The warp
(:mod:`oneact_gym.augment.warp`) cuts the demo at the anchors and maps each piece onto a new scene.
The
anchor bodies of each task come from the task registry (:attr:`oneact_gym.tasks.TaskSpec.anchors`).

Two file formats are read (see ``docs/demo_format.md`` for both, field by field); their readers
live in :mod:`oneact_gym.demo.formats`, apart from the value:

* our own JSON (``{"format": "oneact-gym-demo", "version": 1, ...}``), written by
  :meth:`Demonstration.save`;
* the One ACT Play authors' published JSON (``{"task_name", "anchor_points", "data", ...}``),
  read by :meth:`Demonstration.from_one_act_play_json` (and detected by
  :meth:`Demonstration.load`).

Units: metres and seconds throughout.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym.demo.checks import (
    DemonstrationError,
    as_float_array,
    as_index,
    canonical_task,
    json_copy,
    prefixed,
)
from oneact_gym.demo.formats import (
    FORMAT_NAME,
    FORMAT_VERSION,
    fields_from_dict,
    is_one_act_play,
    one_act_play_fields,
    read_json,
    write_demo_file,
)
from oneact_gym.tasks import TASKS, get_task, task_names

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_GRIPPER_WIDTH_M",
    "MIN_SEGMENT_LENGTH_M",
    "MAX_END_WAIT_PORTION",
    "Anchor",
    "Demonstration",
    "DemonstrationError",
    "bundled_demo",
]

#: Largest accepted gripper width [m] (the Panda opens to 0.08 m; a little slack for VR data).
MAX_GRIPPER_WIDTH_M = 0.1
#: Shortest recorded segment [m]: the warp divides by a segment's length to get its scale.
MIN_SEGMENT_LENGTH_M = 1e-6
#: Largest accepted ``end_wait_portion`` (at least 10 % of a replay must move).
MAX_END_WAIT_PORTION = 0.9


# --------------------------------------------------------------------------- Anchor
@dataclass(frozen=True, eq=False)
class Anchor:
    """The moment the hand reaches a body.

    Attributes:
        body: body name, one of the task's anchors (:attr:`oneact_gym.tasks.TaskSpec.anchors`).
        index: sample index at which the hand reaches the body (1 .. T-1).
        position: recorded position [m] of the body, shape (3,), read-only float64.
    """

    body: str
    index: int
    position: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.body, str) or not self.body:
            raise DemonstrationError(
                f"Anchor.body: expected a non-empty body name, got {self.body!r}"
            )
        object.__setattr__(self, "index", as_index(self.index, f"Anchor({self.body!r}).index"))
        object.__setattr__(
            self,
            "position",
            as_float_array(
                self.position, f"Anchor({self.body!r}).position", (3,), "[x, y, z] in metres"
            ),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Anchor):
            return NotImplemented
        return (
            self.body == other.body
            and self.index == other.index
            and np.array_equal(self.position, other.position)
        )

    def __hash__(self) -> int:
        return hash((self.body, self.index, self.position.tobytes()))

    def __repr__(self) -> str:
        pos = ", ".join(f"{v:.4f}" for v in self.position)
        return f"Anchor({self.body!r}, index={self.index}, position=[{pos}])"

    def to_json(self) -> dict[str, Any]:
        """``{"body", "index", "position"}`` as written in our file format."""
        return {"body": self.body, "index": self.index, "position": self.position.tolist()}


def _as_anchor(value: Any, i: int) -> Anchor:
    """Accept an :class:`Anchor`, a ``(body, index, position)`` triple or a mapping."""
    if isinstance(value, Anchor):
        return value
    try:
        if isinstance(value, Mapping):
            return Anchor(value["body"], value["index"], value["position"])
        body, index, position = value
    except (KeyError, TypeError, ValueError):
        raise DemonstrationError(
            f"anchors[{i}]: expected an Anchor, a (body, index, [x, y, z]) triple or"
            f" {{'body', 'index', 'position'}}, got {value!r}"
        ) from None
    return Anchor(body, index, position)


# --------------------------------------------------------------------------- Demonstration
@dataclass(frozen=True, eq=False)
class Demonstration:
    """One recorded demonstration: what the hand did and where the bodies were.

    Attributes:
        task: a registered task name (:func:`oneact_gym.tasks.task_names`): "push",
            "pick_and_place", "stack" or one added with :func:`~oneact_gym.tasks.register_task`.
        ee_positions: (T, 3) end-effector positions [m], read-only float64.
        gripper_widths: (T,) gripper opening [m], 0.08 open .. 0 closed, in [0, 0.1].
        times: (T,) sample times [s], strictly increasing (see :meth:`from_arrays` for a
            sample rate instead).
        anchors: one :class:`Anchor` per body of ``get_task(task).anchors``, in that order, with
            strictly increasing indices in 1 .. T-1.
        end_wait_portion: final fraction of a replay (0 .. 0.9) that holds the last point.
        source: free text saying where the demo came from ("scripted operator",
            "one_act_play_json:push.json", ...).
        metadata: JSON-serialisable extras (stored as a private deep copy; do not mutate it).

    Segments: segment 0 runs from sample 0 (mapped at replay onto the live EE position) to
    anchor 0; segment i from anchor i-1 to anchor i; samples after the last anchor belong to the
    last segment. Sample ``anchors[i].index`` belongs to segment i (the one that ends there).

    Raises:
        DemonstrationError: (a ValueError) on any malformed field, naming it and the fix.
    """

    task: str
    ee_positions: np.ndarray
    gripper_widths: np.ndarray
    times: np.ndarray
    anchors: tuple[Anchor, ...]
    end_wait_portion: float = 0.1
    source: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        if not isinstance(self.task, str) or self.task not in TASKS:
            hint = ""
            if isinstance(self.task, str):
                try:
                    hint = f" (did you mean {canonical_task(self.task)!r}?)"
                except DemonstrationError:
                    pass
            raise DemonstrationError(
                f"task: unknown task {self.task!r}{hint}; use one of {task_names()}"
            )
        set_ = object.__setattr__
        ee = as_float_array(
            self.ee_positions, "ee_positions", (None, 3), "one [x, y, z] row per sample, metres"
        )
        grip = as_float_array(
            self.gripper_widths, "gripper_widths", (None,), "one width per sample, metres"
        )
        times = as_float_array(self.times, "times", (None,), "one time per sample, seconds")
        n = ee.shape[0]
        if n < 2:
            raise DemonstrationError(
                f"ee_positions: a demonstration needs at least 2 samples, got {n}; record a"
                " longer demo"
            )
        if grip.shape[0] != n or times.shape[0] != n:
            raise DemonstrationError(
                f"gripper_widths/times: lengths disagree with ee_positions ({n} samples):"
                f" gripper_widths has {grip.shape[0]}, times has {times.shape[0]}; pass one"
                " entry per sample"
            )
        steps = np.diff(times)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise DemonstrationError(
                f"times: must be strictly increasing, but times[{i + 1}] = {times[i + 1]!r}"
                f" <= times[{i}] = {times[i]!r}; drop repeated samples or build with"
                " Demonstration.from_arrays(..., sample_rate_hz=...)"
            )
        if np.any(grip < 0) or np.any(grip > MAX_GRIPPER_WIDTH_M):
            i = int(np.argmax((grip < 0) | (grip > MAX_GRIPPER_WIDTH_M)))
            raise DemonstrationError(
                f"gripper_widths: widths must lie in [0, {MAX_GRIPPER_WIDTH_M}] m, but"
                f" gripper_widths[{i}] = {grip[i]!r}; pass the finger opening in metres"
                " (0.08 open, 0 closed)"
            )
        set_(self, "ee_positions", ee)
        set_(self, "gripper_widths", grip)
        set_(self, "times", times)

        ewp = self.end_wait_portion
        if isinstance(ewp, bool) or not isinstance(ewp, (int, float, np.floating, np.integer)):
            raise DemonstrationError(
                f"end_wait_portion: expected a number, got {ewp!r}; pass a fraction like 0.1"
            )
        ewp = float(ewp)
        if not (0.0 <= ewp <= MAX_END_WAIT_PORTION):
            raise DemonstrationError(
                f"end_wait_portion: must lie in [0, {MAX_END_WAIT_PORTION}], got {ewp!r}; it is"
                " the final fraction of the replay that holds the last point (e.g. 0.1)"
            )
        set_(self, "end_wait_portion", ewp)

        if isinstance(self.anchors, (str, bytes)) or not isinstance(self.anchors, Sequence):
            raise DemonstrationError(
                f"anchors: expected a sequence of Anchor, got {type(self.anchors).__name__}"
            )
        anchors = tuple(_as_anchor(a, i) for i, a in enumerate(self.anchors))
        self._check_anchors(anchors, n)
        set_(self, "anchors", anchors)
        self._check_segments(ee, anchors)

        if not isinstance(self.source, str):
            raise DemonstrationError(
                f"source: expected a string, got {self.source!r}; pass free text such as"
                " 'scripted operator'"
            )
        if not isinstance(self.metadata, Mapping):
            raise DemonstrationError(
                f"metadata: expected a dict, got {type(self.metadata).__name__}; pass a"
                " JSON-serialisable dict"
            )
        set_(self, "metadata", json_copy(dict(self.metadata), "metadata"))

    def _check_anchors(self, anchors: tuple[Anchor, ...], n: int) -> None:
        want = TASKS[self.task].anchors
        names = tuple(a.body for a in anchors)
        fix = f"task {self.task!r} needs anchors {want}, in that order"
        unknown = [b for b in names if b not in want]
        if unknown:
            raise DemonstrationError(
                f"anchors: unknown body {unknown[0]!r} for task {self.task!r}; {fix}"
            )
        missing = [b for b in want if b not in names]
        if missing:
            raise DemonstrationError(f"anchors: missing body {missing[0]!r}; {fix}")
        if len(names) != len(want):
            extra = next(b for b in names if names.count(b) > 1)
            raise DemonstrationError(f"anchors: body {extra!r} appears more than once; {fix}")
        if names != want:
            raise DemonstrationError(f"anchors: bodies in the wrong order {names}; {fix}")
        for i, a in enumerate(anchors):
            if not 1 <= a.index <= n - 1:
                raise DemonstrationError(
                    f"anchors[{i}] ({a.body!r}).index: {a.index} is out of range; it must lie in"
                    f" 1 .. T-1 = {n - 1} (the sample where the hand reaches the body)"
                )
            if i and a.index <= anchors[i - 1].index:
                raise DemonstrationError(
                    f"anchors: indices must be strictly increasing, but {a.body!r} is at"
                    f" {a.index} <= {anchors[i - 1].body!r} at {anchors[i - 1].index}; the hand"
                    " reaches the bodies one after the other"
                )

    @staticmethod
    def _check_segments(ee: np.ndarray, anchors: tuple[Anchor, ...]) -> None:
        start, start_body = ee[0], "ee (ee_positions[0])"
        for i, a in enumerate(anchors):
            length = float(np.linalg.norm(a.position - start))
            if length < MIN_SEGMENT_LENGTH_M:
                raise DemonstrationError(
                    f"anchors[{i}] ({a.body!r}).position: segment {i} from {start_body} to"
                    f" {a.body!r} has length {length:.3g} m < {MIN_SEGMENT_LENGTH_M} m, which"
                    " the warp cannot scale; record the bodies at distinct positions"
                )
            start, start_body = a.position, repr(a.body)

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_arrays(
        cls,
        task: str,
        ee_positions: Any,
        gripper_widths: Any,
        anchors: Sequence[Anchor | tuple[str, int, Any] | Mapping[str, Any]],
        *,
        times: Any | None = None,
        sample_rate_hz: float | None = None,
        start_time_s: float = 0.0,
        end_wait_portion: float = 0.1,
        source: str = "",
        metadata: Mapping[str, Any] | None = None,
    ) -> Demonstration:
        """Build a demo from arrays, with either ``times`` [s] or a ``sample_rate_hz`` [Hz].

        With ``sample_rate_hz``, sample i is at ``start_time_s + i / sample_rate_hz`` seconds.
        ``task`` may be spelt "pick-and-place". Anchors may be :class:`Anchor` or
        ``(body, index, [x, y, z])`` triples.
        """
        if (times is None) == (sample_rate_hz is None):
            raise DemonstrationError(
                "times/sample_rate_hz: pass exactly one of them (times in seconds per sample,"
                " or a sample rate in Hz)"
            )
        if times is None:
            rate = float(sample_rate_hz)  # type: ignore[arg-type]
            if not (math.isfinite(rate) and rate > 0):
                raise DemonstrationError(
                    f"sample_rate_hz: must be a positive finite number, got {sample_rate_hz!r}"
                )
            try:
                n = len(ee_positions)
            except TypeError:
                n = 0  # the constructor explains what ee_positions should be
            times = float(start_time_s) + np.arange(n, dtype=np.float64) / rate
        return cls(
            task=canonical_task(task),
            ee_positions=ee_positions,
            gripper_widths=gripper_widths,
            times=times,
            anchors=tuple(anchors),
            end_wait_portion=end_wait_portion,
            source=source,
            metadata=dict(metadata or {}),
        )

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        """Number of samples T."""
        return int(self.ee_positions.shape[0])

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.times[-1] - self.times[0])

    def segments(self) -> list[tuple[int, int, str, str]]:
        """``(start_index, end_index, start_body, end_body)`` per segment.

        Segment 0 starts at sample 0 on body "ee" (the live EE at reset); segment i runs from
        anchor i-1 to anchor i. Samples after the last anchor also use the last segment.
        """
        out: list[tuple[int, int, str, str]] = []
        start, body = 0, "ee"
        for a in self.anchors:
            out.append((start, a.index, body, a.body))
            start, body = a.index, a.body
        return out

    def segment_ids(self) -> np.ndarray:
        """(T,) int: the segment each sample belongs to (the sample at an anchor ends a segment).

        Sample 0 .. anchors[0].index -> 0; anchors[i-1].index + 1 .. anchors[i].index -> i; any
        sample after the last anchor -> the last segment.
        """
        ends = np.array([a.index for a in self.anchors[:-1]], dtype=np.int64)
        return np.searchsorted(ends, np.arange(len(self)), side="left").astype(np.int64)

    def recorded_positions(self) -> dict[str, np.ndarray]:
        """Recorded positions [m] keyed like ``env.unwrapped.body_positions()``.

        ``"ee"`` is the first recorded EE sample; each anchor body maps to its recorded position.
        Passing this to :func:`oneact_gym.augment.warp.warp_demo` reproduces the demo unchanged.
        """
        out = {"ee": self.ee_positions[0].copy()}
        for a in self.anchors:
            out[a.body] = a.position.copy()
        return out

    # ------------------------------------------------------------------ identity
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Demonstration):
            return NotImplemented
        return (
            self.task == other.task
            and np.array_equal(self.ee_positions, other.ee_positions)
            and np.array_equal(self.gripper_widths, other.gripper_widths)
            and np.array_equal(self.times, other.times)
            and self.anchors == other.anchors
            and self.end_wait_portion == other.end_wait_portion
            and self.source == other.source
            and self.metadata == other.metadata
        )

    def __hash__(self) -> int:
        return hash(self.hash())

    def __repr__(self) -> str:
        anchors = ", ".join(f"{a.body}@{a.index}" for a in self.anchors)
        return (
            f"Demonstration(task={self.task!r}, T={len(self)}, duration={self.duration:.3f} s,"
            f" anchors=[{anchors}], end_wait_portion={self.end_wait_portion},"
            f" source={self.source!r})"
        )

    def hash(self) -> str:
        """Stable sha256 hex digest of what a replay uses.

        Covers task, times, EE positions, gripper widths, anchors and end_wait_portion, exactly
        (floats by their shortest round-trip repr). ``source`` and ``metadata`` are left out, so
        the same recording imported from two paths hashes the same.
        """
        skip = ("format", "version", "source", "metadata")
        content = {k: v for k, v in self.to_dict().items() if k not in skip}
        content["hash"] = "oneact-gym-demo-content/1"
        text = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    # ------------------------------------------------------------------ our file format

    # ------------------------------------------------------------------ our file format
    def to_dict(self) -> dict[str, Any]:
        """The demo as our JSON format's top-level object."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "task": self.task,
            "times": self.times.tolist(),
            "ee_positions": self.ee_positions.tolist(),
            "gripper_widths": self.gripper_widths.tolist(),
            "anchors": [a.to_json() for a in self.anchors],
            "end_wait_portion": self.end_wait_portion,
            "source": self.source,
            "metadata": json.loads(json.dumps(self.metadata)),
        }

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "demonstration") -> Demonstration:
        """Parse our JSON format's top-level object; ``where`` prefixes error messages."""
        fields = fields_from_dict(data, where=where)
        return prefixed(where, lambda: cls(**fields))

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the demo in our JSON format, atomically (temp file + ``os.replace``).

        Returns the path written. One EE row and one anchor per line, so diffs stay readable.
        """
        return write_demo_file(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Demonstration:
        """Read a demo file: our format, or the published One ACT Play format (auto-detected).

        Raises:
            FileNotFoundError: the file does not exist.
            DemonstrationError: the file is not JSON, has a wrong or missing ``format``, a newer
                ``version``, missing keys or a malformed field; the message starts with the path.
        """
        path = Path(path)
        data = read_json(path)
        if is_one_act_play(data):
            fields = one_act_play_fields(data, where=str(path), file_name=path.name)
            return prefixed(str(path), lambda: cls(**fields))
        return cls.from_dict(data, where=str(path))

    # ------------------------------------------------------------------ published format
    @classmethod
    def from_one_act_play_json(
        cls,
        path: str | os.PathLike[str],
        *,
        time_unit_s: float = 1.0,
        end_wait_portion: float | None = None,
    ) -> Demonstration:
        """Import the One ACT Play authors' published demo JSON.

        ``{"task_name", "end_wait_portion", "offset": [dx, dy, dz, dg],
        "anchor_points": [[body, index, [x, y, z]], ...], "data": [[t, [x, y, z], grip], ...]}``
        (read by :func:`oneact_gym.demo.formats.one_act_play_fields`).

        * ``offset`` (optional, default zeros) is added to every data row: xyz and grip.
          Anchor positions are body positions and are taken as they are.
        * An anchor index past the last row means "the end" and is clamped to T-1.
        * ``grip`` is the gripper width in metres.
        * Times are the ``t`` column times ``time_unit_s`` (the published recorder wrote the VR
          sample counter there, so by default one unit = one "second"; a replay only uses the
          relative spacing). If ``t`` is not strictly increasing (repeated VR timestamps), all
          rows are kept and spread uniformly over ``[t_first, t_last]`` instead, with a
          warning: this keeps every anchor index valid and matches the published replay, which
          walks the rows evenly.

        ``end_wait_portion`` overrides the file's value (default 0.1 when the file has none).
        The source is ``"one_act_play_json:<file name>"``; ``metadata`` records the offset, the
        original anchor indices and how times were made.

        Raises:
            FileNotFoundError: the file does not exist.
            DemonstrationError: the file is not JSON, lacks a published key or has a malformed
                field; the message starts with the path.
        """
        path = Path(path)
        fields = one_act_play_fields(
            read_json(path),
            where=str(path),
            file_name=path.name,
            time_unit_s=time_unit_s,
            end_wait_portion=end_wait_portion,
        )
        return prefixed(str(path), lambda: cls(**fields))


# --------------------------------------------------------------------------- bundled demos
def bundled_demo(task: str) -> Demonstration:
    """The demonstration shipped with the package for ``task``.

    Loaded from ``oneact_gym/demo/bundled/<TaskSpec.bundled_demo>`` with :mod:`importlib.resources`.
    Accepts any registered task name, spelt "pick_and_place" or "pick-and-place".

    Raises:
        ValueError: unknown task name (the message lists the valid ones), or a task that ships
            no demonstration (its ``TaskSpec.bundled_demo`` is None).
        FileNotFoundError: the package has no such file (the bundled demos are not recorded
            yet, or the install dropped the package data).
    """
    if not isinstance(task, str):
        raise ValueError(f"bundled_demo: task must be a string, one of {task_names()}")
    try:
        spec = get_task(task)
    except ValueError:
        raise ValueError(
            f"bundled_demo: unknown task {task!r}; use one of {task_names()}"
        ) from None
    if spec.bundled_demo is None:
        raise ValueError(
            f"bundled_demo: task {spec.name!r} ships no demonstration (TaskSpec.bundled_demo is"
            " None); load your own with Demonstration.load(path) (CLI: --demo FILE)"
        )
    ref = resources.files("oneact_gym.demo").joinpath("bundled", spec.bundled_demo)
    if not ref.is_file():
        raise FileNotFoundError(
            f"bundled demonstration oneact_gym/demo/bundled/{spec.bundled_demo} is not in "
            "this install; record it (Demonstration.save) into oneact_gym/demo/bundled/, or "
            "load your own file with Demonstration.load(path)"
        )
    with resources.as_file(ref) as p:
        return Demonstration.load(p)
