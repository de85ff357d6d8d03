"""Issue 25, items 6, 9 and the inputs half of 10: the reproductions, at small size.

6: hardware config values that are not finite, not typed or not physically sane are refused
by the config classes themselves, on one line naming the field, the value and the range.
9: ``MUJOCO_GL=egl`` no longer segfaults training (triton loads before Mesa's LLVM).
10: events files with far ticks or a bad header seed, non-UTF-8 inputs and folders where a
file should be are one line naming the file; inputs are never changed.
"""

from __future__ import annotations

import ctypes.util
import errno
import hashlib
import importlib.util
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from oneact_gym._inputs import InputFileError, read_text
from oneact_gym.cli import main as cli_main
from oneact_gym.envs._config_checks import PANDA_JOINT_HIGH, PANDA_JOINT_LOW
from oneact_gym.envs.franka_config import (
    CameraConfig,
    ControlConfig,
    FrankaConfig,
    RobotConfig,
    TaskConfig,
    load_config,
)

OG = [sys.executable, "-m", "oneact_gym.cli"]
SIM_ROBOT = '[robot]\nbackend = "simulated"\nsim_mode = "kinematic"\nrealtime = false\n'
STATE_TASK = '[task]\nobs_mode = "state"\n'


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


# ---------------------------------------------------------------- 6: hardware config
@pytest.mark.parametrize(
    "robot, rest, match",
    [
        ("nullspace_stiffness = nan", "", r"robot.nullspace_stiffness must be a number in "
         r"\[0, 100\] Nm/rad, got nan"),
        ("nullspace_stiffness = -1e9", "", r"robot.nullspace_stiffness .* got -1000000000.0"),
        ("home_joints = [0.0, -0.785, 0.0, 100.0, 0.0, 1.571, 0.785]", "",
         r"robot.home_joints\[3\] must be in \[-3.0718, -0.0698\] rad \(the Panda's joint "
         r"limit\), got 100.0"),
        ("base_in_world = [1000, 0, 0]", "", r"robot.base_in_world\[0\] must be in \[-1, 1\] m"),
        ("base_in_world = [0.9, 0.9, 0.0]", "", r"beyond the Panda's reach 0.855 m"),
        ("damping_ratio = true", "", r"robot.damping_ratio must be a number in \(0, 2\], got "
         r"True"),
        ("base_in_world = [true, 0, 0]", "", r"robot.base_in_world must be a list of 3 numbers"),
        ('gripper_force = "20"', "", r"robot.gripper_force must be a number in \(0, 140\] N"),
        ("gripper_speed = 1e9", "", r"robot.gripper_speed must be a number in \(0, 0.2\] m/s"),
        ("", "[control]\nrate_hz = 1e-300\n", r"control.rate_hz must be a number in \[1, 200\] "
         r"Hz, got 1e-300"),
        ("", "[control]\nstale_timeout_s = 1e9\n", r"control.stale_timeout_s .* \(0, 2\] s"),
        ("", "[control]\nmax_episode_steps = true\n", r"control.max_episode_steps must be an "
         r"integer"),
        ("", "[safety]\ngripper_min_m = false\n", r"safety.gripper_min_m must be a finite "
         r"number, got False"),
        ("", "[safety]\nmax_lead_m = 5.0\n", r"safety.max_lead_m must be <= 0.2 m, got 5.0"),
    ],
)  # fmt: skip
def test_hardware_check_refuses_insane_values(robot, rest, match, tmp_path, capsys):
    path = tmp_path / "robot.toml"
    path.write_text(SIM_ROBOT + robot + "\n" + STATE_TASK + rest)
    before = _sha(path)
    assert cli_main(["hardware", "check", "--config", str(path), "--seconds", "0"]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"oneact-gym hardware: error: {path}: ")
    assert re.search(match, line), line
    assert _sha(path) == before and sorted(os.listdir(tmp_path)) == ["robot.toml"]


def test_camera_width_zero_is_refused_except_opencv_device_default(tmp_path, capsys):
    cam = '[[cameras]]\nname = "iso"\ntype = "simulated"\nwidth = 0\n'
    path = tmp_path / "robot.toml"
    path.write_text(SIM_ROBOT + '[task]\nobs_mode = "pixels"\nimage_size = 32\n' + cam)
    assert cli_main(["hardware", "check", "--config", str(path), "--seconds", "0"]) == 2
    assert "cameras['iso'].width must be an integer in [1, 8192] px, got 0" in _one_line(capsys)
    # OpenCV's 0 keeps the device default (documented): still accepted
    assert CameraConfig("w", type="opencv", device=0, width=0, height=0, fps=0).width == 0
    with pytest.raises(ValueError, match=r"device must be a device index >= 0"):
        CameraConfig("w", type="opencv", device=True)


def test_the_config_classes_check_with_the_panda_py_backend_too():
    real = dict(backend="panda_py", ip="172.16.0.2")
    with pytest.raises(ValueError, match="robot.nullspace_stiffness .* got nan"):
        RobotConfig(**real, nullspace_stiffness=math.nan)
    bad = list(PANDA_JOINT_HIGH)
    bad[5] += 0.01
    with pytest.raises(ValueError, match=r"robot.home_joints\[5\] must be in"):
        RobotConfig(**real, home_joints=bad)
    with pytest.raises(ValueError, match="robot.translational_stiffness"):
        RobotConfig(**real, translational_stiffness=True)
    with pytest.raises(ValueError, match="robot.realtime must be true or false, got 1"):
        RobotConfig(backend="simulated", realtime=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="control.rate_hz"):
        ControlConfig(rate_hz=1e-300)
    with pytest.raises(ValueError, match="task.scene_range_m"):
        TaskConfig(scene_range_m=2.0)
    with pytest.raises(ValueError, match="robot must be a RobotConfig"):
        FrankaConfig(robot={"backend": "panda_py"}, task=TaskConfig(obs_mode="state"))  # type: ignore[arg-type]
    # the limits themselves and the defaults are accepted
    assert RobotConfig(**real, home_joints=PANDA_JOINT_LOW).home_joints == PANDA_JOINT_LOW
    cfg = FrankaConfig(robot=RobotConfig(**real), task=TaskConfig(obs_mode="state"))
    assert cfg.robot.nullspace_stiffness == 0.5 and cfg.control.rate_hz == 25.0
    example = load_config(Path(__file__).parents[1] / "examples" / "franka_config.toml")
    assert example.robot.backend == "panda_py"


def _mount_tmpfs(folder: Path, size: str = "256k") -> None:
    folder.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode})")


def test_hardware_check_writes_nothing_on_a_full_disk_and_survives_kill(tmp_path):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk)
    try:
        config = disk / "robot.toml"
        config.write_text(SIM_ROBOT + STATE_TASK)
        with open(disk / "filler", "wb", buffering=0) as fh:  # fill the disk to the last byte
            try:
                while True:
                    fh.write(b"\0" * 512)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
        before = {p.name: _sha(p) for p in disk.iterdir()}
        cmd = [*OG, "hardware", "check", "--config", str(config), "--seconds", "0"]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=disk)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip().endswith("ok: hardware check passed") and r.stderr == ""
        # kill -9 in the middle of a check: nothing half-written is left either
        p = subprocess.Popen([*cmd[:-1], "30"], cwd=disk, stdout=subprocess.PIPE)
        assert p.stdout is not None and p.stdout.readline().startswith(b"safety  box")
        p.kill()
        p.wait(timeout=30)
        assert {q.name: _sha(q) for q in disk.iterdir()} == before
    finally:
        subprocess.run(["umount", str(disk)], check=False)


# ---------------------------------------------------------------- 9: MUJOCO_GL=egl
def _needs_fetch_egl() -> None:
    if importlib.util.find_spec("gymnasium_robotics") is None:
        pytest.skip("gymnasium-robotics is not installed (the Fetch tasks)")
    if ctypes.util.find_library("EGL") is None:
        pytest.skip("no libEGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)")


def test_mujoco_gl_egl_then_adamw_does_not_segfault():
    """The crash at its smallest: with MUJOCO_GL=egl, mujoco 2.3.x loads Mesa's EGL (and the
    system LLVM) inside ``import gymnasium``; AdamW then imports triton (torch._dynamo), whose
    own LLVM's static initialisers segfaulted. ``import oneact_gym`` first loads triton first."""
    _needs_fetch_egl()
    code = (
        "import oneact_gym, gymnasium, torch\n"
        "torch.optim.AdamW([torch.zeros(1, requires_grad=True)])\n"
        "import sys; print('triton' in sys.modules or 'no triton')\n"
    )
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env=env)  # fmt: skip
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])


def test_run_fetch_push_with_mujoco_gl_egl_exported(tmp_path):
    _needs_fetch_egl()
    out = tmp_path / "r"
    cmd = [*OG, "run", "--task", "fetch_push", "--demos", "2", "--steps", "2", "--episodes", "1",
           "--modes", "none", "--envs", "1", "--out", str(out), "--quiet"]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONFAULTHANDLER": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, (r.returncode, r.stderr[-3000:])
    assert "Segmentation fault" not in r.stderr
    assert (out / "results.md").is_file() and (out / "model").is_dir()


# ---------------------------------------------------------------- 10: inputs
HEADER = '{"oneact_events": 1, "task": "push", "seed": 0, "device": "keyboard", ' \
    '"control_period_s": 0.04}\n'  # fmt: skip


def _record_refused(tmp_path, capsys, events_text: str | bytes) -> str:
    events = tmp_path / "x.events.jsonl"
    data = events_text.encode() if isinstance(events_text, str) else events_text
    events.write_bytes(data)
    before = _sha(events)
    out = tmp_path / "again.json"
    argv = ["record", "--task", "push", "--device", f"events:{events}", "--out", str(out)]
    assert cli_main(argv) == 2
    line = _one_line(capsys)
    assert _sha(events) == before and sorted(os.listdir(tmp_path)) == ["x.events.jsonl"]
    return line


def test_events_finish_at_tick_1e9_is_refused_at_once(tmp_path, capsys):
    text = HEADER + '{"tick": 10, "move": [1.0, 0.0, 0.0]}\n{"tick": 1000000000, "button": ' \
        '"finish"}\n'  # fmt: skip
    line = _record_refused(tmp_path, capsys, text)
    assert f"{tmp_path / 'x.events.jsonl'}:3: tick 1000000000 comes 999999990 ticks" in line
    assert "waits at most 3600 s (90000 ticks of 0.04 s)" in line


def test_events_header_seed_1e400_is_one_line(tmp_path, capsys):
    line = _record_refused(tmp_path, capsys, HEADER.replace('"seed": 0', '"seed": 1e400'))
    assert f"{tmp_path / 'x.events.jsonl'}:1: header seed must be an integer" in line
    assert "got inf" in line


def test_non_utf8_events_file_names_the_file(tmp_path, capsys):
    line = _record_refused(tmp_path, capsys, HEADER.encode().replace(b"keyboard", b"key\xff"))
    assert f"{tmp_path / 'x.events.jsonl'}: not UTF-8 text" in line
    assert "is it an events file?" in line


def test_non_utf8_hardware_toml_names_the_file(tmp_path, capsys):
    path = tmp_path / "robot.toml"
    path.write_bytes(SIM_ROBOT.encode() + b'# \xff\xfe\n' + STATE_TASK.encode())
    before = _sha(path)
    assert cli_main(["hardware", "check", "--config", str(path)]) == 2
    line = _one_line(capsys)
    assert f"{path}: not UTF-8 text (invalid start byte at byte" in line
    assert _sha(path) == before


def test_non_utf8_policy_json_names_the_file(tmp_path, capsys):
    policy = tmp_path / "pol"
    policy.mkdir()
    (policy / "policy.json").write_bytes(b'{"config": "\xff"}')
    before = _sha(policy / "policy.json")
    assert cli_main(["eval", str(policy), "--episodes", "1", "--out", str(tmp_path / "ev")]) == 2
    line = _one_line(capsys)
    assert f"{policy / 'policy.json'}: not UTF-8 text" in line
    assert _sha(policy / "policy.json") == before and not (tmp_path / "ev").exists()


def test_non_utf8_demo_json_names_the_file(tmp_path, capsys):
    demo = tmp_path / "c.json"
    demo.write_bytes(b'{"format": "oneact\xff"}')
    before = _sha(demo)
    assert cli_main(["demo", "show", str(demo)]) == 2
    assert f"{demo}: not a demonstration file (not UTF-8 text" in _one_line(capsys)
    assert _sha(demo) == before


def test_a_folder_where_meta_json_should_be_names_it(tmp_path, capsys):
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=2, length=12)
    (data / "meta.json").unlink()
    (data / "meta.json").mkdir()
    argv = ["train", "--data", str(data), "--out", str(tmp_path / "m"), "--steps", "2"]
    assert cli_main([*argv, "--no-progress"]) == 2
    line = _one_line(capsys)
    assert line.endswith(f"{data / 'meta.json'}: is a folder where a dataset meta.json should be")
    assert not (tmp_path / "m").exists()


def test_read_text_names_the_file_in_every_error(tmp_path):
    crlf = tmp_path / "a.toml"
    crlf.write_bytes(b"a = 1\r\nb = 2\r")
    assert read_text(crlf) == crlf.read_text()  # the same newline translation
    with pytest.raises(FileNotFoundError, match=f"{tmp_path / 'nope'}: no such events file"):
        read_text(tmp_path / "nope", "events file")
    with pytest.raises(InputFileError, match=f"{tmp_path}: is a folder where a file should be"):
        read_text(tmp_path)
    with pytest.raises(InputFileError, match="/dev/zero: not a regular file"):
        read_text("/dev/zero", "hardware config file")
    big = tmp_path / "big.json"
    big.write_text("x" * 100)
    with pytest.raises(InputFileError, match=f"{big}: 100 bytes, larger than any"):
        read_text(big, max_bytes=10)
