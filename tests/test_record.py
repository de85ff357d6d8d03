"""oneact-gym record / demo: devices, event streams, the session, kinesthetic teaching, the window.

The headless tests drive the whole recorder through ``events:FILE`` (a scripted keyboard
operator's key presses, :mod:`oneact_gym.teleop.scripted`); one test presses real keys in
PyBullet's window under Xvfb with xdotool.
"""

from __future__ import annotations

import json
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
from oneact_gym.teleop.devices import KeyboardDevice, parse_device
from oneact_gym.teleop.events import DeviceEvent, EventLog, EventsDevice, read_events
from oneact_gym.teleop.scripted import hand_guiding_events, keyboard_events
from oneact_gym.teleop.session import RecordSession, TeleopDriver
from oneact_gym.teleop.windows import KeyState

SEED = 3
#: scenes the recorded demos are augmented onto (fixed: the verdicts are deterministic)
AUG_SEEDS = range(100, 110)


def _scene(task: str, seed: int = SEED):
    env = gym.make(ENV_IDS[task], terminate_on_success=False)
    env.reset(seed=seed)
    pos = env.unwrapped.body_positions()
    return env, pos


def _same_recording(a: Demonstration, b: Demonstration) -> bool:
    """Same samples and anchors (the source names the device, which differs on a re-record)."""
    return (
        np.array_equal(a.ee_positions, b.ee_positions)
        and np.array_equal(a.gripper_widths, b.gripper_widths)
        and a.anchors == b.anchors
    )


def _write_events(path: Path, task: str, events, seed: int = SEED) -> Path:
    log = EventLog(task=task, seed=seed, device="scripted keyboard")
    log.extend(events)
    return log.write(path)


# --------------------------------------------------------------------------- event streams
def test_events_file_round_trip_and_errors(tmp_path):
    events = [
        DeviceEvent(0, "move", (1, 0, -2)),
        DeviceEvent(3, "button", "gripper"),
        DeviceEvent(4, "pose", (0.1, 0.0, 0.05)),
    ]
    path = _write_events(tmp_path / "e.events.jsonl", "push", events)
    header, back = read_events(path)
    assert header["task"] == "push" and header["oneact_events"] == 1
    assert back[0].value == (1.0, 0.0, -1.0)  # a move is clipped to the unit box
    assert back[1:] == events[1:]
    with pytest.raises(ValueError, match="unknown button"):
        DeviceEvent(0, "button", "jump")
    bad = tmp_path / "bad.jsonl"
    bad.write_text(path.read_text() + '{"tick": 9}\n')
    with pytest.raises(ValueError, match=r"bad.jsonl:5: an event needs 'tick'"):
        read_events(bad)
    (tmp_path / "nohead.jsonl").write_text('{"tick": 0, "button": "finish"}\n')
    with pytest.raises(ValueError, match="first line must be the header"):
        read_events(tmp_path / "nohead.jsonl")
    assert parse_device("events:x.jsonl") == ("events", "x.jsonl")
    with pytest.raises(ValueError, match="unknown device 'joystick'"):
        parse_device("joystick")


class _FakeWindow:
    def __init__(self, frames):
        self.frames = list(frames)

    def keys(self):
        return self.frames.pop(0) if self.frames else {}

    def show_status(self, text):
        pass

    def is_open(self):
        return True


def test_keyboard_device_holds_taps_and_buttons():
    """Held keys move until released; a tap reported only by its release moves one tick and
    fires a button once."""
    down = KeyState(down=True, pressed=True)
    held = KeyState(down=True, pressed=False)
    up = KeyState(down=False, pressed=False, released=True)
    window = _FakeWindow(
        [
            {"w": down, "a": down},
            {"w": held, "a": up},
            {"w": up, "space": up},  # a quick tap of space: only its release is reported
            {"d": up},
            {},
            {"enter": down},
            {"enter": held},
        ]
    )
    dev = KeyboardDevice(window)
    got = [dev.poll(t) for t in range(7)]
    assert got[0] == [DeviceEvent(0, "move", (-1, -1, 0))]  # W: -x, A: -y (front view)
    assert got[1] == [DeviceEvent(1, "move", (-1, 0, 0))]
    assert got[2] == [DeviceEvent(2, "move", (0, 0, 0)), DeviceEvent(2, "button", "gripper")]
    assert got[3] == [DeviceEvent(3, "move", (0, 1, 0))]
    assert got[4] == [DeviceEvent(4, "move", (0, 0, 0))]
    assert got[5] == [DeviceEvent(5, "button", "finish")]
    assert got[6] == []  # holding Enter does not finish twice


# --------------------------------------------------------------------------- headless sessions
@pytest.mark.parametrize("task, min_accepted", [("push", 9), ("pick_and_place", 9), ("stack", 7)])
def test_headless_recording_loads_augments_and_replays(tmp_path, capsys, task, min_accepted):
    """A scripted keyboard stream through `record --device events:FILE`: the demo is kept, its
    event stream reproduces it exactly, and augmentation accepts most warped replays (bundled
    demos: 100 / 97 / 97 % at 2 cm, docs/augmentation.md)."""
    env, pos = _scene(task)
    stream = _write_events(
        tmp_path / "in.events.jsonl", task, keyboard_events(task, pos["ee"], pos)
    )
    out = tmp_path / "demo.json"
    assert main(["record", "--task", task, "--device", f"events:{stream}", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "W / S" in text and "Enter" in text  # the key map is printed at start
    assert "the replay in the same scene SUCCEEDS" in text
    demo = Demonstration.load(out)
    assert demo.task == task and demo.metadata["seed"] == SEED
    assert [a.body for a in demo.anchors] == list(env.unwrapped.task_spec.anchors)
    # the event stream written beside the demo re-records the same demo
    again = tmp_path / "again.json"
    beside = tmp_path / "demo.events.jsonl"
    assert beside.is_file()
    assert main(["record", "--device", f"events:{beside}", "--out", str(again)]) == 0
    assert _same_recording(Demonstration.load(again), demo)
    aug = DemoAugmentationEnv(env, demo)
    accepted = sum(aug.replay(s)[0] for s in AUG_SEEDS)
    env.close()
    assert accepted >= min_accepted, f"{task}: {accepted}/{len(AUG_SEEDS)} warped replays kept"


def _session(task: str, events, seed: int = SEED, out=None, **kw):
    env, _ = _scene(task, seed)
    dev = EventsDevice(({"oneact_events": 1}, events))
    said: list[str] = []
    session = RecordSession(
        TeleopDriver(env, realtime=False), dev, seed=seed, out=out, say=said.append, **kw
    )
    return session, said, env


def test_finish_refuses_missing_anchors_then_quit_writes_only_events(tmp_path):
    events = [DeviceEvent(0, "move", (1, 0, 0)), DeviceEvent(5, "move", (0, 0, 0))]
    events += [DeviceEvent(6, "button", "finish"), DeviceEvent(8, "button", "quit")]
    out = tmp_path / "demo.json"
    session, said, env = _session("push", events, out=out)
    result = session.run()
    env.close()
    assert result.demo is None and not out.exists()
    refusal = next(s for s in said if s.startswith("cannot finish yet"))
    assert "no anchor for ['object', 'target']" in refusal and "mark each" in refusal
    header, logged = read_events(tmp_path / "demo.events.jsonl")
    assert header["device"] == "events" and logged == events


def test_discard_starts_again_in_the_same_scene():
    env, pos = _scene("push")
    env.close()
    good = keyboard_events("push", pos["ee"], pos)
    shift = 20
    events = [DeviceEvent(0, "move", (0, 1, 0)), DeviceEvent(10, "button", "discard")]
    events += [DeviceEvent(e.tick + shift, e.kind, e.value) for e in good]
    session, said, env = _session("push", sorted(events, key=lambda e: e.tick))
    result = session.run()
    env.close()
    assert result.attempts == 2 and result.demo is not None and result.replay_success
    assert result.demo.ee_positions[0] == pytest.approx(pos["ee"], abs=1e-6)  # re-homed
    assert any("discarded" in s for s in said)


def test_stream_without_finish_is_a_one_line_error(tmp_path, capsys):
    stream = _write_events(tmp_path / "s.events.jsonl", "push", [DeviceEvent(0, "move", (1, 0, 0))])
    rc = main(["record", "--device", f"events:{stream}", "--out", str(tmp_path / "d.json")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "event stream ended at tick 0" in err[0] and "'finish'" in err[0]
    assert not (tmp_path / "d.json").exists()


def test_recorder_api_refuses_missing_and_out_of_order_anchors():
    from oneact_gym.demo.recording import DemoRecorder

    env, _ = _scene("stack")
    rec = DemoRecorder(env)
    rec.start(seed=SEED)
    rec.step(env.unwrapped.body_positions()["ee"] + [0.01, 0, 0], 0.08)
    with pytest.raises(ValueError, match="'target1' out of order; the next anchor .* 'object1'"):
        rec.mark_anchor("target1")
    rec.mark_anchor("object1")
    rec.step(env.unwrapped.body_positions()["ee"], 0.08)
    assert rec.missing_anchors() == ("target1", "object2", "target2")
    with pytest.raises(ValueError, match=r"no anchor for \['target1', 'object2', 'target2'\]"):
        rec.finish()
    env.close()


# --------------------------------------------------------------------------- kinesthetic
def _teaching_session(events, seed: int = SEED, mode: str = "physics"):
    from oneact_gym.envs.franka_sim import make_simulated
    from oneact_gym.teleop.kinesthetic import TeachingDriver

    env = make_simulated(task="push", mode=mode)
    said: list[str] = []
    session = RecordSession(
        TeachingDriver(env, guide=True),
        EventsDevice(({"oneact_events": 1}, events)),
        seed=seed,
        say=said.append,
    )
    return session, said, env


def _home_scene():
    from oneact_gym.envs.franka_sim import make_simulated

    env = make_simulated(task="push")
    env.reset(seed=SEED)
    pos = env.unwrapped.body_positions()
    env.close()
    return pos


def test_kinesthetic_hand_guiding_through_teaching_mode():
    """A scripted hand guides the simulated Franka in teaching mode: the measured poses become
    the demo (same format), the gripper toggles set the anchors, the replay succeeds."""
    pos = _home_scene()
    session, said, env = _teaching_session(hand_guiding_events("push", pos["ee"], pos))
    result = session.run()
    robot = env.unwrapped.robot
    env.close()
    demo = result.demo
    assert demo is not None and result.replay_success
    assert [a.body for a in demo.anchors] == ["object", "target"]
    assert "anchor 'object' at grasp" in " ".join(said)
    assert "teaching on" in robot.events and "teaching off" in robot.events
    assert robot.events.index("teaching on") < robot.events.index("teaching off")
    closed = demo.gripper_widths[demo.anchors[0].index + 12 : demo.anchors[1].index]
    assert closed.max() == 0.0 and demo.gripper_widths[0] == pytest.approx(0.08, abs=1e-3)
    # the samples are the measured EE of the guided arm, not the hand's commands
    assert np.abs(demo.ee_positions[demo.anchors[0].index] - pos["object"]).max() < 0.01
    assert Demonstration.from_dict(json.loads(json.dumps(demo.to_dict()))) == demo


def test_kinesthetic_cli_plays_a_hand_stream_on_the_simulated_backend(tmp_path, capsys):
    """`record --robot CONFIG --device events:FILE`: a hand-guiding stream through teaching
    mode on the simulated backend; a real arm refuses a file, kinesthetic needs a terminal."""
    pos = _home_scene()
    stream = _write_events(
        tmp_path / "hand.events.jsonl", "push", hand_guiding_events("push", pos["ee"], pos)
    )
    cfg = tmp_path / "sim.toml"
    cfg.write_text('[robot]\nbackend = "simulated"\n\n[task]\nname = "push"\nobs_mode = "state"\n')
    out = tmp_path / "demo.json"
    args = ["record", "--robot", str(cfg), "--device", f"events:{stream}", "--out", str(out)]
    assert main(args) == 0
    assert "SUCCEEDS" in capsys.readouterr().out
    demo = Demonstration.load(out)
    assert [a.body for a in demo.anchors] == ["object", "target"]
    real = Path(__file__).resolve().parents[1] / "examples" / "franka_config.toml"  # panda_py
    assert (
        main(["record", "--robot", str(real), "--device", f"events:{stream}", "--out", str(out)])
        == 2
    )
    assert "cannot move a real arm" in capsys.readouterr().err


@pytest.mark.parametrize(
    "mode, push, reason",
    [
        ("physics", (0.0, 0.0, 0.012), "out of the safety box"),
        ("kinematic", (0.05, 0.0, 0.0), "faster than safety.max_step_m"),
    ],
)
def test_kinesthetic_safety_limits_stop_the_recording(mode, push, reason):
    """A hand that takes the arm out of the box, or moves it faster than the step limit, ends
    the recording: teaching mode off, the arm holds, finish is refused, nothing is kept."""
    pos = _home_scene()
    step = np.asarray(push)
    events = [DeviceEvent(k, "pose", tuple(pos["ee"] + step * k)) for k in range(1, 40)]
    events += [DeviceEvent(40, "button", "finish"), DeviceEvent(41, "button", "quit")]
    session, said, env = _teaching_session(events, mode=mode)
    result = session.run()
    robot = env.unwrapped.robot
    env.close()
    assert result.demo is None
    stop = next(s for s in said if s.startswith("recording stopped"))
    assert reason in stop and "teaching mode is off and the arm holds" in stop
    assert any(s.startswith("cannot finish") for s in said)
    assert robot.events[-1] == "teaching off" and not robot.teaching


# --------------------------------------------------------------------------- demo show / trim
def test_demo_show_and_trim(tmp_path, capsys):
    src = tmp_path / "push.json"
    oneact_gym.bundled_demo("push").save(src)
    assert main(["demo", "show", str(src)]) == 0
    text = capsys.readouterr().out
    assert "anchor object" in text and "idle:" in text
    assert (tmp_path / "push.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = tmp_path / "trimmed.json"
    assert main(["demo", "trim", str(src), "--out", str(out)]) == 0
    demo, trimmed = Demonstration.load(src), Demonstration.load(out)
    cut = trimmed.metadata["trimmed"]
    assert (
        cut["dropped_start"] > 0
        and len(trimmed) == len(demo) - cut["dropped_start"] - cut["dropped_end"]
    )
    assert trimmed.times[0] == 0.0
    for a, b in zip(demo.anchors, trimmed.anchors, strict=True):
        assert b.index == a.index - cut["dropped_start"] and b.body == a.body
        assert np.array_equal(trimmed.ee_positions[b.index], demo.ee_positions[a.index])


# --------------------------------------------------------------------------- the real window
def _wait_for(path: Path, text: str, timeout: float) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        log = path.read_text(errors="replace") if path.exists() else ""
        if text in log:
            return log
        time.sleep(0.2)
    raise AssertionError(f"no {text!r} within {timeout} s; log:\n{log[-2000:]}")


class _LogWatch:
    """Waits for new lines in a growing log file."""

    def __init__(self, path: Path) -> None:
        self.path, self.seen = path, 0

    def wait(self, texts: list[str], timeout: float) -> str:
        """The text added since the last wait, once it contains one of ``texts``."""
        end = time.monotonic() + timeout
        log = ""
        while time.monotonic() < end:
            log = self.path.read_text(errors="replace") if self.path.exists() else ""
            new = log[self.seen :]
            if any(t in new for t in texts):
                self.seen = len(log)
                return new
            time.sleep(0.2)
        raise AssertionError(f"none of {texts} within {timeout} s; log:\n{log[-2000:]}")


def test_keyboard_in_the_pybullet_window_under_xvfb(tmp_path):
    """`oneact-gym record --device keyboard` in PyBullet's GUI window under Xvfb: real key
    presses sent to the window (xdotool) move the hand, grasp and release set the anchors,
    Enter finishes, Enter keeps: the demo loads, and its event stream re-records it."""
    xvfb, display = xvfb_display()
    env = {**os.environ, "DISPLAY": display}
    log = tmp_path / "log.txt"
    out = tmp_path / "demo.json"
    cmd = [sys.executable, "-m", "oneact_gym", "record", "--task", "push", "--device", "keyboard"]
    cmd += ["--out", str(out), "--seed", "1"]
    try:
        with open(log, "w") as f:
            rec = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        try:
            _wait_for(log, "quit without saving", 120)
            win = ""
            for _ in range(100):
                found = subprocess.run(
                    ["xdotool", "search", "--name", "Bullet"],
                    env=env,
                    capture_output=True,
                    text=True,
                )
                win = found.stdout.split()[-1] if found.stdout.split() else ""
                if win:
                    break
                time.sleep(0.2)
            assert win, "no PyBullet window"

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

            def toggle_until_anchor(body: str, how: str) -> None:
                # a loaded machine may poll the space press together with the first move key,
                # before a sample exists: the session then says so and we toggle again
                text = ""
                for _ in range(3):
                    hold("space", 0.1)
                    text = watch.wait([f"anchor {body!r} {how}", "move the hand first"], 60)
                    if f"anchor {body!r} {how}" in text:
                        return
                    hold("space", 0.1)  # back to where it was; move a little and retry
                    hold("r", 0.4)
                raise AssertionError(f"no anchor {body!r} after 3 toggles:\n{text[-2000:]}")

            watch = _LogWatch(log)
            hold("d", 0.8)
            toggle_until_anchor("object", "at grasp")
            hold("r", 0.6)
            hold("w", 0.8)
            toggle_until_anchor("target", "at release")
            hold("Return", 0.1)
            _wait_for(log, "the replay in the same scene", 120)
            hold("Return", 0.1, closes=True)  # keep: the demo is written and the window closes
            assert rec.wait(timeout=60) == 0, log.read_text()
        finally:
            if rec.poll() is None:
                rec.kill()
    finally:
        xvfb.kill()
        xvfb.wait()
    demo = Demonstration.load(out)
    assert demo.task == "push" and [a.body for a in demo.anchors] == ["object", "target"]
    # each key press moved the hand for at least one tick (4 mm at 0.1 m/s; a loaded machine
    # polls less often, so a hold may be one tick only)
    moved = np.ptp(demo.ee_positions, axis=0)
    assert moved[1] >= 0.0039 and moved[2] >= 0.0039, moved  # D (+y) and R (+z)
    header, events = read_events(tmp_path / "demo.events.jsonl")
    assert header["device"] == "keyboard"
    assert {e.value for e in events if e.kind == "button"} >= {"gripper", "finish"}
    again = tmp_path / "again.json"
    assert (
        main(
            ["record", "--device", f"events:{tmp_path / 'demo.events.jsonl'}", "--out", str(again)]
        )
        == 0
    )
    assert _same_recording(Demonstration.load(again), demo)


def test_human_render_mode_without_a_display_is_a_one_line_error(tmp_path, monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the DISPLAY check is for X11")
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(
        RuntimeError, match="DISPLAY is not set: run it on a desktop, or under Xvfb"
    ):
        gym.make(ENV_IDS["push"], render_mode="human")


_SAME_PHYSICS = """
import numpy as np, gymnasium as gym, oneact_gym
out = []
for mode in (None, "human"):
    env = gym.make("OneAct/Push-v0", render_mode=mode, terminate_on_success=False)
    env.reset(seed=4)
    rows = []
    for t in range(12):
        a = np.array([0.05 - 0.005 * t, 0.02, 0.05, 0.08 - 0.005 * t], dtype=np.float32)
        obs = env.step(a)[0]
        rows.append(np.concatenate([obs["state"], obs["scene"]]))
    out.append(np.array(rows))
    env.close()
print("IDENTICAL" if np.array_equal(out[0], out[1]) else "DIFFERENT")
"""


def test_human_render_mode_has_the_headless_physics():
    """PyBullet's GUI window (under Xvfb) changes nothing: the same seed and actions give the
    same states and scenes as the headless env, bit for bit."""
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
        xvfb.kill()
        xvfb.wait()
    assert "IDENTICAL" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
