"""The warp: one similarity transform per segment, and the replay plan."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from oneact_gym import tasks
from oneact_gym.augment.warp import (
    GRIPPER_OPEN_M,
    apply_transform,
    resample_plan,
    rotation_keeping_up,
    segment_transforms,
    warp_demo,
    warp_matrix,
)
from oneact_gym.demo.value import Anchor, Demonstration

Z = np.array([0.0, 0.0, 1.0])

coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord).map(np.array)


def _check_warp(rec_s, rec_g, new_s, new_g) -> tuple[np.ndarray, np.ndarray, float]:
    m = warp_matrix(rec_s, rec_g, new_s, new_g)
    assert m.shape == (4, 4)
    np.testing.assert_array_equal(m[3], [0.0, 0.0, 0.0, 1.0])
    s = np.linalg.norm(new_g - new_s) / np.linalg.norm(rec_g - rec_s)
    rot = m[:3, :3] / s
    tol = 1e-9 * (1.0 + s)
    np.testing.assert_allclose(apply_transform(m, rec_s), new_s, atol=tol)
    np.testing.assert_allclose(apply_transform(m, rec_g), new_g, atol=tol)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    return m, rot, s


def _up_in_normal_plane(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit projection of ``v`` on the plane normal to unit ``d``."""
    p = v - np.dot(v, d) * d
    return p / np.linalg.norm(p)


def _horizontal(d: np.ndarray) -> float:
    return math.hypot(d[0], d[1]) / np.linalg.norm(d)


# --------------------------------------------------------------------------- properties
@settings(max_examples=300, deadline=None)
@given(point, point, point, point)
def test_warp_matrix_properties(rec_s, rec_g, new_s, new_g):
    assume(np.linalg.norm(rec_g - rec_s) > 1e-2 and np.linalg.norm(new_g - new_s) > 1e-2)
    m, rot, s = _check_warp(rec_s, rec_g, new_s, new_g)
    # uniform scale: the 3x3 block is s R with R a rotation
    np.testing.assert_allclose(m[:3, :3], s * rot, atol=1e-12)
    # t = g_s - s R r_s (the text's meaning, not the printed g_s - R r_s)
    np.testing.assert_allclose(m[:3, 3], new_s - s * rot @ rec_s, atol=1e-12 * (1 + s))
    # direction constraint of Eq. 2
    d_rec = (rec_g - rec_s) / np.linalg.norm(rec_g - rec_s)
    d_new = (new_g - new_s) / np.linalg.norm(new_g - new_s)
    np.testing.assert_allclose(rot @ d_rec, d_new, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(point, point, point, point)
def test_warp_matrix_keeps_up(rec_s, rec_g, new_s, new_g):
    """Eq. 2: Proj_P(R z) points like Proj_P(z), P normal to the new direction (when defined)."""
    assume(np.linalg.norm(rec_g - rec_s) > 1e-2 and np.linalg.norm(new_g - new_s) > 1e-2)
    assume(_horizontal(rec_g - rec_s) > 1e-3 and _horizontal(new_g - new_s) > 1e-3)
    _, rot, _ = _check_warp(rec_s, rec_g, new_s, new_g)
    d_new = (new_g - new_s) / np.linalg.norm(new_g - new_s)
    np.testing.assert_allclose(
        _up_in_normal_plane(rot @ Z, d_new), _up_in_normal_plane(Z, d_new), atol=1e-8
    )


@settings(max_examples=100, deadline=None)
@given(point, point, st.floats(-math.pi, math.pi), st.floats(0.2, 5.0), point)
def test_yaw_scale_shift_is_recovered(rec_s, rec_g, yaw, scale, shift):
    """A scene that is the recorded one turned about z, scaled and shifted gives that transform."""
    assume(np.linalg.norm(rec_g - rec_s) > 1e-2 and _horizontal(rec_g - rec_s) > 1e-3)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m = warp_matrix(rec_s, rec_g, scale * rz @ rec_s + shift, scale * rz @ rec_g + shift)
    np.testing.assert_allclose(m[:3, :3], scale * rz, atol=1e-9)
    np.testing.assert_allclose(m[:3, 3], shift, atol=1e-9)


# --------------------------------------------------------------------------- degenerate cases
def test_identity_when_new_equals_recorded():
    a, b = np.array([0.1, -0.2, 0.3]), np.array([-0.3, 0.25, 0.05])
    np.testing.assert_allclose(warp_matrix(a, b, a, b), np.eye(4), atol=1e-15)


def test_antiparallel_horizontal_is_half_turn_about_vertical():
    a, b = np.array([0.1, 0.0, 0.02]), np.array([-0.1, 0.05, 0.02])
    m, rot, s = _check_warp(a, b, b, a)
    assert s == pytest.approx(1.0)
    d = (b - a)[:2] / np.linalg.norm((b - a)[:2])
    # half turn about z: horizontal vectors flip, z stays
    np.testing.assert_allclose(rot, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(rot @ np.array([*d, 0.0]), -np.array([*d, 0.0]), atol=1e-12)


def test_antiparallel_oblique_keeps_up():
    a, b = np.zeros(3), np.array([0.2, 0.1, 0.1])
    _, rot, _ = _check_warp(a, b, b, a)
    d_new = (a - b) / np.linalg.norm(a - b)
    np.testing.assert_allclose(
        _up_in_normal_plane(rot @ Z, d_new), _up_in_normal_plane(Z, d_new), atol=1e-12
    )


def test_both_vertical_same_sign_is_identity_rotation():
    m, rot, s = _check_warp(
        np.array([0.1, 0.1, 0.3]),
        np.array([0.1, 0.1, 0.1]),
        np.array([-0.2, 0.05, 0.5]),
        np.array([-0.2, 0.05, 0.1]),
    )
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-15)
    assert s == pytest.approx(2.0)


def test_both_vertical_opposite_sign_is_half_turn_about_x():
    _, rot, _ = _check_warp(
        np.zeros(3), np.array([0.0, 0.0, 0.1]), np.zeros(3), np.array([0.0, 0.0, -0.1])
    )
    np.testing.assert_allclose(rot, np.diag([1.0, -1.0, -1.0]), atol=1e-15)


@pytest.mark.parametrize(
    ("rec_dir", "new_dir"),
    [
        ([0.0, 0.0, -1.0], [0.3, 0.4, -0.5]),  # recorded straight down, new oblique
        ([0.0, 0.0, 1.0], [-1.0, 0.2, 0.0]),  # recorded straight up, new horizontal
        ([0.3, -0.4, 0.2], [0.0, 0.0, 1.0]),  # new straight up
        ([1.0, 0.0, 0.0], [0.0, 0.0, -2.0]),  # new straight down
    ],
)
def test_one_vertical_uses_smallest_rotation(rec_dir, new_dir):
    a, b = np.array(rec_dir, dtype=float), np.array(new_dir, dtype=float)
    _, rot, _ = _check_warp(np.zeros(3), a, np.ones(3), np.ones(3) + b)
    ua, ub = a / np.linalg.norm(a), b / np.linalg.norm(b)
    want_angle = math.acos(np.clip(np.dot(ua, ub), -1.0, 1.0))
    got_angle = math.acos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0))
    assert got_angle == pytest.approx(want_angle, abs=1e-9)
    # the axis is horizontal (normal to both directions, one of which is vertical)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    assert abs(axis[2]) < 1e-12


def test_rotation_keeping_up_accepts_unnormalised_input():
    r1 = rotation_keeping_up(np.array([2.0, 0.0, 0.0]), np.array([0.0, 3.0, 0.0]))
    np.testing.assert_allclose(r1 @ np.array([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(r1 @ Z, Z, atol=1e-15)


def test_zero_length_segments_are_named():
    p = np.array([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="recorded segment"):
        warp_matrix(p, p + 1e-9, np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="new segment"):
        warp_matrix(np.zeros(3), np.ones(3), p, p)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((np.full(3, np.nan), np.ones(3), np.zeros(3), np.ones(3)), "rec_start"),
        ((np.zeros(3), np.ones(3), np.zeros(3), [0.0, np.inf, 0.0]), "new_end"),
        ((np.zeros(2), np.ones(3), np.zeros(3), np.ones(3)), "rec_start"),
    ],
)
def test_bad_inputs_are_named(args, name):
    with pytest.raises(ValueError, match=name):
        warp_matrix(*args)


# --------------------------------------------------------------------------- whole demos
def _path(points: list[np.ndarray], counts: list[int]) -> np.ndarray:
    """Piecewise smooth (cosine-eased) path through ``points``, ``counts[i]`` samples per leg."""
    out = [points[0][None]]
    for p, q, k in zip(points[:-1], points[1:], counts, strict=True):
        u = (1 - np.cos(np.pi * np.arange(1, k + 1) / k)) / 2
        out.append(p + u[:, None] * (q - p))
    return np.concatenate(out)


def make_demo(
    task: str = "push", ee_at_body: bool = False, hover: float = 0.01, per_leg: int = 30
) -> Demonstration:
    """A smooth synthetic demo; with ``ee_at_body`` the EE sits exactly on each body."""
    rng = np.random.default_rng(1)
    start = np.array([0.0, 0.0, 0.2])
    bodies = {
        "push": [("object", [0.1, 0.1, 0.02]), ("target", [-0.1, -0.05, 0.02])],
        "pick_and_place": [("object", [0.1, 0.1, 0.02]), ("target", [-0.1, -0.1, 0.15])],
        "stack": [
            ("object1", [0.1, -0.1, 0.02]),
            ("target1", [-0.1, 0.0, 0.02]),
            ("object2", [0.1, 0.1, 0.02]),
            ("target2", [-0.1, 0.0, 0.06]),
        ],
    }[task]
    lift = np.array([0.0, 0.0, 0.0 if ee_at_body else hover])
    points = [start]
    for _, pos in bodies:
        points.append(np.array(pos) + lift)
    counts = [per_leg] * len(bodies)
    ee = _path(points, counts)
    ee = np.concatenate([ee, np.repeat(ee[-1:], 10, axis=0)])  # rest after the last anchor
    idx = np.cumsum(counts)
    anchors = [Anchor(b, int(i), pos) for (b, pos), i in zip(bodies, idx, strict=True)]
    grip = np.full(len(ee), 0.08)
    grip[idx[0] : idx[1]] = 0.0
    return Demonstration.from_arrays(
        task,
        ee,
        grip + rng.uniform(0, 1e-4, len(ee)) * (grip > 0),
        anchors,
        sample_rate_hz=25.0,
        source="synthetic test path",
    )


def _live_scene(demo: Demonstration, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    live = demo.recorded_positions()
    for k in live:
        live[k] = live[k] + np.r_[rng.uniform(-0.15, 0.15, 2), 0.0]
    return live


@pytest.mark.parametrize("task", ["push", "pick_and_place", "stack"])
def test_identity_when_live_equals_recorded(task):
    demo = make_demo(task)
    for blend in (0, 5):
        wp = warp_demo(demo, demo.recorded_positions(), blend_steps=blend)
        np.testing.assert_allclose(wp[:, :3], demo.ee_positions, atol=1e-12)
        np.testing.assert_array_equal(wp[:, 3], demo.gripper_widths)


@pytest.mark.parametrize("task", ["push", "stack"])
def test_anchors_land_on_live_bodies(task):
    demo = make_demo(task)
    live = _live_scene(demo, seed=3)
    wp, mats = warp_demo(demo, live, return_transforms=True)
    assert len(mats) == len(demo.anchors)
    np.testing.assert_allclose(wp[0, :3], live["ee"], atol=1e-12)
    for i, a in enumerate(demo.anchors):
        offset = demo.ee_positions[a.index] - a.position
        want = live[a.body] + mats[i][:3, :3] @ offset
        np.testing.assert_allclose(wp[a.index, :3], want, atol=1e-12)
    np.testing.assert_array_equal(wp[:, 3], demo.gripper_widths)


@pytest.mark.parametrize("blend", [0, 4])
def test_ee_exactly_at_body_lands_exactly_on_live_body(blend):
    demo = make_demo("stack", ee_at_body=True)
    live = _live_scene(demo, seed=5)
    wp = warp_demo(demo, live, blend_steps=blend)
    for a in demo.anchors:
        np.testing.assert_allclose(wp[a.index, :3], live[a.body], atol=1e-12)


def test_segment_matrices_map_recorded_onto_live():
    demo = make_demo("stack")
    live = _live_scene(demo, seed=7)
    rec = demo.recorded_positions()
    mats = segment_transforms(demo, live)
    for m, (_, _, b0, b1) in zip(mats, demo.segments(), strict=True):
        np.testing.assert_allclose(apply_transform(m, rec[b0]), live[b0], atol=1e-12)
        np.testing.assert_allclose(apply_transform(m, rec[b1]), live[b1], atol=1e-12)
    # samples after the last anchor use the last segment's transform
    wp = warp_demo(demo, live)
    last = demo.anchors[-1].index
    np.testing.assert_allclose(
        wp[last + 1 :, :3], apply_transform(mats[-1], demo.ee_positions[last + 1 :]), atol=1e-12
    )


def test_blending_removes_boundary_jumps():
    demo = make_demo("stack", hover=0.04, per_leg=80)
    live = demo.recorded_positions()
    # turn and stretch the scene so neighbouring segments get very different transforms
    live["target1"] = np.array([0.15, 0.15, 0.02])
    live["object2"] = np.array([-0.15, 0.1, 0.02])
    blend = 10
    bounds = [a.index for a in demo.anchors[:-1]]
    near = np.zeros(len(demo) - 1, dtype=bool)
    for b in bounds:
        near[max(0, b - blend - 1) : b + blend + 1] = True

    def steps(wp):
        return np.linalg.norm(np.diff(wp[:, :3], axis=0), axis=1)

    raw, smooth = steps(warp_demo(demo, live)), steps(warp_demo(demo, live, blend_steps=blend))
    elsewhere = smooth[~near].max()
    assert raw[near].max() > 3 * raw[~near].max()  # the test scene really has jumps
    assert smooth[near].max() <= 2.0 * elsewhere


def test_blend_window_shrinks_to_short_segments():
    demo = make_demo("push")
    live = _live_scene(demo, seed=2)
    wp = warp_demo(demo, live, blend_steps=10_000)
    np.testing.assert_allclose(wp[0, :3], live["ee"], atol=1e-12)
    assert np.all(np.isfinite(wp))


def test_live_positions_are_checked():
    demo = make_demo("stack")
    live = demo.recorded_positions()
    del live["object2"]
    with pytest.raises(ValueError, match="object2"):
        warp_demo(demo, live)
    live = demo.recorded_positions()
    live["target1"] = live["object1"]  # a zero-length live segment
    with pytest.raises(ValueError, match=r"segment 1 \(object1 -> target1\).*new segment"):
        warp_demo(demo, live)
    with pytest.raises(ValueError, match="blend_steps"):
        warp_demo(demo, demo.recorded_positions(), blend_steps=-1)


def test_warp_reads_the_bodies_from_the_task_registry(monkeypatch):
    """A task added with one registration warps with its own bodies, no warp code changed."""
    spec = tasks.TaskSpec(
        name="slide",
        env_id="Test/Slide-v0",
        entry_point="tests:none",
        bodies=("puck", "goal"),
        objects=("puck",),
        goals=("goal",),
        success_threshold_m=0.05,
        record_steps=10,
        max_episode_steps=20,
    )
    monkeypatch.setitem(tasks.TASKS, spec.name, spec)
    push = make_demo("push")
    demo = Demonstration.from_arrays(
        "slide",
        push.ee_positions,
        push.gripper_widths,
        [(b, a.index, a.position) for b, a in zip(spec.bodies, push.anchors, strict=True)],
        times=push.times,
    )
    live = {"ee": [0.02, 0.0, 0.2], "puck": [0.1, -0.1, 0.02], "goal": [-0.05, 0.1, 0.02]}
    as_push = {"ee": live["ee"], "object": live["puck"], "target": live["goal"]}
    np.testing.assert_array_equal(warp_demo(demo, live), warp_demo(push, as_push))
    with pytest.raises(ValueError, match=r"missing \['goal'\] for task 'slide'"):
        warp_demo(demo, {"ee": live["ee"], "puck": live["puck"]})


# --------------------------------------------------------------------------- replay plan
@pytest.mark.parametrize(
    ("n_steps", "portion", "n_hold"), [(50, 0.1, 5), (100, 0.1, 10), (7, 0.0, 0)]
)
def test_resample_plan_length_hold_and_endpoints(n_steps, portion, n_hold):
    demo = make_demo("pick_and_place")
    wp = warp_demo(demo, _live_scene(demo))
    plan = resample_plan(wp, demo.times, n_steps, end_wait_portion=portion, smoothing=0.0)
    assert plan.shape == (n_steps, 4)
    n_move = n_steps - n_hold
    np.testing.assert_allclose(plan[0, :3], wp[0, :3], atol=1e-9)
    assert plan[0, 3] == pytest.approx(min(wp[0, 3], GRIPPER_OPEN_M), abs=1e-9)
    np.testing.assert_allclose(plan[n_move - 1, :3], wp[-1, :3], atol=1e-9)
    np.testing.assert_array_equal(plan[n_move:], np.repeat(plan[n_move - 1 : n_move], n_hold, 0))
    if n_hold:
        assert not np.array_equal(plan[n_move - 2], plan[n_move - 1])


def test_resample_plan_default_smoothing_removes_tremor_keeps_shape():
    demo = make_demo("push")
    truth = warp_demo(demo, _live_scene(demo))
    noisy = truth.copy()
    noisy[:, :3] += np.random.default_rng(0).normal(0.0, 1e-3, (len(truth), 3))
    n = len(truth)  # one plan step per sample, no hold: compare sample by sample
    plan = resample_plan(noisy, demo.times, n, end_wait_portion=0.0)
    err_plan = np.sqrt(np.mean((plan[:, :3] - truth[:, :3]) ** 2))
    err_noisy = np.sqrt(np.mean((noisy[:, :3] - truth[:, :3]) ** 2))
    assert err_plan < 0.7 * err_noisy
    assert np.abs(plan[:, :3] - truth[:, :3]).max() < 5e-3
    np.testing.assert_allclose(plan[-1, :3], truth[-1, :3], atol=3e-3)
    # the ends are pinned: the plan starts on the first sample (the live EE) and ends on the last
    np.testing.assert_allclose(plan[0, :3], noisy[0, :3], atol=1e-4)
    np.testing.assert_allclose(plan[-1, :3], noisy[-1, :3], atol=1e-4)


def test_resample_plan_clips_gripper():
    times = np.arange(20) * 0.1
    wp = np.zeros((20, 4))
    wp[:, 0] = np.linspace(0, 0.2, 20)
    wp[:, 3] = np.where(np.arange(20) < 10, 0.09, 0.0)  # a step: the spline overshoots
    plan = resample_plan(wp, times, 40, end_wait_portion=0.1, smoothing=0.0)
    assert plan[:, 3].min() >= 0.0 and plan[:, 3].max() <= GRIPPER_OPEN_M


def test_resample_plan_rejects_bad_input():
    times = np.arange(5) * 0.1
    wp = np.zeros((5, 4))
    wp[:, 0] = times
    with pytest.raises(ValueError, match="waypoints"):
        resample_plan(wp[:, :3], times, 10)
    with pytest.raises(ValueError, match="times"):
        resample_plan(wp, times[::-1], 10)
    with pytest.raises(ValueError, match="moving step"):
        resample_plan(wp, times, 2, end_wait_portion=0.5)
    with pytest.raises(ValueError, match="end_wait_portion"):
        resample_plan(wp, times, 10, end_wait_portion=0.95)
    # very short demos fall back to lower-degree splines
    plan = resample_plan(wp[:2], times[:2], 4, end_wait_portion=0.0)
    np.testing.assert_allclose(plan[:, 0], np.linspace(0, 0.1, 4), atol=1e-12)


# --------------------------------------------------------------------------- push segments
def test_push_warp_keeps_contact_offset_and_heights():
    """A push warped onto a shorter and a longer push: the hand still ends the recorded contact
    offset behind the new goal, and its heights over the table keep their size (the paper's
    uniform scale would shrink / grow both)."""
    from oneact_gym.augment.warp import push_reach, push_warp_points

    rec_s, rec_g = np.array([0.0, 0.0, 0.4]), np.array([0.25, 0.0, 0.4])
    contact = 0.055
    hand = np.array(
        [
            [0.0, 0.0, 0.48],  # above the block
            [-0.10, 0.0, 0.48],  # backed off, above
            [-0.10, 0.0, 0.40],  # down behind the block
            [0.25 - contact, 0.0, 0.40],  # the push's end
        ]
    )
    assert push_reach(rec_s, rec_g, hand) == pytest.approx(0.25 - contact)
    for new_len in (0.12, 0.35):
        new_s = np.array([1.0, 0.5, 0.4])
        d = np.array([np.cos(0.7), np.sin(0.7), 0.0])
        new_g = new_s + new_len * d
        out = push_warp_points(rec_s, rec_g, new_s, new_g, hand)
        np.testing.assert_allclose(out[-1], new_g - contact * d, atol=1e-12)
        np.testing.assert_allclose(out[0], new_s + [0, 0, 0.08], atol=1e-12)
        np.testing.assert_allclose(out[1], new_s - 0.10 * d + [0, 0, 0.08], atol=1e-12)
        np.testing.assert_allclose(out[:, 2], hand[:, 2], atol=1e-12)
        # the uniform warp moves the end by (1 - s) * contact instead
        uni = apply_transform(warp_matrix(rec_s, rec_g, new_s, new_g), hand[-1])
        s = new_len / 0.25
        assert np.linalg.norm(uni - (new_g - contact * d)) == pytest.approx(
            abs(1 - s) * contact, rel=1e-9
        )
    # unchanged scene: the identity
    np.testing.assert_allclose(push_warp_points(rec_s, rec_g, rec_s, rec_g, hand), hand, atol=1e-12)
    # a push shorter than the contact offset never moves the hand forward of the start
    short = push_warp_points(rec_s, rec_g, rec_s, rec_s + [0.03, 0, 0], hand)
    assert (short[:, 0] <= 1e-12).all()


def test_fetch_push_uses_the_push_warp_and_replays_itself():
    from oneact_gym.demo.value import bundled_demo

    assert tasks.get_task("fetch_push").push_segments == ("target",)
    assert tasks.get_task("fetch_pick_and_place").push_segments == ()
    demo = bundled_demo("fetch_push")
    np.testing.assert_allclose(
        warp_demo(demo, demo.recorded_positions())[:, :3], demo.ee_positions, atol=1e-12
    )
    with pytest.raises(ValueError, match="push_segments must name bodies"):
        dataclasses.replace(tasks.get_task("push"), push_segments=("nope",))


def test_rotation_onto_a_nearly_vertical_direction_is_exact():
    """Found by hypothesis: up onto a direction 3e-10 off vertical used to give the identity."""
    b = np.array([0.0, 2.89560045282583e-10, 1.0])
    _check_warp(np.zeros(3), Z, np.zeros(3), b)
    # and up (tilted within the tolerance) onto exactly the opposite direction
    a = np.array([2.89560045282583e-10, 0.0, 1.0])
    _check_warp(np.zeros(3), a, a, np.zeros(3))
    np.testing.assert_allclose(rotation_keeping_up(Z, -Z), np.diag([1.0, -1.0, -1.0]), atol=0)
