"""FrankaEnv: spaces, gymnasium contract, config, CLI -- all on the simulated backend."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import oneact_gym  # noqa: F401 - registers the ids
from oneact_gym.cli import main as cli_main
from oneact_gym.envs import FrankaEnv
from oneact_gym.envs.backends import SafetyLimits
from oneact_gym.envs.franka_config import FrankaConfig, TaskConfig, load_config
from oneact_gym.envs.franka_sim import make_simulated
from oneact_gym.envs.operators import TerminalOperator


def test_import_does_not_load_hardware_packages():
    code = (
        "import oneact_gym, sys; from oneact_gym.envs import FrankaEnv; "
        "import oneact_gym.cli.hardware; "
        "print('panda_py' in sys.modules, 'pyrealsense2' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_check_env_passes_on_simulated_backend(obs_mode):
    env = gym.make("OneAct/FrankaSimulated-v0", obs_mode=obs_mode, image_size=32)
    assert isinstance(env.unwrapped, FrankaEnv)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("obs_mode", ["state", "pixels", "both"])
def test_spaces_match_the_sim_task(obs_mode):
    sim = gym.make("OneAct/Stack-v0", obs_mode=obs_mode, image_size=32)
    env = gym.make("OneAct/FrankaSimulated-v0", task="stack", obs_mode=obs_mode, image_size=32)
    try:
        assert env.observation_space == sim.observation_space
        assert env.action_space == sim.action_space
        o_sim, _ = sim.reset(seed=3)
        o_fr, _ = env.reset(seed=3)
        assert o_fr.keys() == o_sim.keys()
        np.testing.assert_allclose(o_fr["state"], o_sim["state"], atol=1e-6)
        if "scene" in o_sim:
            np.testing.assert_allclose(o_fr["scene"], o_sim["scene"], atol=1e-6)
        if "pixels" in o_sim:
            for cam in o_sim["pixels"]:
                np.testing.assert_array_equal(o_fr["pixels"][cam], o_sim["pixels"][cam])
    finally:
        env.close()
        sim.close()


def test_physics_backend_reproduces_the_sim_step():
    """Within the limits the hardware code path moves the PyBullet Panda exactly as the sim."""
    limits = SafetyLimits(
        workspace_low=(-0.35, -0.35, 0.0), workspace_high=(0.35, 0.35, 0.45), z_floor_m=0.0,
        max_step_m=0.06, max_lead_m=0.1,
    )  # fmt: skip
    env = make_simulated(task="push", obs_mode="state", limits=limits)
    sim = gym.make("OneAct/Push-v0")
    try:
        o_fr, _ = env.reset(seed=11)
        o_sim, _ = sim.reset(seed=11)
        rng = np.random.default_rng(0)
        for _ in range(40):
            a = np.append(o_sim["state"][:3] + rng.uniform(-0.02, 0.02, 3), rng.uniform(0, 0.08))
            a[2] = max(a[2], 0.03)
            o_fr, _, _, _, info = env.step(a)
            o_sim, _, _, _, info_sim = sim.step(a)
            np.testing.assert_allclose(o_fr["state"], o_sim["state"], atol=1e-5)
            np.testing.assert_allclose(o_fr["scene"], o_sim["scene"], atol=1e-5)
        assert info["safety"]["step_clamps"] == 0
        assert info["is_success"] == info_sim["is_success"]
    finally:
        env.close()
        sim.close()


def test_constructor_errors_say_how_to_fix():
    with pytest.raises(ValueError, match="needs at least one camera"):
        make_simulated(obs_mode="pixels", cameras=())
    from oneact_gym.envs.backends.simulated import make_simulated_rig
    from oneact_gym.envs.operators import ScriptedOperator
    from oneact_gym.envs.scenes import OperatorPlacedScene

    rig = make_simulated_rig("push", ("iso",), 32, mode="kinematic")
    try:
        op = ScriptedOperator()
        with pytest.raises(ValueError, match="needs a tracker"):
            FrankaEnv(rig.robot, rig.cameras, OperatorPlacedScene("push", op), obs_mode="both")
        # untracked scene: the operator is told where to put the bodies; no scene key, no
        # success signal
        env = FrankaEnv(
            rig.robot, rig.cameras, OperatorPlacedScene("push", op), obs_mode="pixels",
            image_size=32, operator=op, clock=rig.clock,
        )  # fmt: skip
        obs, info = env.reset(seed=0)
        assert "scene" not in obs and "is_success" not in info
        assert op.instructions[-1].startswith("scene 0: place object at x=")
        assert env.goal_distances() is None and env.is_success() is None
    finally:
        rig.world.close()


# ---------------------------------------------------------------- config
SIM_CONFIG = """
[robot]
backend = "simulated"
sim_mode = "kinematic"
realtime = false

[control]
rate_hz = 25
k_pos = 20.0

[safety]
workspace_low = [-0.25, -0.25, 0.0]
workspace_high = [0.25, 0.25, 0.35]
z_floor_m = 0.01
max_step_m = 0.02

[task]
name = "push"
obs_mode = "pixels"
image_size = 32

[[cameras]]
name = "wrist"
type = "simulated"

[[cameras]]
name = "iso"
type = "simulated"
"""


OPENCV_CAMERA = '[[cameras]]\nname = "iso"\ntype = "opencv"\ndevice = 0\n'


def _write(tmp_path, text, name="robot.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_config_round_trip_and_from_config(tmp_path):
    cfg = load_config(_write(tmp_path, SIM_CONFIG))
    assert cfg.safety.max_step_m == 0.02 and cfg.control.k_pos == 20.0
    assert [c.name for c in cfg.cameras] == ["wrist", "iso"]
    env = FrankaEnv.from_config(tmp_path / "robot.toml")
    try:
        assert env.limits.high.tolist() == [0.25, 0.25, 0.35]
        assert env.controller.k_pos == 20.0 and env.cameras == ("wrist", "iso")
        obs, _ = env.reset(seed=0)
        assert obs["pixels"]["iso"].shape == (32, 32, 3)
    finally:
        env.close()


def test_example_config_is_valid():
    from pathlib import Path

    cfg = load_config(Path(__file__).parents[1] / "examples" / "franka_config.toml")
    assert cfg.robot.backend == "panda_py" and cfg.robot.ip
    assert {c.type for c in cfg.cameras} <= {"realsense", "opencv"}


@pytest.mark.parametrize(
    "patch, match",
    [
        ('[robot]\nbackend = "panda_py"\n', "robot.ip is required"),
        ("[robot]\nipp = 1\n", r"\[robot\] has unknown key\(s\) \['ipp'\]"),
        ("[safty]\n", r"unknown section\(s\) \['safty'\]"),
        ("[safety]\nworkspace_high = [0.3, 0.3, 0.9]\n", "hard limit"),
        ("[safety]\nmax_step_m = 0.1\nmax_lead_m = 0.2\n", "m/s"),
        ("[control]\nrate_hz = -1\n", "control.rate_hz must be a positive number"),
        ('[[cameras]]\nname = "wrist"\ntype = "realsense"\n', "serial is required"),
        ('[task]\nobs_mode = "pixels"\n', "needs at least one"),
        ("[robot\n", "not valid TOML"),
    ],
)
def test_config_mistakes_name_the_key(tmp_path, patch, match):
    base = '[robot]\nbackend = "simulated"\n[task]\nobs_mode = "state"\n'
    text = patch if patch.startswith(("[robot]", "[robot\n", "[task]")) else base + patch
    if patch.startswith("[task]"):
        text = '[robot]\nbackend = "simulated"\n' + patch
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as err:
        load_config(path)
    assert str(path) in str(err.value)


def test_missing_panda_py_gives_install_hint(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "panda_py", None)
    path = _write(tmp_path, '[robot]\nip = "172.16.0.2"\n' + OPENCV_CAMERA)
    with pytest.raises(ImportError, match=r'pip install "oneact-gym\[franka\]"'):
        FrankaEnv.from_config(path, connect=True)
    from oneact_gym.envs.backends import require

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(ImportError, match="pyrealsense2"):
        require("pyrealsense2", "the RealSense camera backend")


def test_hardware_check_cli(tmp_path, capsys, monkeypatch):
    path = _write(tmp_path, SIM_CONFIG)
    assert cli_main(["hardware", "check", "--config", str(path), "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "robot   simulated (kinematic): connected, EE [" in out
    assert "inside the box" in out and "camera  wrist (SimulatedCamera): 32x32" in out
    assert out.strip().endswith("ok: hardware check passed")
    assert cli_main(["hardware", "check", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "no such config file" in capsys.readouterr().err
    # a real backend without panda-py: reported in one line, check fails
    monkeypatch.setitem(sys.modules, "panda_py", None)
    real = _write(tmp_path, '[robot]\nip = "10.0.0.2"\n' + OPENCV_CAMERA, "real.toml")
    assert cli_main(["hardware", "check", "--config", str(real)]) == 1
    out = capsys.readouterr().out
    assert "cannot connect" in out and "oneact-gym[franka]" in out and "FAILED" in out


def test_terminal_operator_parses_answers():
    answers = iter(["maybe", "R", "y", "no", ""])
    out = io.StringIO()
    op = TerminalOperator(input_fn=lambda prompt: next(answers), output=out)
    assert op.label(None, None) is None
    assert op.label(None, None) is True
    assert op.label(None, None) is False
    op.instruct("place the block")
    assert "please answer y, n or r" in out.getvalue() and "place the block" in out.getvalue()


def test_realtime_loop_keeps_the_rate():
    # Behaviour, not a timing bound: the loop never runs faster than its rate and reports its
    # jitter; an overloaded machine may only ever end the episode through the overrun watchdog.
    env = make_simulated(task="push", obs_mode="state", realtime=True)
    try:
        obs, _ = env.reset(seed=0)
        start = time.monotonic()
        steps = 0
        for _ in range(25):
            obs, _, _, truncated, info = env.step(np.append(obs["state"][:3], 0.08))
            steps += 1
            if truncated:
                assert "late" in info["safety"]["stop_reason"] or "overrun" in str(
                    info["safety"]["stop_reason"]
                )
                return
        elapsed = time.monotonic() - start
        t = info["timing"]
        assert t["period_s"] == 0.04
        assert elapsed >= 0.04 * (steps - 1) * 0.98
        assert np.isfinite(t["max_abs_jitter_s"]) and np.isfinite(t["rms_jitter_s"])
        print(
            f"\nrealtime simulated loop: rms jitter {t['rms_jitter_s'] * 1000:.2f} ms, "
            f"max {t['max_abs_jitter_s'] * 1000:.2f} ms over 24 intervals"
        )
    finally:
        env.close()


def test_config_dataclass_defaults_are_safe():
    cfg = FrankaConfig(task=TaskConfig(obs_mode="state"))
    assert cfg.robot.backend == "simulated"
    assert cfg.safety.max_step_m / (1 / cfg.control.rate_hz) <= 1.5


def test_deploy_example_trains_in_a_temporary_folder_it_removes(tmp_path):
    """``--train-steps`` without ``--policy`` trains, deploys and leaves no folder behind."""
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "deploy_franka_sim.py"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    args = ("--train-steps", "2", "--demos", "2", "--episodes", "1")
    r = subprocess.run(
        [sys.executable, str(example), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "TMPDIR": str(tmp)},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "state policy trained 2 steps on 2 demos on FrankaEnv (simulated backend, push" \
        in r.stdout
    assert [p.name for p in tmp.iterdir() if not p.name.startswith("torch")] == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]  # nothing in the cwd either


def test_deploy_example_drives_a_camera_policy_through_frankaenv(tmp_path):
    """Issue 24, 4: a camera policy (wrist + iso images and the joints' state, no scene vector)
    trained in sim and run through FrankaEnv's simulated backend, cameras included."""
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "deploy_franka_sim.py"
    args = ("--obs", "pixels", "--image-size", "32", "--train-steps", "2", "--demos", "2",
            "--episodes", "1")  # fmt: skip
    r = subprocess.run(
        [sys.executable, str(example), *args],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "pixels policy trained 2 steps on 2 demos on FrankaEnv (simulated backend" in r.stdout


def test_deploy_example_builds_the_env_a_saved_camera_policy_reads(tmp_path):
    """A saved camera policy sets the env's input and image side (what `run --obs pixels`
    writes deploys with `--policy` alone); an override that does not fit is one line, exit 2."""
    import importlib.util
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "deploy_franka_sim.py"
    spec = importlib.util.spec_from_file_location("deploy_franka_sim", example)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    folder = mod.train_quick_policy("push", 2, 2, tmp_path, progress=False, obs="pixels",
                                    image_size=32)  # fmt: skip

    def deploy(*extra):
        return subprocess.run(
            [sys.executable, str(example), "--policy", str(folder), "--episodes", "1", *extra],
            capture_output=True, text=True, timeout=600, cwd=tmp_path,
        )  # fmt: skip

    r = deploy()
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"policy {folder} (pixels, 32 px) on FrankaEnv (simulated backend" in r.stdout
    bad = deploy("--image-size", "48")
    assert bad.returncode == 2
    err = [ln for ln in bad.stderr.splitlines() if "deploy_franka_sim.py: error:" in ln]
    assert len(err) == 1 and "image_size=32" in err[0], bad.stderr[-2000:]
