"""oneact-gym record on the Fetch tasks: MuJoCo's viewer window, its keys, headless sessions.

The headless tests drive `record --device events:FILE` with the stream of a careful operator
(:func:`_operator_events`: straight moves at the session's speeds, as a space mouse gives them;
the push is the bundled demo's motion, oneact_gym/teleop/scripted_operator.py). The window tests
open MuJoCo's viewer under Xvfb: the physics with and without it, and real key presses sent to
it with xdotool.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv
from xvfb_helpers import xvfb_display

import oneact_gym  # noqa: F401 - registers the envs
from oneact_gym.cli import main
from oneact_gym.demo.value import Demonstration
from oneact_gym.envs import ENV_IDS
from oneact_gym.teleop.events import DeviceEvent, EventLog, read_events
from oneact_gym.teleop.session import DEFAULT_SPEED_INDEX, SPEEDS_M_S, Hand, workspace_of

SEED = 3
#: scenes the recorded demos are augmented onto (fixed: the verdicts are deterministic)
AUG_SEEDS = range(100, 110)
_DT = 0.04  # the Fetch control period [s]
#: the push ends with the hand this far short of the goal [m]: an operator who watches the block
#: stops when it sits on the goal (measured: then within 0.5 cm of it in both venvs; the bundled
#: demo's 5.5 cm stops it about 2 cm short, which misses the check replay's 2 cm in the gymnasium
#: 0.29 venv's mujoco 2.3.7)
_PUSH_STOP_M = 0.035


class _Operator:
    """Writes the events of a careful operator, moving a copy of the session's hand exactly as
    the session will (velocity fractions of the current speed, clipped to the workspace)."""

    def __init__(self, start: np.ndarray, low: np.ndarray, high: np.ndarray) -> None:
        self.hand = Hand(position=np.asarray(start, dtype=np.float64).copy())
        self.low, self.high = low, high
        self.tick = 0
        self.events: list[DeviceEvent] = []

    def _tick(self, velocity: np.ndarray) -> None:
        if not np.array_equal(velocity, self.hand.velocity):
            event = DeviceEvent(self.tick, "move", tuple(velocity))
            self.events.append(event)
            self.hand.velocity = np.asarray(event.value, dtype=np.float64)
        self.hand.advance(_DT, self.low, self.high)
        self.tick += 1

    def button(self, name: str) -> None:
        self.events.append(DeviceEvent(self.tick, "button", name))

    def speed(self, index: int) -> None:
        while self.hand.speed_index != index:
            up = index > self.hand.speed_index
            self.button("faster" if up else "slower")
            self.hand.speed_index += 1 if up else -1

    def move_to(self, goal, speed_index: int = DEFAULT_SPEED_INDEX) -> None:
        """A straight move to ``goal`` [m]: full speed on the longest axis, the last tick a
        fraction of it."""
        self.speed(speed_index)
        goal = np.clip(np.asarray(goal, dtype=np.float64), self.low, self.high)
        for _ in range(2000):
            rest = goal - self.hand.position
            longest = float(np.abs(rest).max())
            if longest < 1e-4:
                break
            step = SPEEDS_M_S[speed_index] * _DT
            self._tick(rest / step if longest <= step else rest / longest)
        self.hold(1)

    def hold(self, ticks: int) -> None:
        for _ in range(ticks):
            self._tick(np.zeros(3))

    def finish(self) -> list[DeviceEvent]:
        # finish now (no sample recorded at this tick); keep after the check replay
        self.button("finish")
        self.events.append(DeviceEvent(self.tick + 4, "button", "finish"))
        return self.events


def _operator_events(task: str, env) -> list[DeviceEvent]:
    """The stream of a careful operator for the scene ``env`` was reset to."""
    base = env.unwrapped
    pos = base.body_positions()
    low, high = workspace_of(base)
    op = _Operator(pos["ee"], low, high)
    obj, goal = pos["object"], pos["target"]
    op.hold(8)
    if task == "fetch_push":
        # the bundled demo's push: over the block (anchor), back off, down, push with the
        # blocked gripper (anchor), back away. The gripper stays closed: anchors by M.
        direction = (goal - obj) / np.linalg.norm(goal - obj)
        op.move_to(op.hand.position + [0.0, 0.0, 0.09])
        op.move_to(obj + [0.0, 0.0, 0.08])
        op.button("anchor")
        op.move_to(obj - 0.10 * direction + [0.0, 0.0, 0.08])
        op.move_to(obj - 0.10 * direction)
        op.hold(6)
        op.move_to(goal - _PUSH_STOP_M * direction)
        op.button("anchor")
        op.hold(8)
        op.move_to(op.hand.position - 0.03 * direction)
    else:
        # pick and place: the gripper opens at once (the hand starts open), reach, grasp
        # (anchor at grasp), lift, carry, hold the block at the goal, which may be in the air
        op.move_to(obj + [0.0, 0.0, 0.07])
        op.hold(5)
        op.move_to(obj, speed_index=1)
        op.hold(4)
        op.button("gripper")
        op.hold(15)
        op.move_to(obj + [0.0, 0.0, 0.05])
        op.move_to(np.r_[goal[:2], max(goal[2], obj[2]) + 0.05])
        op.hold(5)
        op.move_to(goal + [0.0, 0.0, 0.004], speed_index=1)
        op.button("anchor")
        op.hold(20)
    op.hold(12)
    return op.finish()


def _write_events(path: Path, task: str, events, seed: int = SEED) -> Path:
    log = EventLog(task=task, seed=seed, device="scripted operator")
    log.extend(events)
    return log.write(path)


# --------------------------------------------------------------------------- headless sessions
@pytest.mark.parametrize("task, min_accepted", [("fetch_push", 6), ("fetch_pick_and_place", 8)])
def test_headless_fetch_recording_loads_augments_and_replays(tmp_path, capsys, task, min_accepted):
    """A scripted operator's stream through `record --device events:FILE` on a Fetch task: the
    demo is kept, its event stream re-records it exactly, and augmentation keeps warped replays
    at the bundled demos' rate (fetch_push 62 %, fetch_pick_and_place 99 % of 100 scenes at
    2 cm, docs/results.md)."""
    env = gym.make(ENV_IDS[task], terminate_on_success=False)
    env.reset(seed=SEED)
    stream = _write_events(tmp_path / "in.events.jsonl", task, _operator_events(task, env))
    out = tmp_path / "demo.json"
    assert main(["record", "--task", task, "--device", f"events:{stream}", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "the replay in the same scene SUCCEEDS" in text, text[-2000:]
    demo = Demonstration.load(out)
    assert demo.task == task and demo.metadata["seed"] == SEED
    assert [a.body for a in demo.anchors] == ["object", "target"]
    again = tmp_path / "again.json"
    beside = tmp_path / "demo.events.jsonl"
    assert main(["record", "--device", f"events:{beside}", "--out", str(again)]) == 0
    back = Demonstration.load(again)
    assert np.array_equal(back.ee_positions, demo.ee_positions) and back.anchors == demo.anchors
    aug = DemoAugmentationEnv(env, demo)
    accepted = sum(aug.replay(s)[0] for s in AUG_SEEDS)
    env.close()
    assert accepted >= min_accepted, f"{task}: {accepted}/{len(AUG_SEEDS)} warped replays kept"


# --------------------------------------------------------------------------- the window
def _stop(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait()


def test_struct_vector_writes_all_three_entries_of_a_camera_lookat():
    """The window's camera placement: `cam.lookat[:] = xyz` must set x, y and z (mujoco 2.3.7
    under numpy 2 hands out a stride-0 view that keeps only z, in x)."""
    import mujoco

    from oneact_gym.envs.mujoco_viewer import struct_vector

    cam = mujoco.MjvCamera()
    struct_vector(cam.lookat)[:] = (1.0, 2.0, 3.0)
    assert struct_vector(cam.lookat).tolist() == [1.0, 2.0, 3.0]
    assert cam.lookat[0] == 1.0


def test_fetch_human_render_mode_without_a_display_is_a_one_line_error(monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the DISPLAY check is for X11")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(
        RuntimeError, match="DISPLAY is not set: run it on a desktop, or under Xvfb"
    ):
        gym.make(ENV_IDS["fetch_push"], render_mode="human")


_SAME_PHYSICS = """
import numpy as np, gymnasium as gym, oneact_gym
from oneact_gym.teleop.windows import MuJoCoWindow, window_for
out = []
for mode in (None, "human"):
    env = gym.make("OneAct/FetchPickAndPlace-v0", render_mode=mode, terminate_on_success=False)
    env.reset(seed=4)
    if mode == "human":
        window = window_for(env)
        assert isinstance(window, MuJoCoWindow) and window.is_open()
        window.show_status("status line")
    rows = []
    for t in range(15):
        a = np.array([1.30 + 0.005 * t, 0.70, 0.45 - 0.004 * t, 0.08 - 0.005 * t], "float32")
        obs = env.step(a)[0]
        rows.append(np.concatenate([obs["state"], obs["scene"]]))
    out.append(np.array(rows))
    if mode == "human":
        print("FRAMES", env.unwrapped.human_viewer.frames)
    env.close()
print("IDENTICAL" if np.array_equal(out[0], out[1]) else "DIFFERENT")
# the EGL cameras and the GLX window in one process (each frame releases the other's context)
env = gym.make("OneAct/FetchPush-v0", render_mode="human", obs_mode="pixels", image_size=32)
obs = env.reset(seed=1)[0]
for _ in range(3):
    obs = env.step(obs["state"] + np.array([0.01, 0, 0, 0], "float32"))[0]
stds = [float(im.std()) for im in obs["pixels"].values()]
print("PIXELS", env.unwrapped.human_viewer.frames, min(stds) > 5)
env.close()
"""


def test_fetch_human_render_mode_has_the_headless_physics():
    """MuJoCo's viewer window (under Xvfb, a frame per step, a status line) changes nothing:
    the same seed and actions give the same states and scenes as headless, bit for bit; and
    the window works beside the env's offscreen (EGL) cameras."""
    xvfb, display = xvfb_display()
    try:
        done = subprocess.run(
            [sys.executable, "-c", _SAME_PHYSICS],
            env={**os.environ, "DISPLAY": display},
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        _stop(xvfb)
    assert "FRAMES 16" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]  # reset + 15
    assert "IDENTICAL" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    assert "PIXELS 4 True" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]


def _wait_for(path: Path, texts: list[str], start: int, timeout: float) -> tuple[str, int]:
    """The log text after ``start`` once it contains one of ``texts``, and the new end."""
    end = time.monotonic() + timeout
    log = ""
    while time.monotonic() < end:
        log = path.read_text(errors="replace") if path.exists() else ""
        if any(t in log[start:] for t in texts):
            return log[start:], len(log)
        time.sleep(0.2)
    raise AssertionError(f"none of {texts} within {timeout} s; log:\n{log[-2000:]}")


def test_keyboard_in_the_mujoco_window_under_xvfb(tmp_path):
    """`oneact-gym record --task fetch_pick_and_place --device keyboard` in MuJoCo's viewer
    under Xvfb: real key presses sent to the window (xdotool) move the hand while held, space
    toggles the gripper (not the viewer's pause) and sets the anchors at grasp and release,
    Enter finishes, Enter keeps: the demo loads, and its event stream re-records it."""
    xvfb, display = xvfb_display()
    env = {**os.environ, "DISPLAY": display}
    log = tmp_path / "log.txt"
    out = tmp_path / "demo.json"
    cmd = [sys.executable, "-m", "oneact_gym", "record", "--task", "fetch_pick_and_place"]
    cmd += ["--device", "keyboard", "--out", str(out), "--seed", "1"]
    try:
        with open(log, "w") as f:
            rec = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        try:
            _, seen = _wait_for(log, ["quit without saving"], 0, 120)
            found = subprocess.run(
                ["xdotool", "search", "--sync", "--name", "oneact-gym fetch_pick_and_place"],
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            win = found.stdout.split()[-1] if found.stdout.split() else ""
            assert win, f"no MuJoCo window: {found.stderr}"

            def hold(key: str, seconds: float, closes: bool = False) -> None:
                subprocess.run(["xdotool", "keydown", "--window", win, key], env=env, check=True)
                time.sleep(seconds)
                # a key that ends the session may close the window before its key-up is sent
                subprocess.run(
                    ["xdotool", "keyup", "--window", win, key],
                    env=env,
                    check=not closes,
                    capture_output=closes,
                )
                time.sleep(0.3)

            def toggle_until_anchor(body: str, how: str, seen: int) -> int:
                # a loaded machine may poll the space press with the first move key, before a
                # sample exists: the session says so and we toggle back, move and toggle again
                for _ in range(3):
                    hold("space", 0.1)
                    texts = [f"anchor {body!r} {how}", "move the hand first"]
                    text, seen = _wait_for(log, texts, seen, 60)
                    if f"anchor {body!r} {how}" in text:
                        return seen
                    hold("space", 0.1)
                    hold("r", 0.4)
                raise AssertionError(f"no anchor {body!r} after 3 toggles:\n{log.read_text()}")

            hold("d", 0.8)
            seen = toggle_until_anchor("object", "at grasp", seen)
            hold("r", 0.6)
            hold("w", 0.8)
            seen = toggle_until_anchor("target", "at release", seen)
            hold("Return", 0.1)
            _wait_for(log, ["the replay in the same scene"], seen, 120)
            hold("Return", 0.1, closes=True)  # keep: the demo is written and the window closes
            assert rec.wait(timeout=60) == 0, log.read_text()
        finally:
            if rec.poll() is None:
                rec.kill()
    finally:
        _stop(xvfb)
    demo = Demonstration.load(out)
    assert demo.task == "fetch_pick_and_place"
    assert [a.body for a in demo.anchors] == ["object", "target"]
    # each held key moved the hand for at least one tick (4 mm at 0.1 m/s)
    moved = np.ptp(demo.ee_positions, axis=0)
    assert moved[1] >= 0.0039 and moved[2] >= 0.0039, moved  # D (+y) and R (+z)
    header, events = read_events(tmp_path / "demo.events.jsonl")
    assert header["device"] == "keyboard"
    assert {e.value for e in events if e.kind == "button"} >= {"gripper", "finish"}
    again = tmp_path / "again.json"
    beside = tmp_path / "demo.events.jsonl"
    assert main(["record", "--device", f"events:{beside}", "--out", str(again)]) == 0
    back = Demonstration.load(again)
    assert np.array_equal(back.ee_positions, demo.ee_positions) and back.anchors == demo.anchors
