"""The hardware setup file: a validated TOML config of robot, control loop, safety box, task and
cameras (``examples/franka_config.toml`` lists every key with its unit).

:func:`load_config` reads a file into a frozen :class:`FrankaConfig`; every value is checked at
construction and a mistake names its key (``robot.ip is required for backend "panda_py"``).
:meth:`~oneact_gym.envs.franka.FrankaEnv.from_config` builds the env a config describes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._inputs import read_text
from oneact_gym.envs._config_checks import (
    PANDA_JOINT_HIGH,
    PANDA_JOINT_LOW,
    PANDA_REACH_M,
    check_number,
    check_vector,
)
from oneact_gym.envs.backends.protocols import CameraBackend, RobotBackend
from oneact_gym.envs.backends.safety import HARD_HIGH, SafetyLimits
from oneact_gym.envs.controller import DEFAULT_K_GRIP, DEFAULT_K_POS
from oneact_gym.envs.spaces import OBS_MODES
from oneact_gym.tasks import TASKS

__all__ = [
    "CameraConfig",
    "ControlConfig",
    "FrankaConfig",
    "RobotConfig",
    "TaskConfig",
    "hardware_backends",
    "load_config",
    "positive_float",
]


def positive_float(name: str, value: Any) -> float:
    """``value`` as a float, or ``ValueError`` naming ``name`` if it is not a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


_ROBOT_BACKENDS = ("panda_py", "simulated")
#: [robot] number -> (low, high, low_open, unit and why): the range each gain may take
_ROBOT_RANGES: dict[str, tuple[float, float, bool, str]] = {
    "translational_stiffness": (0.0, 3000.0, True, "N/m (libfranka's stable range)"),
    "rotational_stiffness": (0.0, 300.0, True, "Nm/rad (libfranka's stable range)"),
    "damping_ratio": (0.0, 2.0, True, ""),
    "nullspace_stiffness": (0.0, 100.0, False, "Nm/rad"),
    "filter_coeff": (0.0, 1.0, True, "(1 = no filter)"),
    "gripper_speed": (0.0, 0.2, True, "m/s"),
    "gripper_force": (0.0, 140.0, True, "N (the Franka Hand's peak force)"),
    "grasp_below_m": (0.0, 0.08, True, "m (the Franka Hand's opening)"),
    "home_speed": (0.0, 1.0, True, "(a speed factor)"),
}
#: how far from the table centre the robot base may be configured [m], per axis
_BASE_RANGE_M = 1.0


@dataclass(frozen=True)
class RobotConfig:
    """``[robot]``: which arm, where, and its gains.

    Attributes:
        backend: "panda_py" (a real Panda) or "simulated" (the PyBullet stand-in).
        ip: the control box's FCI address (panda_py).
        home_joints: home joint angles [rad], 7 values.
        orientation_xyzw: fixed hand orientation quaternion in the robot base frame.
        base_in_world: robot base position in the task frame [m].
        translational_stiffness: Cartesian impedance [N/m].
        rotational_stiffness: Cartesian impedance [Nm/rad].
        damping_ratio: impedance damping ratio.
        nullspace_stiffness: nullspace stiffness.
        filter_coeff: setpoint low-pass coefficient of the impedance controller (1 = none).
        gripper_speed: finger speed [m/s].
        gripper_force: grasp force [N].
        grasp_below_m: width commands below this grasp instead of moving [m].
        home_speed: speed factor of the homing motion (0..1].
        sim_mode: simulated backend only, "physics" or "kinematic".
        realtime: simulated backend only, run on the wall clock.
    """

    backend: str = "panda_py"
    ip: str | None = None
    home_joints: tuple[float, ...] = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    orientation_xyzw: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)
    base_in_world: tuple[float, ...] = (-0.6, 0.0, 0.0)
    translational_stiffness: float = 600.0
    rotational_stiffness: float = 30.0
    damping_ratio: float = 1.0
    nullspace_stiffness: float = 0.5
    filter_coeff: float = 1.0
    gripper_speed: float = 0.1
    gripper_force: float = 20.0
    grasp_below_m: float = 0.03
    home_speed: float = 0.2
    sim_mode: str = "physics"
    realtime: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.backend, str) or self.backend not in _ROBOT_BACKENDS:
            raise ValueError(
                f"robot.backend must be one of {_ROBOT_BACKENDS}, got {self.backend!r}"
            )
        if self.ip is not None and not isinstance(self.ip, str):
            raise ValueError(f'robot.ip must be a string such as "172.16.0.2", got {self.ip!r}')
        if self.backend == "panda_py" and not self.ip:
            raise ValueError('robot.ip is required for backend "panda_py" (e.g. "172.16.0.2")')
        joints = check_vector(
            "robot.home_joints", self.home_joints, 7, PANDA_JOINT_LOW, PANDA_JOINT_HIGH,
            unit="rad", limit_name="the Panda's joint limit",
        )  # fmt: skip
        object.__setattr__(self, "home_joints", joints)
        q = check_vector("robot.orientation_xyzw", self.orientation_xyzw, 4)
        if np.linalg.norm(q) < 1e-6:
            raise ValueError("robot.orientation_xyzw must be a non-zero quaternion [x, y, z, w]")
        object.__setattr__(self, "orientation_xyzw", q)
        base = check_vector(
            "robot.base_in_world", self.base_in_world, 3, -_BASE_RANGE_M, _BASE_RANGE_M,
            unit="m", limit_name="the base's offset from the table centre",
        )  # fmt: skip
        object.__setattr__(self, "base_in_world", base)
        for name, (low, high, low_open, unit) in _ROBOT_RANGES.items():
            value = check_number(
                f"robot.{name}", getattr(self, name), low, high, unit=unit, low_open=low_open
            )
            object.__setattr__(self, name, value)
        if not isinstance(self.sim_mode, str) or self.sim_mode not in ("physics", "kinematic"):
            raise ValueError(
                f'robot.sim_mode must be "physics" or "kinematic", got {self.sim_mode!r}'
            )
        if not isinstance(self.realtime, (bool, np.bool_)):
            raise ValueError(f"robot.realtime must be true or false, got {self.realtime!r}")


@dataclass(frozen=True)
class ControlConfig:
    """``[control]``: loop rate, controller gains, watchdog limits.

    Attributes:
        rate_hz: control rate [Hz] (25 as in sim).
        k_pos: proportional position gain [1/m] (15 when recording, 20 at evaluation).
        k_grip: proportional gripper gain [1/m].
        overrun_limit_s: a tick starting later than this after its slot stops the episode [s]
            (default: one period).
        stale_timeout_s: a camera frame older than this stops the episode [s].
        max_recoveries: recovery attempts per robot error before the episode stops.
        max_episode_steps: episode length [ticks]; default the task's evaluation horizon.
    """

    rate_hz: float = 25.0
    k_pos: float = DEFAULT_K_POS
    k_grip: float = DEFAULT_K_GRIP
    overrun_limit_s: float | None = None
    stale_timeout_s: float = 0.2
    max_recoveries: int = 3
    max_episode_steps: int | None = None

    def __post_init__(self) -> None:
        ranges = {
            "rate_hz": (1.0, 200.0, False, "Hz"),
            "k_pos": (0.0, 100.0, True, "1/m"),
            "k_grip": (0.0, 100.0, True, "1/m"),
            "stale_timeout_s": (0.0, 2.0, True, "s"),
            "overrun_limit_s": (0.0, 1.0, True, "s"),
        }
        for name, (low, high, low_open, unit) in ranges.items():
            value = getattr(self, name)
            if value is None and name == "overrun_limit_s":
                continue
            value = positive_float(f"control.{name}", value)
            value = check_number(
                f"control.{name}", value, low, high, unit=unit, low_open=low_open
            )
            object.__setattr__(self, name, value)
        if isinstance(self.max_recoveries, bool) or not isinstance(self.max_recoveries, int):
            raise ValueError(
                f"control.max_recoveries must be an integer, got {self.max_recoveries!r}"
            )
        if not 0 <= self.max_recoveries <= 10:
            raise ValueError(f"control.max_recoveries must be in 0..10, got {self.max_recoveries}")
        if self.max_episode_steps is not None:
            steps = check_number(
                "control.max_episode_steps", self.max_episode_steps, 1, 100_000, unit="ticks",
                integer=True,
            )  # fmt: skip
            object.__setattr__(self, "max_episode_steps", steps)


_CAMERA_TYPES = ("realsense", "opencv", "simulated")


@dataclass(frozen=True)
class CameraConfig:
    """One ``[[cameras]]`` entry.

    Attributes:
        name: key in ``obs["pixels"]`` (use the sim names "wrist" and "iso" to run sim policies).
        type: "realsense", "opencv" or "simulated".
        serial: RealSense serial number.
        device: OpenCV device index or URL.
        width: stream width [px].
        height: stream height [px].
        fps: stream rate [frames/s].
    """

    name: str
    type: str = "realsense"
    serial: str | None = None
    device: int | str | None = None
    width: int = 640
    height: int = 480
    fps: int = 30

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"cameras.name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.type, str) or self.type not in _CAMERA_TYPES:
            raise ValueError(
                f"cameras[{self.name!r}].type must be one of {_CAMERA_TYPES}, got {self.type!r}"
            )
        if self.type == "realsense" and not self.serial:
            raise ValueError(
                f"cameras[{self.name!r}].serial is required for a RealSense camera "
                "(list them with rs-enumerate-devices)"
            )
        if self.serial is not None:
            if isinstance(self.serial, bool) or not isinstance(self.serial, (str, int)):
                raise ValueError(
                    f'cameras[{self.name!r}].serial must be a string such as "000000000001", '
                    f"got {self.serial!r}"
                )
            object.__setattr__(self, "serial", str(self.serial))
        if self.type == "opencv" and self.device is None:
            raise ValueError(f"cameras[{self.name!r}].device is required for an OpenCV camera")
        device = self.device
        index = isinstance(device, int) and not isinstance(device, bool) and device >= 0
        if device is not None and not (index or (isinstance(device, str) and device)):
            raise ValueError(
                f"cameras[{self.name!r}].device must be a device index >= 0 or a URL string, "
                f"got {self.device!r}"
            )
        # OpenCV keeps the device's own size / rate for 0; the others need a real one
        low, note = (0, ", 0 keeps the device default") if self.type == "opencv" else (1, "")
        for key, high, unit in (("width", 8192, "px"), ("height", 8192, "px"), ("fps", 1000, "/s")):
            value = check_number(
                f"cameras[{self.name!r}].{key}", getattr(self, key), low, high,
                unit=unit + note, integer=True,
            )  # fmt: skip
            object.__setattr__(self, key, value)


@dataclass(frozen=True)
class TaskConfig:
    """``[task]``: which task and observation the policy uses.

    Attributes:
        name: "push", "pick_and_place" or "stack".
        obs_mode: "pixels" on a real robot without a tracker; "state"/"both" need one.
        image_size: side of the images given to the policy [px] (centre crop + resize).
        scene_range_m: xy half-range of the scenes the operator is asked to place [m].
    """

    name: str = "push"
    obs_mode: str = "pixels"
    image_size: int = 96
    scene_range_m: float = 0.15

    def __post_init__(self) -> None:
        if self.name not in TASKS:
            raise ValueError(f"task.name must be one of {sorted(TASKS)}, got {self.name!r}")
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"task.obs_mode must be one of {OBS_MODES}, got {self.obs_mode!r}")
        if isinstance(self.image_size, bool) or not isinstance(self.image_size, int):
            raise ValueError(f"task.image_size must be an integer, got {self.image_size!r}")
        if not 16 <= self.image_size <= 1024:
            raise ValueError(f"task.image_size must be in 16..1024 px, got {self.image_size}")
        scene_range = positive_float("task.scene_range_m", self.scene_range_m)
        half = float(min(HARD_HIGH[:2]))
        scene_range = check_number(
            "task.scene_range_m", scene_range, 0.0, half, unit="m (the hard box)", low_open=True
        )
        object.__setattr__(self, "scene_range_m", scene_range)


_SECTIONS = {
    "robot": RobotConfig,
    "control": ControlConfig,
    "safety": SafetyLimits,
    "task": TaskConfig,
}


def _build(cls: type, where: str, table: Any) -> Any:
    if not isinstance(table, Mapping):
        raise ValueError(f"[{where}] must be a table, got {type(table).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(f"[{where}] has unknown key(s) {unknown}; known: {sorted(known)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    try:
        return cls(**values)
    except TypeError as exc:
        raise ValueError(f"[{where}]: {exc}") from exc


@dataclass(frozen=True)
class FrankaConfig:
    """A hardware setup: robot, control loop, safety box, task, cameras (see
    ``examples/franka_config.toml``). Every value is validated at construction; messages name
    the key."""

    robot: RobotConfig = field(default_factory=lambda: RobotConfig(backend="simulated"))
    control: ControlConfig = field(default_factory=ControlConfig)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    task: TaskConfig = field(default_factory=TaskConfig)
    cameras: tuple[CameraConfig, ...] = ()

    def __post_init__(self) -> None:
        for key, cls in (*_SECTIONS.items(),):
            if not isinstance(getattr(self, key), cls):
                raise ValueError(f"{key} must be a {cls.__name__}, got {getattr(self, key)!r}")
        cams = self.cameras
        if not isinstance(cams, (list, tuple)) or not all(
            isinstance(c, CameraConfig) for c in cams
        ):
            raise ValueError(f"cameras must be a sequence of CameraConfig, got {cams!r}")
        object.__setattr__(self, "cameras", tuple(cams))
        self._check_reach()
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: a name is used twice: {names}")
        period = 1.0 / self.control.rate_hz
        self.safety.check_rate(period)
        if self.task.obs_mode != "state" and not self.cameras:
            raise ValueError(
                f"task.obs_mode = {self.task.obs_mode!r} needs at least one [[cameras]] entry"
            )

    def _check_reach(self) -> None:
        """The safety box's centre must be within the Panda's reach of the configured base."""
        centre = (np.asarray(self.safety.low) + np.asarray(self.safety.high)) / 2
        distance = float(np.linalg.norm(centre - np.asarray(self.robot.base_in_world)))
        if distance > PANDA_REACH_M:
            raise ValueError(
                f"robot.base_in_world = {list(self.robot.base_in_world)} m is "
                f"{distance:.2f} m from the safety box's centre, beyond the Panda's reach "
                f"{PANDA_REACH_M} m: set it to where the base really is (task frame)"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> FrankaConfig:
        """Build from a parsed TOML document; ``ValueError`` messages start with ``source``."""
        try:
            unknown = sorted(set(data) - set(_SECTIONS) - {"cameras"})
            if unknown:
                raise ValueError(
                    f"unknown section(s) {unknown}; known: {sorted([*_SECTIONS, 'cameras'])}"
                )
            parts = {k: _build(c, k, data.get(k, {})) for k, c in _SECTIONS.items()}
            cams = data.get("cameras", [])
            if not isinstance(cams, list):
                raise ValueError("cameras must be an array of tables ([[cameras]])")
            cameras = tuple(_build(CameraConfig, f"cameras #{i}", c) for i, c in enumerate(cams))
            return cls(cameras=cameras, **parts)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> FrankaConfig:
        """Read and validate a TOML config file."""
        return load_config(path)


def _tomllib():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError:
            raise ImportError(
                "reading TOML configs on Python 3.10 needs tomli: pip install tomli"
            ) from None
    return tomllib


def load_config(path: str | os.PathLike) -> FrankaConfig:
    """Read and validate a TOML hardware config (``FileNotFoundError`` / ``ValueError``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file")
    toml = _tomllib()
    try:
        data = toml.loads(read_text(path, "hardware config file"))
    except toml.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    return FrankaConfig.from_dict(data, source=str(path))


def hardware_backends(config: FrankaConfig) -> tuple[RobotBackend, list[CameraBackend]]:
    """The real robot (panda-py) and cameras (RealSense, OpenCV) a ``panda_py`` config names.

    Nothing connects yet, and panda-py / pyrealsense2 are imported only when a backend connects
    (a missing one then fails with its install command).

    Raises:
        ValueError: a ``simulated`` camera without ``robot.backend = "simulated"``.
    """
    from oneact_gym.envs.backends.cameras import OpenCVCamera, RealSenseCamera
    from oneact_gym.envs.backends.panda_py import PandaPyRobot

    r = config.robot
    robot = PandaPyRobot(
        r.ip or "",
        home_joints=r.home_joints,
        orientation_xyzw=r.orientation_xyzw,
        base_in_world=r.base_in_world,
        translational_stiffness=r.translational_stiffness,
        rotational_stiffness=r.rotational_stiffness,
        damping_ratio=r.damping_ratio,
        nullspace_stiffness=r.nullspace_stiffness,
        filter_coeff=r.filter_coeff,
        gripper_speed=r.gripper_speed,
        gripper_force=r.gripper_force,
        grasp_below_m=r.grasp_below_m,
        home_speed=r.home_speed,
    )
    cams: list[CameraBackend] = []
    for c in config.cameras:
        if c.type == "realsense":
            cams.append(RealSenseCamera(c.name, c.serial or "", c.width, c.height, c.fps))
        elif c.type == "opencv":
            cams.append(OpenCVCamera(c.name, c.device, c.width, c.height, c.fps))  # type: ignore[arg-type]
        else:
            raise ValueError(f"camera {c.name!r}: type 'simulated' needs robot.backend 'simulated'")
    return robot, cams
