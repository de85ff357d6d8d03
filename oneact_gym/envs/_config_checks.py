"""Typed, finite, in-range checks for the fields of the hardware config dataclasses.

Each check returns the value in its canonical type or raises ``ValueError`` on one line that
names the field, the value it got and the range it allows
(``robot.nullspace_stiffness must be a number in [0, 50] Nm/rad, got nan``). A bool is not a
number here (TOML's ``true`` would otherwise pass as 1), nor is a string of digits.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["PANDA_JOINT_HIGH", "PANDA_JOINT_LOW", "PANDA_REACH_M", "check_number", "check_vector"]

#: Franka Emika Panda (FER) joint position limits [rad], from Franka's published robot
#: specifications ("Limits for Panda": q_min / q_max of joints 1..7).
PANDA_JOINT_LOW = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
PANDA_JOINT_HIGH = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
#: The Panda's published maximum reach [m].
PANDA_REACH_M = 0.855


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _range_text(low: float, high: float, low_open: bool, unit: str) -> str:
    text = f"{'(' if low_open else '['}{low:g}, {high:g}]"
    return f"{text} {unit}" if unit else text


def check_number(
    name: str,
    value: Any,
    low: float,
    high: float,
    *,
    unit: str = "",
    low_open: bool = False,
    integer: bool = False,
) -> Any:
    """``value`` as a float (an int with ``integer=True``) if it is a finite number in
    ``[low, high]`` (``(low, high]`` with ``low_open``), else ``ValueError`` naming ``name``."""
    what = "an integer" if integer else "a number"
    allowed = _range_text(low, high, low_open, unit)
    ok_type = (
        isinstance(value, (numbers.Integral)) and not isinstance(value, (bool, np.bool_))
        if integer
        else _is_number(value)
    )
    if not ok_type:
        raise ValueError(f"{name} must be {what} in {allowed}, got {value!r}")
    v = int(value) if integer else float(value)
    inside = math.isfinite(v) and (low < v if low_open else low <= v) and v <= high
    if not inside:
        raise ValueError(f"{name} must be {what} in {allowed}, got {value!r}")
    return v


def check_vector(
    name: str,
    value: Any,
    n: int,
    low: float | Sequence[float] = -math.inf,
    high: float | Sequence[float] = math.inf,
    *,
    unit: str = "",
    limit_name: str = "",
) -> tuple[float, ...]:
    """``value`` as ``n`` floats, each a finite number in ``[low[i], high[i]]``.

    Raises:
        ValueError: not a sequence of ``n`` numbers (a bool or a string is not one), or an
            element outside its range: the message names ``name[i]``, the value and the range
            (and ``limit_name``, what the range is, where given).
    """
    if isinstance(value, np.ndarray):
        items = list(value.reshape(-1)) if value.dtype.kind in "iuf" else [value]
    elif isinstance(value, (list, tuple)):
        items = list(value)
    else:
        items = [value]
    if len(items) != n or not all(_is_number(v) for v in items):
        raise ValueError(f"{name} must be a list of {n} numbers [{unit or '-'}], got {value!r}")
    lows = [float(low)] * n if isinstance(low, numbers.Real) else [float(v) for v in low]
    highs = [float(high)] * n if isinstance(high, numbers.Real) else [float(v) for v in high]
    out = tuple(float(v) for v in items)
    for i, v in enumerate(out):
        if not (math.isfinite(v) and lows[i] <= v <= highs[i]):
            allowed = (
                "finite"
                if math.isinf(lows[i]) and math.isinf(highs[i])
                else (f"in {_range_text(lows[i], highs[i], False, unit)}")
            )
            where = f" ({limit_name})" if limit_name else ""
            raise ValueError(f"{name}[{i}] must be {allowed}{where}, got {items[i]!r}")
    return out
