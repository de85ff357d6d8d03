"""The safety layer between a policy and a robot: nothing leaves the box, nothing jumps.

Every EE target a :class:`~oneact_gym.envs.franka.FrankaEnv` sends goes through
:meth:`SafetyLayer.filter`, the hold commands of a safety stop included:

1. clamp into the workspace box, with the z floor above the table as the box's bottom;
2. limit the lead over the *measured* EE to ``max_lead_m`` (a blocked arm cannot wind up an
   ever larger impedance force);
3. limit the step from the previous command to ``max_step_m`` (along the same direction);
4. clamp into the box again (projection onto a box never lengthens a step, so 3 still holds);
5. check the result is finite and inside the box, else raise :class:`SafetyViolation` and send
   nothing (a bug guard: it cannot trigger after 1-4).

The gripper width is clamped to ``[gripper_min_m, gripper_max_m]``. Every clamp is counted in
:attr:`SafetyLayer.counters`. The limits themselves are checked against hard limits that no
configuration can widen (:data:`HARD_LOW`, :data:`HARD_HIGH`, :data:`HARD_MAX_SPEED_M_S`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oneact_gym.envs.spaces import WORKSPACE_HIGH, WORKSPACE_LOW

__all__ = [
    "HARD_HIGH",
    "HARD_LOW",
    "HARD_MAX_SPEED_M_S",
    "SafetyLayer",
    "SafetyLimits",
    "SafetyViolation",
    "UnsafeActionError",
]

#: The widest box any configuration may use [m] (the sim tasks' action box, task frame).
HARD_LOW = WORKSPACE_LOW[:3].astype(np.float64).round(6)
HARD_HIGH = WORKSPACE_HIGH[:3].astype(np.float64).round(6)
#: Fastest EE motion any configuration may allow, ``max_step_m / period`` [m/s] (the Panda's
#: own Cartesian limit is 1.7 m/s).
HARD_MAX_SPEED_M_S = 1.5
#: Widest gripper opening [m] (Franka Hand).
HARD_MAX_GRIPPER_M = round(float(WORKSPACE_HIGH[3]), 6)

_COUNTERS = (
    "box_clamps",
    "floor_clamps",
    "step_clamps",
    "lead_clamps",
    "gripper_clamps",
    "nonfinite",
    "holds",
)


class UnsafeActionError(ValueError):
    """The policy sent an action that cannot be made safe (NaN or inf); the arm was told to
    hold and the episode is stopped."""


class SafetyViolation(RuntimeError):
    """A command failed the final check after filtering (a bug); it was not sent."""


def _vec3(name: str, value) -> tuple[float, float, float]:
    if isinstance(value, (list, tuple)) and not all(_is_number(v) for v in value):
        raise ValueError(f"safety.{name} must be three finite numbers [x, y, z] in metres")
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"safety.{name} must be three finite numbers [x, y, z] in metres")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _is_number(value) -> bool:
    """A real number; a bool (TOML ``true``) or a string is not one."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


#: Largest ``max_lead_m`` any configuration may use [m] (a blocked arm's impedance force grows
#: with the lead: 0.2 m at 600 N/m is 120 N).
HARD_MAX_LEAD_M = 0.2


@dataclass(frozen=True)
class SafetyLimits:
    """Where and how fast the EE may go (task frame, metres).

    Attributes:
        workspace_low: box corner ``[x, y, z]`` [m]; inside :data:`HARD_LOW` .. :data:`HARD_HIGH`.
        workspace_high: opposite box corner [m].
        z_floor_m: lowest allowed EE z [m] above the table top (raises the box's bottom).
        gripper_min_m: narrowest commanded finger opening [m].
        gripper_max_m: widest commanded finger opening [m] (<= 0.08).
        max_step_m: largest change of the EE target between two control ticks [m].
        max_lead_m: largest distance between the EE target and the measured EE [m].
    """

    workspace_low: tuple[float, float, float] = (-0.30, -0.30, 0.0)
    workspace_high: tuple[float, float, float] = (0.30, 0.30, 0.40)
    z_floor_m: float = 0.005
    gripper_min_m: float = 0.0
    gripper_max_m: float = 0.08
    max_step_m: float = 0.03
    max_lead_m: float = 0.06

    def __post_init__(self) -> None:
        low = _vec3("workspace_low", self.workspace_low)
        high = _vec3("workspace_high", self.workspace_high)
        object.__setattr__(self, "workspace_low", low)
        object.__setattr__(self, "workspace_high", high)
        for i, axis in enumerate("xyz"):
            if not low[i] < high[i]:
                raise ValueError(
                    f"safety.workspace_low[{axis}] = {low[i]} must be below "
                    f"safety.workspace_high[{axis}] = {high[i]}"
                )
            if low[i] < HARD_LOW[i] - 1e-12 or high[i] > HARD_HIGH[i] + 1e-12:
                raise ValueError(
                    f"safety.workspace_low/high along {axis} = [{low[i]}, {high[i]}] m leaves the "
                    f"hard limit [{HARD_LOW[i]:.2f}, {HARD_HIGH[i]:.2f}] m: shrink the box"
                )
        for name in ("z_floor_m", "gripper_min_m", "gripper_max_m", "max_step_m", "max_lead_m"):
            value = getattr(self, name)
            if not _is_number(value) or not np.isfinite(value):
                raise ValueError(f"safety.{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.z_floor_m < 0:
            raise ValueError(f"safety.z_floor_m must be >= 0 m (table top), got {self.z_floor_m}")
        if self.z_floor_m >= high[2]:
            raise ValueError(
                f"safety.z_floor_m = {self.z_floor_m} m must be below workspace_high z = {high[2]}"
            )
        if not 0 <= self.gripper_min_m < self.gripper_max_m <= HARD_MAX_GRIPPER_M:
            raise ValueError(
                "need 0 <= safety.gripper_min_m < safety.gripper_max_m <= "
                f"{HARD_MAX_GRIPPER_M} m, got {self.gripper_min_m}, {self.gripper_max_m}"
            )
        if not self.max_step_m > 0:
            raise ValueError(f"safety.max_step_m must be > 0 m, got {self.max_step_m}")
        if self.max_lead_m > HARD_MAX_LEAD_M:
            raise ValueError(
                f"safety.max_lead_m must be <= {HARD_MAX_LEAD_M} m, got {self.max_lead_m}"
            )
        if not self.max_lead_m >= self.max_step_m:
            raise ValueError(
                f"safety.max_lead_m = {self.max_lead_m} m must be >= max_step_m = "
                f"{self.max_step_m} m"
            )

    @property
    def low(self) -> np.ndarray:
        """Effective lower box corner [m] (z raised to the floor)."""
        low = np.array(self.workspace_low)
        low[2] = max(low[2], self.z_floor_m)
        return low

    @property
    def high(self) -> np.ndarray:
        """Upper box corner [m]."""
        return np.array(self.workspace_high)

    def check_rate(self, period_s: float) -> None:
        """Raise ``ValueError`` if ``max_step_m`` per ``period_s`` exceeds the hard speed limit."""
        speed = self.max_step_m / period_s
        if speed > HARD_MAX_SPEED_M_S + 1e-9:
            raise ValueError(
                f"safety.max_step_m = {self.max_step_m} m per {period_s * 1000:.1f} ms tick is "
                f"{speed:.2f} m/s, above the hard limit {HARD_MAX_SPEED_M_S} m/s: lower it"
            )

    def contains(self, xyz: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``xyz`` [m] lies inside the effective box."""
        xyz = np.asarray(xyz, dtype=np.float64)
        return bool(np.all(xyz >= self.low - tol) and np.all(xyz <= self.high + tol))


def _limit_norm(vec: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    norm = float(np.linalg.norm(vec))
    if norm <= limit:
        return vec, False
    return vec * (limit / norm), True


@dataclass
class SafetyLayer:
    """Filters every EE command (see the module docstring); counts what it changed.

    Args:
        limits: the :class:`SafetyLimits`.
        period_s: control period [s] (checked against the hard speed limit).
    """

    limits: SafetyLimits
    period_s: float
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_COUNTERS, 0))

    def __post_init__(self) -> None:
        self.limits.check_rate(self.period_s)
        self._low = self.limits.low
        self._high = self.limits.high
        self._prev: np.ndarray | None = None
        self._prev_width = self.limits.gripper_max_m

    @property
    def last_command(self) -> np.ndarray | None:
        """The last filtered EE target ``(3,)`` [m], ``None`` before :meth:`reset`."""
        return None if self._prev is None else self._prev.copy()

    @property
    def last_width(self) -> float:
        """The last filtered gripper command [m]."""
        return self._prev_width

    def reset(self, ee: np.ndarray, width: float) -> None:
        """Start an episode at the measured EE position [m] and finger width [m]."""
        self._prev = np.clip(np.asarray(ee, dtype=np.float64), self._low, self._high)
        self._prev_width = float(
            np.clip(width, self.limits.gripper_min_m, self.limits.gripper_max_m)
        )
        for key in self.counters:
            self.counters[key] = 0

    def clamp_target(self, action: np.ndarray) -> np.ndarray:
        """Clamp a finite absolute target ``[x, y, z, width]`` [m] into the box and gripper
        limits (counted as ``box_clamps``, ``floor_clamps``, ``gripper_clamps``)."""
        low = np.append(self._low, self.limits.gripper_min_m)
        high = np.append(self._high, self.limits.gripper_max_m)
        out = np.clip(action, low, high)
        self._count_box(action[:3], out[:3])
        self.counters["gripper_clamps"] += int(out[3] != action[3])
        return out

    def _count_box(self, before: np.ndarray, after: np.ndarray) -> None:
        if before[2] < self._low[2]:
            self.counters["floor_clamps"] += 1
        if np.any(after[:2] != before[:2]) or before[2] > self._high[2]:
            self.counters["box_clamps"] += 1

    def filter(self, xyz: np.ndarray, width: float, ee: np.ndarray) -> tuple[np.ndarray, float]:
        """The safe version of an EE target ``xyz`` [m] and gripper ``width`` [m], given the
        measured EE position ``ee`` [m]. Becomes the new previous command."""
        if self._prev is None:
            raise RuntimeError("SafetyLayer.reset() must be called before filter()")
        xyz = np.asarray(xyz, dtype=np.float64).reshape(3)
        ee = np.asarray(ee, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(xyz)) and np.isfinite(width)):
            raise UnsafeActionError(f"non-finite EE command {xyz}, width {width}")
        c = self.counters
        boxed = np.clip(xyz, self._low, self._high)
        self._count_box(xyz, boxed)
        if np.all(np.isfinite(ee)):
            lead, clamped = _limit_norm(boxed - ee, self.limits.max_lead_m)
            if clamped:
                c["lead_clamps"] += 1
                boxed = np.clip(ee + lead, self._low, self._high)
        step, clamped = _limit_norm(boxed - self._prev, self.limits.max_step_m)
        c["step_clamps"] += int(clamped)
        # the previous command is inside the box and projecting onto a box never lengthens a
        # step, so this keeps both guarantees
        out = np.clip(self._prev + step, self._low, self._high)
        w = float(np.clip(width, self.limits.gripper_min_m, self.limits.gripper_max_m))
        c["gripper_clamps"] += int(w != width)
        # Defense in depth: never expected to trigger after the clamps above.
        if not (np.all(np.isfinite(out)) and self.limits.contains(out)):
            raise SafetyViolation(f"filtered command {out} left the box; nothing was sent")
        if np.linalg.norm(out - self._prev) > self.limits.max_step_m + 1e-9:
            raise SafetyViolation(f"filtered command {out} jumps too far; nothing was sent")
        self._prev = out
        self._prev_width = w
        return out.copy(), w

    def hold(self, ee: np.ndarray) -> tuple[np.ndarray, float]:
        """A hold command: stay where the EE is (as close as the limits allow), keep the gripper
        command (a grasped block is not dropped)."""
        self.counters["holds"] += 1
        ee = np.asarray(ee, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(ee)):
            ee = self._prev.copy()  # type: ignore[union-attr]
        return self.filter(ee, self._prev_width, ee)
