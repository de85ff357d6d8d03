"""gymnasium-robotics' Fetch push and pick-and-place (MuJoCo) as oneact-gym task envs.

:class:`OneActFetchEnv` wraps gymnasium-robotics' own ``MujocoFetchPushEnv`` /
``MujocoFetchPickAndPlaceEnv`` (their model, physics, sampling and ``is_success``; nothing of
theirs is copied) and gives them the task-env protocol of :mod:`oneact_gym.envs.protocol`:

* **action**: the absolute target ``[x, y, z, width]`` [m] of the Panda tasks, in the Fetch
  world frame (the table top is at z = 0.40 m, its centre at x = 1.30, y = 0.75; the gripper
  starts near ``[1.34, 0.75, 0.53]``), clipped to :data:`FETCH_WORKSPACE_LOW` ..
  :data:`FETCH_WORKSPACE_HIGH`. :class:`~oneact_gym.envs.controller.ProportionalController`
  turns it into Fetch's own action ``u`` in ``[-1, 1]^4``: ``u_pos = clip(K_pos (target - ee))``
  (Fetch moves its mocap by ``0.05 * u_pos`` metres per 0.04 s step, so K_pos 15 closes 75 % of
  an error under 6.7 cm in one step and the step is at most 5 cm), ``u_grip = clip(K_grip
  (width* - width))`` (Fetch sets each finger's position target to its opening plus ``u_grip``
  metres, limited to 0..0.2 m; the fingers open 0..0.05 m each, so ``width`` is 0..0.10 m).
  Fetch's stiff finger servos reach that target within one step, so the width moves by about
  ``2 u_grip`` per step: the default :data:`FETCH_K_GRIP` = 0.5 [1/m] closes the width error
  in one step (the Panda's K_grip 3 would overshoot six-fold and bang the fingers between their
  limits; measured).
  FetchPush keeps gymnasium-robotics' blocked (closed) gripper: its width is always ~0.
* **observation**: ``state`` (EE ``x, y, z`` and finger width), ``scene`` (``object``,
  ``target``: :meth:`~oneact_gym.tasks.TaskSpec.scene_vector`) and ``pixels`` from MuJoCo's
  offscreen renderer, two cameras: ``wrist`` follows the gripper (above and behind it, looking
  down past the fingers) and ``iso`` is a fixed corner view of the table.
* **success**: gymnasium-robotics' ``_is_success`` (object within ``distance_threshold`` of the
  goal; 5 cm, the TaskSpec's ``success_threshold_m``).
* **scenes**: ``reset(seed=...)`` draws the scene with gymnasium-robotics' own sampling, seeded
  from this env's ``np_random`` (a scene whose object starts closer than
  :data:`MIN_SEPARATION_M` to its goal is drawn again, as for the Panda tasks);
  ``reset(options={"object": xyz, "target": xyz})`` places the bodies.

Headless rendering: the cameras render through :mod:`oneact_gym.envs.mujoco_render` on the
OpenGL backend ``MUJOCO_GL`` names when the first image is rendered, **EGL when it is unset**
(works without a display, on a GPU or on Mesa's software llvmpipe); ``osmesa`` needs libOSMesa,
``glfw`` a display. We do not write ``MUJOCO_GL`` into the process environment: child processes
would inherit it, and with ``MUJOCO_GL=egl`` set, mujoco 2.3.x (the gymnasium 0.29 venv) loads
Mesa's EGL -- and its LLVM -- inside ``import gymnasium``, after which torch's triton import
segfaults (measured; see :func:`~oneact_gym.envs.mujoco_render._load_triton_before_gl`), unless
:mod:`oneact_gym` was imported first (it loads triton first then: :mod:`oneact_gym._gl_preload`).

Versions: gymnasium-robotics 1.4.x (gymnasium >= 1.2) needs mujoco < 3.12 (from 3.12 on its
Fetch reset fails in ``set_joint_qpos``); in a gymnasium 0.29 venv pip resolves
gymnasium-robotics 1.2.4 with mujoco 2.3.x. The same classes exist in both; ``fetch_backend()``
says which one is installed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from oneact_gym.envs.controller import DEFAULT_K_POS, ProportionalController
from oneact_gym.envs.spaces import check_env_settings, observation_space
from oneact_gym.tasks import TASKS, get_task

__all__ = [
    "FETCH_CAMERA_NAMES",
    "FETCH_K_GRIP",
    "FETCH_TASKS",
    "FETCH_WORKSPACE_HIGH",
    "FETCH_WORKSPACE_LOW",
    "MIN_SEPARATION_M",
    "OneActFetchEnv",
    "fetch_backend",
]

#: Absolute target bounds ``[x, y, z, width]`` [m] in the Fetch world frame: the table top
#: (x 1.05..1.55, y 0.40..1.10, z 0.40) up to 0.50 m above it, fingers 0..0.10 m apart.
FETCH_WORKSPACE_LOW = np.array([1.05, 0.40, 0.40, 0.0], dtype=np.float32)
FETCH_WORKSPACE_HIGH = np.array([1.55, 1.10, 0.90, 0.10], dtype=np.float32)
FETCH_CAMERA_NAMES = ("wrist", "iso")
#: Gripper gain [1/m] for Fetch's relative finger targets (deadbeat: see the module docstring).
FETCH_K_GRIP = 0.5
#: A scene whose object starts closer than this (xy) to its goal is drawn again [m].
MIN_SEPARATION_M = 0.08

#: task name -> gymnasium-robotics class (module, name) this env wraps
FETCH_TASKS: dict[str, tuple[str, str]] = {
    "fetch_push": ("gymnasium_robotics.envs.fetch.push", "MujocoFetchPushEnv"),
    "fetch_pick_and_place": (
        "gymnasium_robotics.envs.fetch.pick_and_place",
        "MujocoFetchPickAndPlaceEnv",
    ),
}
_RENDERERS = ("mujoco", "tiny", "egl")
_FINGERS = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")
_INSTALL_HINT = (
    'the Fetch tasks need gymnasium-robotics and mujoco: pip install "gymnasium-robotics>=1.2.4" '
    '"mujoco>=2.3.3,<3.12" (or reinstall oneact-gym)'
)
# Free cameras (MuJoCo mjvCamera): lookat offset from the gripper (wrist) or a fixed point
# (iso), distance [m], azimuth and elevation [deg]. The gripper keeps one orientation in these
# tasks, so a camera that follows the grip site is a hand-mounted camera.
_CAMERAS = {
    "wrist": {"follow": True, "lookat": (0.06, 0.0, -0.08), "distance": 0.30, "azimuth": 180.0,
              "elevation": -60.0},
    "iso": {"follow": False, "lookat": (1.30, 0.75, 0.45), "distance": 1.20, "azimuth": 135.0,
            "elevation": -35.0},
}  # fmt: skip


def _import(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - a core dependency
        raise ImportError(_INSTALL_HINT) from exc


def fetch_backend() -> str:
    """``"gymnasium-robotics X / mujoco Y"``: the Fetch implementation this venv runs."""
    robotics, mujoco = _import("gymnasium_robotics"), _import("mujoco")
    return f"gymnasium-robotics {robotics.__version__} / mujoco {mujoco.__version__}"


def _make_fetch(task: str, size: int):
    module, cls = FETCH_TASKS[task]
    klass = getattr(_import(module), cls)
    # width/height size MuJoCo's offscreen buffer, which every camera of ours renders into
    return klass(reward_type="sparse", width=size, height=size)


class OneActFetchEnv(gym.Env, RecordConstructorArgs):
    """gymnasium-robotics' FetchPush / FetchPickAndPlace with absolute EE-target actions.

    Args:
        task: ``"fetch_push"`` or ``"fetch_pick_and_place"``.
        obs_mode: ``"state"`` (``state`` + ``scene``), ``"pixels"`` (``state`` + ``pixels``) or
            ``"both"``.
        image_size: side of the square camera images [px].
        cameras: camera names, a subset of ``("wrist", "iso")``.
        k_pos: proportional position gain [1/m] (15 when recording; 20 at evaluation).
        k_grip: proportional gripper gain [1/m] (:data:`FETCH_K_GRIP`).
        terminate_on_success: end the episode at the first successful step.
        success_threshold: success distance [m] (``None``: the TaskSpec's 5 cm, Fetch's own).
        render_mode: ``None``, ``"rgb_array"`` (``render()`` returns the iso view) or
            ``"human"`` (MuJoCo's viewer window shows the scene live, a frame per ``reset`` and
            ``step``; needs a display: :mod:`oneact_gym.envs.mujoco_viewer`).
        render_size: side of ``render()`` images [px].
        renderer: ``"mujoco"``; the Panda tasks' ``"tiny"`` / ``"egl"`` are accepted (so the
            CLI's ``--renderer`` works for every task) and also mean MuJoCo's offscreen
            renderer, whose OpenGL backend ``MUJOCO_GL`` picks.

    The observation, action, ``reset`` options and success are described in the module
    docstring; the units are metres and 0.04 s control steps.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 25}
    #: :class:`~oneact_gym.envs.protocol.TaskEnv`: each worker process builds its own simulator
    supports_worker_processes = True
    #: :class:`~oneact_gym.envs.protocol.TaskEnv`: augmentation measures success itself
    default_success_fn = None

    def __init__(
        self,
        task: str = "fetch_push",
        obs_mode: str = "state",
        image_size: int = 96,
        cameras: Sequence[str] = FETCH_CAMERA_NAMES,
        k_pos: float = DEFAULT_K_POS,
        k_grip: float = FETCH_K_GRIP,
        terminate_on_success: bool = True,
        success_threshold: float | None = None,
        render_mode: str | None = None,
        render_size: int = 240,
        renderer: str = "mujoco",
    ) -> None:
        RecordConstructorArgs.__init__(
            self,
            task=task,
            obs_mode=obs_mode,
            image_size=image_size,
            cameras=tuple(cameras),
            k_pos=k_pos,
            k_grip=k_grip,
            terminate_on_success=terminate_on_success,
            success_threshold=success_threshold,
            render_mode=render_mode,
            render_size=render_size,
            renderer=renderer,
        )
        if renderer not in _RENDERERS:
            raise ValueError(
                f"renderer must be one of {_RENDERERS}, got {renderer!r} (MuJoCo renders every "
                "camera; pick its OpenGL backend with MUJOCO_GL=egl|osmesa|glfw)"
            )
        if task not in FETCH_TASKS:
            raise ValueError(
                f"unknown task {task!r}: OneActFetchEnv builds {sorted(FETCH_TASKS)} "
                f"(registered tasks: {sorted(TASKS)})"
            )
        cameras = check_env_settings(
            obs_mode=obs_mode,
            cameras=cameras,
            known_cameras=FETCH_CAMERA_NAMES,
            success_threshold=success_threshold,
        )
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(
                f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}"
            )
        for name, side in (("image_size", image_size), ("render_size", render_size)):
            if not isinstance(side, int | np.integer) or not 16 <= side <= 1024:
                raise ValueError(f"{name} must be an int in [16, 1024] pixels, got {side!r}")
        self.task_spec = get_task(task)
        self.obs_mode = obs_mode
        self.cameras = cameras if obs_mode != "state" else ()
        self.image_size = int(image_size)
        self.controller = ProportionalController(k_pos=k_pos, k_grip=k_grip)
        self.terminate_on_success = bool(terminate_on_success)
        self.success_threshold = float(
            success_threshold
            if success_threshold is not None
            else self.task_spec.success_threshold_m
        )
        self.render_mode = render_mode
        self.render_size = int(render_size)

        self.fetch = _make_fetch(task, max(self.image_size, self.render_size))
        # success stays gymnasium-robotics' own rule, at our threshold
        self.fetch.distance_threshold = self.success_threshold
        self._renderers: dict[int, Any] = {}
        self.observation_space = observation_space(
            scene_dim=self.task_spec.scene_dim if obs_mode in ("state", "both") else 0,
            cameras=self.cameras if obs_mode in ("pixels", "both") else (),
            image_size=self.image_size,
        )
        self.action_space = spaces.Box(
            FETCH_WORKSPACE_LOW.copy(), FETCH_WORKSPACE_HIGH.copy(), dtype=np.float32
        )
        self._last_target = np.zeros(4)
        #: MuJoCo's viewer window (``render_mode="human"``), else ``None``
        self.human_viewer = None
        if render_mode == "human":
            from oneact_gym.envs.mujoco_viewer import HumanViewer

            self.human_viewer = HumanViewer(self.fetch, title=f"oneact-gym {task} (MuJoCo)")

    # ------------------------------------------------------------------ scene
    @property
    def task_name(self) -> str:
        """The registered task name (``task_spec.name``)."""
        return self.task_spec.name

    @property
    def control_period_s(self) -> float:
        """Duration of one ``step`` [s] (Fetch's 20 substeps of 2 ms: 0.04 s)."""
        return float(self.fetch.dt)

    def _site(self, name: str) -> np.ndarray:
        f = self.fetch
        return np.array(f._utils.get_site_xpos(f.model, f.data, name), dtype=np.float64)

    def body_positions(self) -> dict[str, np.ndarray]:
        """Live positions [m] of ``ee`` (the grip site), ``object`` and ``target`` (the goal)."""
        return {
            "ee": self._site("robot0:grip"),
            "object": self._site("object0"),
            "target": np.array(self.fetch.goal, dtype=np.float64),
        }

    def finger_width(self) -> float:
        """Current distance between the fingers [m] (the two finger joints' openings)."""
        f = self.fetch
        return float(sum(f._utils.get_joint_qpos(f.model, f.data, j)[0] for j in _FINGERS))

    def goal_distances(self) -> np.ndarray:
        """Distance [m] of the object to its goal (one entry)."""
        return np.array([float(np.linalg.norm(self._site("object0") - self.fetch.goal))])

    def is_success(self, threshold: float | None = None) -> bool:
        """gymnasium-robotics' ``_is_success`` at ``threshold`` metres (default: the env's)."""
        f = self.fetch
        if threshold is None:
            return bool(f._is_success(self._site("object0"), np.asarray(f.goal)))
        return bool(self.goal_distances()[0] < float(threshold))

    def _place(self, options: dict[str, np.ndarray]) -> None:
        f = self.fetch
        if "object" in options:
            qpos = np.array(f._utils.get_joint_qpos(f.model, f.data, "object0:joint"))
            qpos[:3] = options["object"]
            qpos[3:] = (1.0, 0.0, 0.0, 0.0)
            f._utils.set_joint_qpos(f.model, f.data, "object0:joint", qpos)
        if "target" in options:
            f.goal = np.asarray(options["target"], dtype=np.float64).copy()
        f._mujoco.mj_forward(f.model, f.data)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset robot and scene. ``options`` may place bodies: ``{"object": [x, y, z], ...}``."""
        super().reset(seed=seed)
        placement = self.task_spec.check_placement(options) if options else {}
        f = self.fetch
        for _ in range(1000):
            # Clear MuJoCo's warm-start and buffers first (gymnasium-robotics 1.2.4 does not),
            # so a scene depends on its seed alone, not on the previous episode.
            f._mujoco.mj_resetData(f.model, f.data)
            f.reset(seed=int(self.np_random.integers(2**31 - 1)))
            d = np.linalg.norm(self._site("object0")[:2] - np.asarray(f.goal)[:2])
            if placement or d >= MIN_SEPARATION_M:
                break
        self._place(placement)
        self._last_target = np.concatenate([self._site("robot0:grip"), [self.finger_width()]])
        obs, info = self._get_obs(), self._get_info()
        if self.human_viewer is not None:
            self.human_viewer.draw()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Drive the gripper toward the absolute target ``action`` for one 0.04 s step."""
        target = np.asarray(action, dtype=np.float64).reshape(-1)
        if target.shape != (4,):
            raise ValueError(f"action must be [x, y, z, width] (4,), got shape {target.shape}")
        if not np.all(np.isfinite(target)):
            raise ValueError(f"action contains NaN or inf: {target}")
        target = np.clip(target, FETCH_WORKSPACE_LOW, FETCH_WORKSPACE_HIGH)
        self._last_target = target
        u = self.controller.command(target, self._site("robot0:grip"), self.finger_width())
        _, reward, _, _, fetch_info = self.fetch.step(u.astype(np.float32))
        success = bool(fetch_info["is_success"])
        terminated = bool(success and self.terminate_on_success)
        obs, info = self._get_obs(), self._get_info(success)
        if self.human_viewer is not None:
            self.human_viewer.draw()
        return obs, float(reward), terminated, False, info

    def render(self) -> np.ndarray | None:
        """The iso camera at ``render_size`` pixels when ``render_mode == "rgb_array"``; with
        ``"human"`` one more frame in the window (``None``)."""
        if self.human_viewer is not None:
            self.human_viewer.draw()
        if self.render_mode != "rgb_array":
            return None
        return self._render("iso", self.render_size)

    def close(self) -> None:
        """Free the renderers, the window and the MuJoCo env (idempotent)."""
        if getattr(self, "human_viewer", None) is not None:
            self.human_viewer.close()
            self.human_viewer = None
        for r in self._renderers.values():
            r.close()
        self._renderers = {}
        if getattr(self, "fetch", None) is not None:
            self.fetch.close()
            self.fetch = None

    # ------------------------------------------------------------------ helpers
    def _render(self, name: str, size: int) -> np.ndarray:
        import mujoco

        from oneact_gym.envs.mujoco_render import (
            OffscreenRenderer,
            place_goal_marker,
            struct_vector,
        )

        f = self.fetch
        renderer = self._renderers.get(size)
        if renderer is None:
            renderer = self._renderers[size] = OffscreenRenderer(f.model, size)
        spec = _CAMERAS[name]
        cam = mujoco.MjvCamera()
        lookat = np.asarray(spec["lookat"], dtype=np.float64)
        struct_vector(cam.lookat)[:] = (
            self._site("robot0:grip") + lookat if spec["follow"] else lookat
        )
        cam.distance, cam.azimuth, cam.elevation = (
            spec["distance"],
            spec["azimuth"],
            spec["elevation"],
        )
        place_goal_marker(f)  # as gymnasium-robotics' _render_callback, without mj_forward
        return renderer.render(f.data, cam)

    def render_cameras(self) -> dict[str, np.ndarray]:
        """Images of every configured camera (or both cameras in state mode) [uint8 HxWx3]."""
        return {c: self._render(c, self.image_size) for c in (self.cameras or FETCH_CAMERA_NAMES)}

    def _get_obs(self) -> dict[str, Any]:
        pos = self.body_positions()
        obs: dict[str, Any] = {
            "state": np.concatenate([pos["ee"], [self.finger_width()]]).astype(np.float32)
        }
        if "scene" in self.observation_space.spaces:
            obs["scene"] = self.task_spec.scene_vector(pos)
        if "pixels" in self.observation_space.spaces:
            obs["pixels"] = {c: self._render(c, self.image_size) for c in self.cameras}
        return obs

    def _get_info(self, success: bool | None = None) -> dict[str, Any]:
        return {
            "is_success": self.is_success() if success is None else success,
            "goal_distance": float(self.goal_distances().max()),
            "target": self._last_target.astype(np.float32),
        }
