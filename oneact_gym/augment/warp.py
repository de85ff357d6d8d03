"""The warp: map a recorded demo onto a new scene, one similarity transform per segment.

For one segment with recorded start/end ``r_s``, ``r_g`` and new start/end ``g_s``, ``g_g``
(paper, Eqs. 1-4; see ``docs/demo_format.md`` for the equations)::

    T = [s I, t; 0, 1] @ [R, 0; 0, 1],   s = |g_g - g_s| / |r_g - r_s|,   t = g_s - s R r_s

``R`` turns the recorded direction onto the new one while keeping world "up": the rotated z
axis, projected on the plane normal to the new direction, points like world z projected on that
plane. The paper prints ``t = g_s - R r_s``, which only holds for ``s = 1``; we use the text's
meaning (the recorded start lands on the new start), as the published code does.

Then :func:`warp_demo` warps a whole :class:`~oneact_gym.demo.value.Demonstration` piecewise
onto live body positions, and :func:`resample_plan` turns the warped waypoints into the replay
plan: one absolute ``[x, y, z, width]`` target per control step.

Units: metres and seconds.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Literal, overload

import numpy as np
from scipy.interpolate import UnivariateSpline

from oneact_gym.demo.value import MIN_SEGMENT_LENGTH_M, Demonstration
from oneact_gym.tasks import get_task

__all__ = [
    "VERTICAL_TOL",
    "DEFAULT_SMOOTHING_M",
    "GRIPPER_OPEN_M",
    "rotation_keeping_up",
    "warp_matrix",
    "apply_transform",
    "segment_transforms",
    "push_reach",
    "push_warp_points",
    "warp_demo",
    "resample_plan",
]

#: A direction whose horizontal part is at most this (sine of its angle to the vertical) is
#: treated as vertical: there the "keep up" constraint leaves the yaw undefined.
VERTICAL_TOL = 1e-9
#: Default spline smoothing of :func:`resample_plan`: the RMS distance [m] the fit may keep
#: from the samples. 1 mm removes VR hand tremor of about that size and keeps the path's shape.
DEFAULT_SMOOTHING_M = 1e-3
#: Fully open Panda gripper [m]; replay plans clip widths to [0, GRIPPER_OPEN_M].
GRIPPER_OPEN_M = 0.08

_Z = np.array([0.0, 0.0, 1.0])
_END_WEIGHT = 100.0


# --------------------------------------------------------------------------- one segment
def _vec3(v: object, name: str) -> np.ndarray:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected an [x, y, z] position in metres, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or infinity: {arr.tolist()}")
    return arr


def _frame(d: np.ndarray) -> np.ndarray:
    """Orthonormal frame [d, h, u] (columns): h = z x d (horizontal), u = d x h (the part of
    world z orthogonal to d, normalised). ``d`` must be a unit vector that is not vertical."""
    h = np.cross(_Z, d)
    h /= np.linalg.norm(h)
    u = np.cross(d, h)
    return np.column_stack([d, h, u])


def _is_vertical(d: np.ndarray) -> bool:
    return math.hypot(d[0], d[1]) <= VERTICAL_TOL


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest-angle rotation taking unit vector ``a`` onto unit vector ``b`` (Rodrigues).

    Only called when ``a`` or ``b`` is vertical, so an anti-parallel pair is (up, down), up to
    the tolerance: then any half turn about an axis normal to ``a`` is minimal and we take the
    one about (the part normal to ``a`` of) world x.
    """
    axis = np.cross(a, b)
    sin = float(np.linalg.norm(axis))
    cos = float(np.dot(a, b))
    if sin == 0.0:  # exactly (anti-)parallel; any sin > 0 gives a well-defined axis below
        if cos > 0:
            return np.eye(3)
        # a half turn about the part of world x normal to ``a``: about world x itself for
        # (up, down), and still exact for a pair tilted off the vertical within the tolerance
        k = np.array([1.0, 0.0, 0.0]) - a[0] * a
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / sin
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    angle = math.atan2(sin, cos)
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def rotation_keeping_up(rec_dir: np.ndarray, new_dir: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) turning ``rec_dir`` onto ``new_dir`` while keeping world up (Eq. 2).

    With both directions non-vertical, ``R = F_new @ F_rec.T`` where ``F(d) = [d, h, u]``,
    ``h = normalize(z x d)``, ``u = d x h``: R sends the recorded direction onto the new one and
    the recorded "up within the normal plane" ``u_rec`` onto ``u_new``, which is exactly the
    constraint (and makes R unique). An anti-parallel horizontal pair becomes a half turn about
    the vertical.

    If either direction is vertical (within :data:`VERTICAL_TOL`), the constraint does not fix
    the turn about the vertical; we take the smallest rotation between the two directions (the
    identity when both point the same way vertically, a half turn about world x for up vs
    down). Inputs need not be unit length; they must be non-zero.
    """
    a = np.asarray(rec_dir, dtype=np.float64)
    b = np.asarray(new_dir, dtype=np.float64)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0.0 or nb == 0.0:
        raise ValueError("rotation_keeping_up: directions must be non-zero vectors")
    a, b = a / na, b / nb
    if _is_vertical(a) or _is_vertical(b):
        return _minimal_rotation(a, b)
    return _frame(b) @ _frame(a).T


def warp_matrix(
    rec_start: np.ndarray,
    rec_end: np.ndarray,
    new_start: np.ndarray,
    new_end: np.ndarray,
) -> np.ndarray:
    """Homogeneous transform (4, 4) mapping the recorded segment onto the new one.

    ``T = [[s R, t], [0, 1]]`` with ``R = rotation_keeping_up(rec_end - rec_start,
    new_end - new_start)``, ``s = |new_end - new_start| / |rec_end - rec_start|`` and
    ``t = new_start - s R rec_start``. So ``T`` sends ``rec_start`` to ``new_start`` and
    ``rec_end`` to ``new_end`` exactly (up to rounding), with a uniform scale and ``det R = +1``.

    Args:
        rec_start, rec_end: recorded segment start and end [m], shape (3,).
        new_start, new_end: where they must land [m], shape (3,).

    Raises:
        ValueError: a non-finite or wrongly shaped input, or a recorded / new segment shorter
            than :data:`~oneact_gym.demo.value.MIN_SEGMENT_LENGTH_M` (the message says which).
    """
    r_s, r_g = _vec3(rec_start, "rec_start"), _vec3(rec_end, "rec_end")
    g_s, g_g = _vec3(new_start, "new_start"), _vec3(new_end, "new_end")
    r_d, g_d = r_g - r_s, g_g - g_s
    r_len, g_len = float(np.linalg.norm(r_d)), float(np.linalg.norm(g_d))
    if r_len < MIN_SEGMENT_LENGTH_M:
        raise ValueError(
            f"warp_matrix: the recorded segment (rec_start -> rec_end) has length {r_len:.3g} m"
            f" < {MIN_SEGMENT_LENGTH_M} m; its direction and scale are undefined"
        )
    if g_len < MIN_SEGMENT_LENGTH_M:
        raise ValueError(
            f"warp_matrix: the new segment (new_start -> new_end) has length {g_len:.3g} m"
            f" < {MIN_SEGMENT_LENGTH_M} m; the live bodies coincide, so the scene cannot be warped"
        )
    rot = rotation_keeping_up(r_d, g_d)
    s = g_len / r_len
    out = np.eye(4)
    out[:3, :3] = s * rot
    out[:3, 3] = g_s - s * (rot @ r_s)
    return out


def apply_transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) homogeneous transform to points [m] of shape (..., 3)."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ matrix[:3, :3].T + matrix[:3, 3]


def push_warp_points(
    rec_start: np.ndarray,
    rec_end: np.ndarray,
    new_start: np.ndarray,
    new_end: np.ndarray,
    points: np.ndarray,
    reach: float | None = None,
) -> np.ndarray:
    """Warp a push segment's points [m] (N, 3): turned rigidly, stretched along the push only.

    The paper's uniform scale ``s`` also scales what must keep its size in a push: the hand's
    contact offset ``c`` behind the block (the block then stops ``(1 - s) c`` off the goal) and
    its heights over the table. Here, in the frame of the recorded direction ``d``, a point's
    coordinate ``x = (p - rec_start) . d`` is stretched by ``x' = x (L + D) / L`` on
    ``0 <= x <= L`` and shifted by ``D`` beyond, where ``L`` is ``reach`` (default: the
    furthest the points reach along ``d``, :func:`push_reach`) and
    ``D = |new_end - new_start| - |rec_end - rec_start|``. Points behind the start (``x < 0``:
    backing off behind the block) and every offset across ``d`` keep their recorded size. Then
    the segment is turned by :func:`rotation_keeping_up` and moved so that ``rec_start`` lands
    on ``new_start``. So a hand that ends ``c`` short of ``rec_end`` ends ``c`` short of
    ``new_end``; ``rec_end`` itself lands on ``new_end`` when ``L <= |rec_end - rec_start|``.
    A push shorter than the recorded contact offset (``L + D <= 0``) keeps the hand at the
    start (the replay then fails its success check rather than raising).

    Raises:
        ValueError: as :func:`warp_matrix` (short or degenerate segments, bad inputs).
    """
    warp_matrix(rec_start, rec_end, new_start, new_end)  # the same input checks
    r_s, r_g = _vec3(rec_start, "rec_start"), _vec3(rec_end, "rec_end")
    g_s, g_g = _vec3(new_start, "new_start"), _vec3(new_end, "new_end")
    r_len = float(np.linalg.norm(r_g - r_s))
    d = (r_g - r_s) / r_len
    rel = np.asarray(points, dtype=np.float64).reshape(-1, 3) - r_s
    x = rel @ d
    if reach is None:
        reach = push_reach(r_s, r_g, rel + r_s)
    extra = float(np.linalg.norm(g_g - g_s)) - r_len
    if reach + extra <= 0.0:  # a push shorter than the contact offset: never move forward
        shift = np.where(x <= 0.0, 0.0, -x)
    elif reach > 0.0:
        shift = np.where(x <= 0.0, 0.0, np.where(x <= reach, x * extra / reach, extra))
    else:
        shift = np.where(x <= 0.0, 0.0, extra)
    stretched = rel + shift[:, None] * d
    rot = rotation_keeping_up(r_g - r_s, g_g - g_s)
    return stretched @ rot.T + g_s


def push_reach(rec_start: np.ndarray, rec_end: np.ndarray, points: np.ndarray) -> float:
    """How far [m] ``points`` (N, 3) go along ``rec_start -> rec_end`` from ``rec_start`` (>= 0)."""
    r_s = np.asarray(rec_start, dtype=np.float64)
    d = np.asarray(rec_end, dtype=np.float64) - r_s
    d = d / np.linalg.norm(d)
    x = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - r_s) @ d
    return float(max(x.max(initial=0.0), 0.0))


# --------------------------------------------------------------------------- whole demo
def _live_points(demo: Demonstration, live_positions: Mapping[str, object]) -> list[np.ndarray]:
    bodies = ("ee", *get_task(demo.task).anchors)
    if not isinstance(live_positions, Mapping):
        raise TypeError(
            "live_positions: expected a mapping body -> [x, y, z], e.g."
            " env.unwrapped.body_positions()"
        )
    missing = [b for b in bodies if b not in live_positions]
    if missing:
        raise ValueError(
            f"live_positions: missing {missing} for task {demo.task!r}; pass every one of"
            f" {list(bodies)}, e.g. env.unwrapped.body_positions()"
        )
    return [_vec3(live_positions[b], f"live_positions[{b!r}]") for b in bodies]


def segment_transforms(
    demo: Demonstration, live_positions: Mapping[str, object]
) -> list[np.ndarray]:
    """One (4, 4) warp per segment of ``demo`` onto the live scene.

    Segment 0 maps (recorded ``ee_positions[0]`` -> recorded anchor 0) onto (live "ee" -> live
    anchor-0 body); segment i maps (recorded anchor i-1 -> recorded anchor i) onto the live
    positions of the same bodies.

    Args:
        demo: the recorded demonstration.
        live_positions: body name -> live [x, y, z] [m] for "ee" and every anchor body of the
            task (extra keys are ignored), e.g. ``env.unwrapped.body_positions()``.
    """
    live = _live_points(demo, live_positions)
    rec = [demo.ee_positions[0], *(a.position for a in demo.anchors)]
    out = []
    for i, (_, _, start_body, end_body) in enumerate(demo.segments()):
        try:
            out.append(warp_matrix(rec[i], rec[i + 1], live[i], live[i + 1]))
        except ValueError as exc:
            raise ValueError(f"segment {i} ({start_body} -> {end_body}): {exc}") from exc
    return out


def _blend_weights(demo: Demonstration, blend_steps: int) -> np.ndarray:
    """(S, T) weights of each segment's transform for each sample (each column sums to 1)."""
    n, n_seg = len(demo), len(demo.anchors)
    weights = np.zeros((n_seg, n))
    weights[demo.segment_ids(), np.arange(n)] = 1.0
    bounds = [a.index for a in demo.anchors[:-1]]
    for i, b in enumerate(bounds):
        # Windows never overlap: half the gap to a neighbouring boundary, the whole gap to the
        # ends (sample 0 and T-1 keep weight 0 at the window's edge, so they stay unblended).
        left = b if i == 0 else (b - bounds[i - 1]) // 2
        right = (n - 1 - b) if i == len(bounds) - 1 else (bounds[i + 1] - b) // 2
        k = min(blend_steps, left, right)
        if k <= 0:
            continue
        j = np.arange(b - k, b + k + 1)
        w = 0.5 - 0.5 * np.cos(np.pi * (j - (b - k)) / (2 * k))
        weights[:, j] = 0.0
        weights[i, j] = 1.0 - w
        weights[i + 1, j] = w
    return weights


def _apply_push_segments(
    demo: Demonstration, live_positions: Mapping[str, object], per_seg: np.ndarray
) -> None:
    """Replace, in ``per_seg`` (S, T, 3), the warp of the task's push segments (in place)."""
    push = get_task(demo.task).push_segments
    if not push:
        return
    live = _live_points(demo, live_positions)
    rec = [demo.ee_positions[0], *(a.position for a in demo.anchors)]
    ids = demo.segment_ids()
    for i, (_, _, _, end_body) in enumerate(demo.segments()):
        if end_body in push:
            # The reach comes from the segment's own samples; every sample is mapped, since
            # the blend windows at a boundary read the neighbouring segment's warp too.
            reach = push_reach(rec[i], rec[i + 1], demo.ee_positions[ids == i])
            per_seg[i] = push_warp_points(
                rec[i], rec[i + 1], live[i], live[i + 1], demo.ee_positions, reach=reach
            )


@overload
def warp_demo(
    demo: Demonstration,
    live_positions: Mapping[str, object],
    blend_steps: int = ...,
    *,
    return_transforms: Literal[False] = ...,
) -> np.ndarray: ...


@overload
def warp_demo(
    demo: Demonstration,
    live_positions: Mapping[str, object],
    blend_steps: int = ...,
    *,
    return_transforms: Literal[True],
) -> tuple[np.ndarray, list[np.ndarray]]: ...


def warp_demo(
    demo: Demonstration,
    live_positions: Mapping[str, object],
    blend_steps: int = 0,
    *,
    return_transforms: bool = False,
) -> np.ndarray | tuple[np.ndarray, list[np.ndarray]]:
    """Warp ``demo`` piecewise onto a live scene: (T, 4) waypoints ``[x, y, z, width]``.

    Each sample is transformed by its segment's warp (:func:`segment_transforms`; the sample at
    an anchor belongs to the segment that ends there, samples after the last anchor to the last
    segment). Gripper widths are copied unchanged. Sample 0 lands on the live EE position; the
    recorded body position of anchor i lands on the live body, so the EE sample at the anchor
    lands on the live body plus the transformed recorded EE-to-body offset.

    Args:
        demo: the recorded demonstration.
        live_positions: body -> live ``[x, y, z]`` [m] for "ee" and the task's anchor bodies.
        blend_steps: samples on each side of every boundary between two segments over which
            the two transforms of the same point are cross-faded with a cosine ramp (weight 1/2
            at the anchor), so the waypoints do not jump there. 0 = no blending. The window is
            shortened where segments are shorter.
        return_transforms: also return the per-segment (4, 4) matrices.

    Returns:
        ``waypoints`` (T, 4) float64, or ``(waypoints, transforms)`` with
        ``return_transforms=True``.
    """
    if isinstance(blend_steps, bool) or not isinstance(blend_steps, (int, np.integer)):
        raise TypeError(f"blend_steps: expected a non-negative int, got {blend_steps!r}")
    if blend_steps < 0:
        raise ValueError(f"blend_steps: must be >= 0 samples, got {blend_steps}")
    transforms = segment_transforms(demo, live_positions)
    stacked = np.stack(transforms)  # (S, 4, 4)
    per_seg = demo.ee_positions @ stacked[:, :3, :3].transpose(0, 2, 1) + stacked[:, None, :3, 3]
    _apply_push_segments(demo, live_positions, per_seg)
    weights = _blend_weights(demo, int(blend_steps))  # (S, T)
    xyz = np.einsum("st,sti->ti", weights, per_seg)
    # Pin the unblended samples to their own transform exactly (no 0 * x round-off).
    seg = demo.segment_ids()
    pure = weights.max(axis=0) == 1.0
    xyz[pure] = per_seg[seg[pure], np.nonzero(pure)[0]]
    waypoints = np.column_stack([xyz, demo.gripper_widths])
    if return_transforms:
        return waypoints, transforms
    return waypoints


# --------------------------------------------------------------------------- replay plan
def resample_plan(
    waypoints: np.ndarray,
    times: np.ndarray,
    n_steps: int,
    end_wait_portion: float = 0.1,
    smoothing: float = DEFAULT_SMOOTHING_M,
) -> np.ndarray:
    """The replay plan: (n_steps, 4) absolute ``[x, y, z, width]`` targets, one per control step.

    x, y, z and width are each fitted with a cubic smoothing spline over ``times``
    (:class:`scipy.interpolate.UnivariateSpline` with ``s = T * smoothing**2``, i.e. the fit may
    stay ``smoothing`` metres RMS away from the samples). The first
    ``n_move = n_steps - round(end_wait_portion * n_steps)`` steps sample the fit at evenly
    spaced times from ``times[0]`` to ``times[-1]``; the remaining steps hold the last point.
    The first and last samples weigh 100 times more in the fit, so the plan starts on the
    first waypoint (the live EE) and ends on the last one, to well under the smoothing
    distance. Widths are clipped to ``[0, GRIPPER_OPEN_M]``. Rounding is half up.

    Args:
        waypoints: (T, 4) ``[x, y, z, width]`` [m], e.g. from :func:`warp_demo`.
        times: (T,) strictly increasing sample times [s] (``demo.times``).
        n_steps: replay length [control steps].
        end_wait_portion: final fraction of the steps that holds the last point (0 .. 0.9).
        smoothing: allowed RMS deviation [m] of the fit; 0 interpolates every sample (a cubic
            interpolating spline). The default 1 mm removes ~1 mm hand tremor.

    Raises:
        ValueError: bad shapes, non-finite values, non-increasing times, or fewer than 2
            moving steps.
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    ts = np.asarray(times, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != 4:
        raise ValueError(f"waypoints: expected shape (T, 4) [x, y, z, width], got {wp.shape}")
    if ts.shape != (wp.shape[0],):
        raise ValueError(
            f"times: expected shape ({wp.shape[0]},) to match waypoints, got {ts.shape}"
        )
    if wp.shape[0] < 2:
        raise ValueError("waypoints: need at least 2 samples to resample")
    if not (np.all(np.isfinite(wp)) and np.all(np.isfinite(ts))):
        raise ValueError("waypoints/times: contain NaN or infinity")
    if np.any(np.diff(ts) <= 0):
        raise ValueError("times: must be strictly increasing")
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)):
        raise TypeError(f"n_steps: expected an int, got {n_steps!r}")
    if not 0.0 <= float(end_wait_portion) <= 0.9:
        raise ValueError(f"end_wait_portion: must lie in [0, 0.9], got {end_wait_portion!r}")
    if not (math.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing: must be a finite RMS distance >= 0 m, got {smoothing!r}")
    n_hold = int(math.floor(float(end_wait_portion) * int(n_steps) + 0.5))
    n_move = int(n_steps) - n_hold
    if n_move < 2:
        raise ValueError(
            f"n_steps: {n_steps} steps with end_wait_portion {end_wait_portion} leave {n_move}"
            " moving step(s); need at least 2"
        )
    n = wp.shape[0]
    degree = min(3, n - 1)
    query = np.linspace(ts[0], ts[-1], n_move)
    # The ends weigh more, so the plan starts on the live EE and ends on the demo's last point.
    weights = np.ones(n)
    weights[[0, -1]] = _END_WEIGHT
    plan = np.empty((int(n_steps), 4))
    with warnings.catch_warnings():
        # FITPACK warns when it cannot meet s exactly; the fit it returns is still the best one.
        warnings.simplefilter("ignore", UserWarning)
        for c in range(4):
            spline = UnivariateSpline(ts, wp[:, c], w=weights, k=degree, s=n * smoothing**2)
            plan[:n_move, c] = spline(query)
    plan[n_move:] = plan[n_move - 1]
    plan[:, 3] = np.clip(plan[:, 3], 0.0, GRIPPER_OPEN_M)
    return plan
