"""Smoothness of the executed targets: RMS jerk, total variation, largest step, chunk-switch jump.

ACT's case for temporal ensembling is smooth motion, and users of chunked policies report
jumps at chunk boundaries; :func:`evaluate_success` records, per episode, the position part of
every executed action (the absolute end-effector target ``[x, y, z]`` [m] of the task-env
protocol; all dims of an action with fewer than three) and the steps at which the execution
rule took in a new chunk, and :func:`episode_smoothness` turns them into four numbers. With
``p_t`` the target executed at control step ``t`` (``t = 0 .. T-1``), ``dt`` the control period
[s] and ``d_t = p_{t+1} - p_t``:

- ``jerk_rms`` [m/s^3]: ``sqrt(mean_t |p_{t+3} - 3 p_{t+2} + 3 p_{t+1} - p_t|^2) / dt^3``
  (the third finite difference; NaN for ``T < 4`` or an unknown ``dt``);
- ``atv`` [m/step]: total variation per step, ``sum_t |d_t| / (T - 1)`` (NaN for ``T < 2``);
- ``max_step_m`` [m]: ``max_t |d_t|``;
- ``switch_jump_m`` [m]: mean of ``|p_s - p_{s-1}|`` over the steps ``s >= 1`` at which the rule
  took in a new chunk (NaN if none was taken after the first step). A rule that takes a chunk
  every step (the paper's temporal ensembling) has ``switch_jump_m == atv``; plain chunking's
  is the splice between the end of one chunk and the start of the next.

``|.|`` is the Euclidean norm. A mode's figure (:attr:`EvalResult.smoothness`) is the mean over
its episodes of the finite per-episode values (``max_step_m``: the mean of the per-episode
maxima). The formulas are also in ``docs/ensembling.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "SMOOTHNESS_METRICS",
    "SMOOTHNESS_MD_HEADER",
    "SMOOTHNESS_UNITS",
    "control_period_s",
    "episode_smoothness",
    "mean_smoothness",
    "smoothness_csv",
    "smoothness_markdown",
    "target_positions",
]

#: the metrics, in the order of every report's columns
SMOOTHNESS_METRICS: tuple[str, ...] = ("jerk_rms", "atv", "max_step_m", "switch_jump_m")

#: the unit of each metric, for tables
SMOOTHNESS_UNITS: dict[str, str] = {
    "jerk_rms": "m/s^3",
    "atv": "m/step",
    "max_step_m": "m",
    "switch_jump_m": "m",
}


def target_positions(action: Any) -> np.ndarray:
    """The position part of one action: its first three entries (``[x, y, z]`` [m] of the
    task-env protocol), or all of them for an action of fewer than three, as float64."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    return a[:3].copy()


def control_period_s(env: Any) -> float | None:
    """Duration of one ``step`` of ``env`` [s]: its ``control_period_s`` (the OneAct envs),
    else a gymnasium/MuJoCo-style ``dt``; ``None`` if it tells neither."""
    base = getattr(env, "unwrapped", env)
    for name in ("control_period_s", "dt"):
        value = getattr(base, name, None)
        if isinstance(value, int | float) and not isinstance(value, bool):
            if math.isfinite(value) and value > 0:
                return float(value)
    return None


def episode_smoothness(
    positions: Sequence[Any] | np.ndarray,
    period_s: float | None,
    new_chunk: Sequence[bool] | np.ndarray | None = None,
) -> dict[str, float]:
    """The four metrics of one episode (formulas in this module's docstring).

    Args:
        positions: ``(T, D)`` executed targets [m], one row per control step.
        period_s: control period [s]; ``None`` makes ``jerk_rms`` NaN.
        new_chunk: ``(T,)`` bools, true where the rule took in a new chunk at that step;
            ``None`` (an executor that does not tell) makes ``switch_jump_m`` NaN.

    Returns:
        ``{"jerk_rms", "atv", "max_step_m", "switch_jump_m"}``, floats (NaN where undefined).
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 1:
        p = p[:, None]
    if p.ndim != 2:
        raise ValueError(f"positions must be (T, D); got shape {p.shape}")
    n = p.shape[0]
    nan = math.nan
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1) if n >= 2 else np.zeros(0)
    out = {
        "jerk_rms": nan,
        "atv": float(steps.mean()) if steps.size else nan,
        "max_step_m": float(steps.max()) if steps.size else nan,
        "switch_jump_m": nan,
    }
    if n >= 4 and period_s is not None:
        third = np.diff(p, n=3, axis=0)
        rms = math.sqrt(float(np.mean(np.sum(third * third, axis=1))))
        out["jerk_rms"] = rms / period_s**3
    if new_chunk is not None:
        flags = np.asarray(new_chunk, dtype=bool).reshape(-1)
        if flags.shape[0] != n:
            raise ValueError(f"new_chunk has {flags.shape[0]} steps, positions {n}")
        at = np.flatnonzero(flags[1:])  # switch at step s = at + 1: the step d_{s-1}
        if at.size:
            out["switch_jump_m"] = float(steps[at].mean())
    return out


def mean_smoothness(per_episode: dict[str, Sequence[float]]) -> dict[str, float]:
    """Mean of the finite per-episode values of each metric (NaN where none is finite)."""
    out = {}
    for name in SMOOTHNESS_METRICS:
        v = np.asarray(per_episode.get(name, ()), dtype=np.float64)
        v = v[np.isfinite(v)]
        out[name] = float(v.mean()) if v.size else math.nan
    return out


def smoothness_csv(values: dict[str, float]) -> dict[str, str]:
    """CSV cells of a mode's metrics (SI units as named: m/s^3, m/step, m; empty for NaN)."""
    return {
        name: f"{values[name]:.6g}" if math.isfinite(values.get(name, math.nan)) else ""
        for name in SMOOTHNESS_METRICS
    }


#: the Markdown header cells of :func:`smoothness_markdown` (the steps in mm, as a person reads)
SMOOTHNESS_MD_HEADER: tuple[str, ...] = (
    "jerk_rms [m/s^3]", "atv [mm/step]", "max step [mm]", "switch jump [mm]",
)  # fmt: skip


def smoothness_markdown(values: dict[str, float]) -> list[str]:
    """Markdown cells of a mode's metrics, in :data:`SMOOTHNESS_MD_HEADER`'s units ("-": NaN)."""
    cells = []
    for name in SMOOTHNESS_METRICS:
        v = values.get(name, math.nan)
        if not math.isfinite(v):
            cells.append("-")
        else:
            cells.append(f"{v:.3g}" if name == "jerk_rms" else f"{1000 * v:.3g}")
    return cells
