"""The field checks every demonstration passes, and the error they raise.

A leaf module: both the value (:mod:`oneact_gym.demo.value`) and its file formats
(:mod:`oneact_gym.demo.formats`) check fields with these helpers, and neither imports the other
through here, so the value can read its files without an import cycle.

Units: metres and seconds.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from oneact_gym.tasks import canonical_task_name

__all__ = [
    "DemonstrationError",
    "as_float_array",
    "as_index",
    "canonical_task",
    "json_copy",
    "prefixed",
]

_T = TypeVar("_T")


class DemonstrationError(ValueError):
    """A demonstration (or its file) is malformed; the message names the field and the fix."""


def as_float_array(value: Any, name: str, shape: tuple[int | None, ...], hint: str) -> np.ndarray:
    """Return a read-only float64 copy of ``value`` with ``shape`` (None = any length).

    Raises:
        DemonstrationError: not numbers, the wrong shape, or NaN / infinity; ``hint`` says what
            to pass instead.
    """
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise DemonstrationError(
            f"{name}: cannot be read as an array of numbers ({exc}); pass {hint}"
        ) from None
    if arr.dtype.kind not in "iuf":
        raise DemonstrationError(
            f"{name}: expected real numbers, got dtype {arr.dtype}; pass {hint}"
        )
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=False)
    ):
        want_txt = "(" + ", ".join("T" if w is None else str(w) for w in shape) + ")"
        if len(shape) == 1:
            want_txt = want_txt[:-1] + ",)"
        raise DemonstrationError(f"{name}: expected shape {want_txt}, got {arr.shape}; pass {hint}")
    out = np.array(arr, dtype=np.float64, copy=True)
    bad = ~np.isfinite(out)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise DemonstrationError(
            f"{name}: contains NaN or infinity (first at index {tuple(int(i) for i in where)});"
            " replace or drop those samples"
        )
    out.flags.writeable = False
    return out


def as_index(value: Any, name: str) -> int:
    """``value`` as a sample index; booleans and floats are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise DemonstrationError(
            f"{name}: expected an integer sample index, got {value!r}; pass an int"
        )
    return int(value)


def json_copy(value: Any, name: str) -> Any:
    """A deep copy through JSON: proves ``value`` is JSON-serialisable and unaliases it."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(
            f"{name}: must be JSON-serialisable (str, numbers, lists, dicts; no NaN): {exc}"
        ) from None


def canonical_task(name: Any) -> str:
    """The registered task name for ``name`` ("pick-and-place" -> "pick_and_place").

    Reads :mod:`oneact_gym.tasks`, so a task registered there is a valid demo task.

    Raises:
        DemonstrationError: not a string or not a registered task (the message lists them).
    """
    try:
        return canonical_task_name(name)
    except ValueError as exc:
        raise DemonstrationError(str(exc)) from None


def prefixed(where: str, fn: Callable[[], _T]) -> _T:
    """``fn()``, with ``where: `` put in front of any :class:`DemonstrationError` it raises."""
    try:
        return fn()
    except DemonstrationError as exc:
        raise DemonstrationError(f"{where}: {exc}") from exc
