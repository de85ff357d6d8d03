"""Looking at and tidying one demonstration: its summary, a picture, idle ends trimmed.

``oneact-gym demo show demo.json`` (:func:`summary`, :func:`plot_demo`) and ``oneact-gym demo
trim`` (:func:`trim_idle`). A recorded demo usually starts and ends with the operator doing
nothing (reading the key map, reaching for Enter); the warp maps sample 0 onto the live EE, so
idle samples only stretch the replay's first and last segments in time. Trimming keeps the last
still sample before the hand moves and the first still sample after it stops.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from oneact_gym._io import atomic_write
from oneact_gym.demo.value import Anchor, Demonstration

__all__ = ["idle_ends", "plot_demo", "summary", "trim_idle"]

#: how far the hand may wander [m] (tremor, drift) and the gripper change [m] and still be idle
IDLE_TOLERANCE_M = 0.002


def idle_ends(demo: Demonstration, tolerance_m: float = IDLE_TOLERANCE_M) -> tuple[int, int]:
    """``(first, last)``: the sample where motion starts and the one where it ends.

    ``first`` is the last sample still within ``tolerance_m`` of sample 0 (hand and gripper),
    ``last`` the first sample within it of the final sample; both are clamped so every anchor
    stays strictly inside ``first .. last``.
    """
    ee, grip = demo.ee_positions, demo.gripper_widths

    def moved(ref: int) -> np.ndarray:
        return (np.linalg.norm(ee - ee[ref], axis=1) > tolerance_m) | (
            np.abs(grip - grip[ref]) > tolerance_m
        )

    n = len(demo)
    away_start, away_end = moved(0), moved(n - 1)
    first = int(np.argmax(away_start)) - 1 if away_start.any() else 0
    last = n - int(np.argmax(away_end[::-1])) if away_end.any() else n - 1
    first = max(0, min(first, demo.anchors[0].index - 1))
    last = min(n - 1, max(last, demo.anchors[-1].index + 1))
    return first, last


def trim_idle(demo: Demonstration, tolerance_m: float = IDLE_TOLERANCE_M) -> Demonstration:
    """The demo without its idle start and end (see :func:`idle_ends`); times start at 0,
    anchors keep their samples, the metadata records what was cut."""
    first, last = idle_ends(demo, tolerance_m)
    keep = slice(first, last + 1)
    anchors = tuple(Anchor(a.body, a.index - first, a.position) for a in demo.anchors)
    meta = dict(demo.metadata)
    meta["trimmed"] = {
        "dropped_start": first,
        "dropped_end": len(demo) - 1 - last,
        "tolerance_m": tolerance_m,
    }
    return Demonstration(
        task=demo.task,
        ee_positions=demo.ee_positions[keep],
        gripper_widths=demo.gripper_widths[keep],
        times=demo.times[keep] - demo.times[first],
        anchors=anchors,
        end_wait_portion=demo.end_wait_portion,
        source=demo.source,
        metadata=meta,
    )


def summary(demo: Demonstration) -> str:
    """A few lines: task, length, path, gripper, anchors, idle ends."""
    ee = demo.ee_positions
    path_m = float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())
    first, last = idle_ends(demo)
    lines = [
        f"task {demo.task}: {len(demo)} samples, {demo.duration:.2f} s, hand path "
        f"{path_m:.2f} m, gripper {demo.gripper_widths.min():.3f} .. "
        f"{demo.gripper_widths.max():.3f} m",
        f"source: {demo.source or '-'}",
    ]
    for a in demo.anchors:
        t = demo.times[a.index]
        x, y, z = a.position
        gap_cm = float(np.linalg.norm(ee[a.index] - a.position)) * 100
        lines.append(
            f"anchor {a.body:<8} sample {a.index:4d} at {t:6.2f} s, body at "
            f"[{x:+.3f} {y:+.3f} {z:+.3f}] m, hand {gap_cm:.1f} cm away"
        )
    lines.append(
        f"idle: {first} samples at the start, {len(demo) - 1 - last} at the end "
        "(oneact-gym demo trim drops them)"
    )
    return "\n".join(lines)


def plot_demo(demo: Demonstration, path: str | os.PathLike) -> Path:
    """Write a PNG: the hand path in 3D and from the top (anchors marked), and the gripper
    width over time (anchor times as lines). Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ee, t = demo.ee_positions, demo.times
    fig = plt.figure(figsize=(13, 4.2))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.plot(ee[:, 0], ee[:, 1], ee[:, 2], lw=1.2)
    top = fig.add_subplot(1, 3, 2)
    top.plot(ee[:, 0], ee[:, 1], lw=1.2)
    top.plot(*ee[0, :2], "ko", ms=5, label="start")
    grip = fig.add_subplot(1, 3, 3)
    grip.plot(t, demo.gripper_widths * 1000, lw=1.2)
    for i, a in enumerate(demo.anchors):
        color = f"C{i + 1}"
        ax3.scatter(*a.position, color=color, s=30)
        top.plot(*a.position[:2], "s", color=color, ms=7, label=f"{a.body} (body)")
        top.plot(*ee[a.index, :2], "x", color=color, ms=7)
        grip.axvline(t[a.index], color=color, ls="--", lw=1, label=a.body)
    ax3.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="hand path")
    top.set(xlabel="x [m]", ylabel="y [m]", title="top view (x: hand at the anchor)")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=7)
    grip.set(xlabel="time [s]", ylabel="gripper width [mm]", title="gripper and anchors")
    grip.legend(fontsize=7)
    fig.suptitle(f"{demo.task}: {len(demo)} samples, {demo.duration:.1f} s")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    data = buf.getvalue()
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))
