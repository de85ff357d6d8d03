"""Panda manipulation tasks with absolute end-effector targets and two cameras.

Built on panda-gym's PyBullet simulator, its Panda robot and its task classes. What we change,
following the paper and its published code:

* the gripper is always enabled (push becomes the paper's planar pick-and-place);
* the action is an absolute target ``[x, y, z, gripper_width]`` in metres, turned into
  panda-gym's normalised displacement command by :class:`~oneact_gym.envs.controller.
  ProportionalController` inside ``step``;
* observations are a ``Dict`` with the EE state, the privileged scene and camera images;
* success uses the paper's thresholds (5 cm push / pick-and-place, 4 cm per block for stack);
* scenes whose bodies overlap are re-drawn (see :data:`MIN_SEPARATION_M`).
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

from oneact_gym.envs._quiet import quiet_c_output
from oneact_gym.envs.cameras import (
    CAMERA_NAMES,
    Renderer,
    camera_layout,
    color_goal_markers,
    panda_meshes,
)
from oneact_gym.envs.controller import DEFAULT_K_GRIP, DEFAULT_K_POS, ProportionalController
from oneact_gym.envs.spaces import (
    OBS_MODES,
    WORKSPACE_HIGH,
    WORKSPACE_LOW,
    action_space,
    check_env_settings,
    observation_space,
)
from oneact_gym.tasks import TASKS, get_task

__all__ = [
    "MIN_SEPARATION_M",
    "OBS_MODES",
    "OneActTaskEnv",
    "WORKSPACE_HIGH",
    "WORKSPACE_LOW",
]

#: Bodies (objects and goals) closer than this in xy are re-sampled, so every scene is a real
#: task and every warp segment has non-zero length.
MIN_SEPARATION_M = 0.08
_OPEN_WIDTH_M = 0.08
_BLOCK_M = 0.04


#: task name -> panda-gym task class this env builds (module, class)
PANDA_TASKS: dict[str, tuple[str, str]] = {
    "push": ("panda_gym.envs.tasks.push", "Push"),
    "pick_and_place": ("panda_gym.envs.tasks.pick_and_place", "PickAndPlace"),
    "stack": ("panda_gym.envs.tasks.stack", "Stack"),
}


def _disconnect(sim, pid: int) -> None:
    """Close a PyBullet client, from the process that opened it only (a forked worker's copy of
    the env must not close the parent's client)."""
    if os.getpid() == pid:
        sim.close()


def _make_task(name: str, sim):
    import importlib

    module, cls = PANDA_TASKS[name]
    return getattr(importlib.import_module(module), cls)(sim, reward_type="sparse")


def _open_gui(pybullet_cls):
    """panda-gym's simulator in a PyBullet GUI window (``render_mode="human"``).

    The window is for a person: its own keyboard shortcuts (W wireframe, S shadows, G panels...)
    are switched off so the keys reach a teleop device through ``getKeyboardEvents``, and the
    view faces the robot across the table (robosuite's front view, which its key map assumes).
    Physics is untouched.
    """
    import sys

    import pybullet as p

    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        # PyBullet's X11 window would end the process with status 1 and no message
        raise RuntimeError(
            "render_mode='human' opens PyBullet's GUI window but DISPLAY is not set: run it on "
            "a desktop, or under Xvfb (xvfb-run -a ...), or use render_mode=None"
        )
    try:
        sim = pybullet_cls(render_mode="human")
    except Exception as exc:  # pybullet raises a bare `error` when there is no display
        raise RuntimeError(
            f"render_mode='human' cannot open PyBullet's GUI window ({exc}): run it on a desktop, "
            "or under Xvfb (xvfb-run -a ...), or use render_mode=None"
        ) from exc
    client = sim.physics_client
    client.configureDebugVisualizer(p.COV_ENABLE_KEYBOARD_SHORTCUTS, 0)
    client.configureDebugVisualizer(p.COV_ENABLE_SHADOWS, 0)  # a second render pass per frame
    client.resetDebugVisualizerCamera(
        cameraDistance=1.0, cameraYaw=90.0, cameraPitch=-35.0, cameraTargetPosition=[-0.1, 0, 0.0]
    )
    return sim


class OneActTaskEnv(gym.Env, RecordConstructorArgs):
    """A Panda task with absolute EE-target actions, an EE camera and an isometric camera.

    Args:
        task: "push", "pick_and_place" or "stack".
        obs_mode: "state" (``state`` + ``scene``), "pixels" (``state`` + ``pixels``) or
            "both" (all three keys).
        image_size: side of the square camera images [px].
        cameras: camera names to render, a subset of ``("wrist", "iso")``.
        k_pos: proportional position gain [1/m] (15 as recorded by the paper; 20 at evaluation).
        k_grip: proportional gripper gain [1/m].
        terminate_on_success: end the episode at the first successful step.
        success_threshold: success distance per block [m]; ``None`` uses the paper's.
        renderer: "tiny" (CPU) or "egl" (PyBullet's EGL plugin).
        render_mode: ``None``, "rgb_array" (``render()`` returns the iso view at
            ``render_size``) or "human" (PyBullet's GUI window shows the scene live; one per
            process; it needs a display, e.g. Xvfb; the physics is the same as headless).
        render_size: side of ``render()`` images [px].
        robot_meshes: how the arm is drawn in images: ``"coarse"`` (its collision meshes, ~8x
            faster TinyRenderer images) or ``"detailed"`` (its visual meshes); physics is the
            same (see :mod:`oneact_gym.envs.cameras`).

    Observation ``Dict``:
        ``state``: (4,) float32, EE x, y, z [m] and finger width [m].
        ``scene``: (3 * n_bodies,) float32, live positions of ``TaskSpec.bodies`` [m].
        ``pixels``: ``Dict`` of (image_size, image_size, 3) uint8 images per camera.

    Action: (4,) float32 absolute target ``[x, y, z, width]`` [m], clipped to
    :data:`WORKSPACE_LOW` .. :data:`WORKSPACE_HIGH`.

    ``reset(options={"object": xyz, "target": xyz})`` places bodies explicitly (any subset of
    ``TaskSpec.bodies``); the rest are sampled.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 25}
    #: :class:`~oneact_gym.envs.protocol.TaskEnv`: each worker process builds its own simulator
    supports_worker_processes = True
    #: :class:`~oneact_gym.envs.protocol.TaskEnv`: augmentation measures success itself
    default_success_fn = None

    def __init__(
        self,
        task: str = "push",
        obs_mode: str = "state",
        image_size: int = 96,
        cameras: Sequence[str] = CAMERA_NAMES,
        k_pos: float = DEFAULT_K_POS,
        k_grip: float = DEFAULT_K_GRIP,
        terminate_on_success: bool = True,
        success_threshold: float | None = None,
        renderer: str = "tiny",
        render_mode: str | None = None,
        render_size: int = 240,
        robot_meshes: str = "coarse",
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
            renderer=renderer,
            render_mode=render_mode,
            render_size=render_size,
            robot_meshes=robot_meshes,
        )
        if task not in PANDA_TASKS:
            raise ValueError(
                f"unknown task {task!r}: OneActTaskEnv builds {sorted(PANDA_TASKS)} "
                f"(registered tasks: {sorted(TASKS)})"
            )
        cameras = check_env_settings(
            obs_mode=obs_mode,
            cameras=cameras,
            known_cameras=CAMERA_NAMES,
            success_threshold=success_threshold,
        )
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(
                f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}"
            )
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

        from panda_gym.envs.robots.panda import Panda
        from panda_gym.pybullet import PyBullet

        with quiet_c_output():
            if render_mode == "human":
                self.sim = _open_gui(PyBullet)
            else:
                self.sim = PyBullet(render_mode="rgb_array", renderer="Tiny")
        # An env that is never closed is disconnected when it is collected or, at the latest,
        # at interpreter exit while modules still exist: left to pybullet's BulletClient.__del__
        # during module teardown it prints "TypeError: catching classes that do not inherit
        # from BaseException". The finalizer holds the simulator, not the env.
        self._finalizer = weakref.finalize(self, _disconnect, self.sim, os.getpid())
        with panda_meshes(self.sim, robot_meshes):
            self.robot = Panda(
                self.sim,
                block_gripper=False,
                base_position=np.array([-0.6, 0.0, 0.0]),
                control_type="ee",
            )
        self.robot_meshes = robot_meshes
        #: camera poses and goal-marker colours of the images (a dataset identity key)
        self.camera_layout = camera_layout(self.cameras)
        self.task = _make_task(task, self.sim)
        color_goal_markers(self.sim)
        self._renderer = Renderer(self.sim.physics_client, self.image_size, renderer)
        self._render_renderer: Renderer | None = None
        self._renderer_backend = renderer
        self._neutral = self.robot.neutral_joint_values.copy()
        self._neutral[7:] = _OPEN_WIDTH_M / 2

        self.observation_space = observation_space(
            scene_dim=self.task_spec.scene_dim if obs_mode in ("state", "both") else 0,
            cameras=self.cameras if obs_mode in ("pixels", "both") else (),
            image_size=self.image_size,
        )
        self.action_space = action_space()
        self._last_target = np.concatenate([self.robot.get_ee_position(), [_OPEN_WIDTH_M]])
        # Every reset starts from this snapshot (velocities, contacts and solver warm-start
        # included), so that a scene depends on the seed alone and not on the previous episode.
        self._initial_state = self.sim.save_state()

    # ------------------------------------------------------------------ scene
    @property
    def task_name(self) -> str:
        """The registered task name (``task_spec.name``)."""
        return self.task_spec.name

    @property
    def control_period_s(self) -> float:
        """Duration of one ``step`` [s] (panda-gym's 0.04 s)."""
        return float(self.sim.dt)

    def body_positions(self) -> dict[str, np.ndarray]:
        """Live positions [m] of ``ee`` and every body in ``TaskSpec.bodies`` (warp anchors)."""
        out = {"ee": np.asarray(self.robot.get_ee_position(), dtype=np.float64)}
        for body in self.task_spec.bodies:
            out[body] = np.asarray(self.sim.get_base_position(body), dtype=np.float64)
        return out

    def move_body(self, name: str, xyz: Any) -> dict[str, Any]:
        """Move task object ``name`` to ``xyz`` [m] mid-episode, at rest, keeping its orientation
        (the optional :class:`~oneact_gym.envs.protocol.MovableBodies` method); returns the new
        observation."""
        if name not in self.task_spec.objects:
            raise ValueError(
                f"move_body moves task objects {list(self.task_spec.objects)}; got {name!r}"
            )
        pos = np.asarray(xyz, dtype=np.float64).reshape(3)
        if not np.isfinite(pos).all():
            raise ValueError(f"move_body position must be finite; got {pos}")
        quat = np.asarray(self.sim.get_base_orientation(name), dtype=np.float64)
        self.sim.set_base_pose(name, pos, quat)
        client, uid = self.sim.physics_client, self.sim._bodies_idx[name]
        client.resetBaseVelocity(uid, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        return self._get_obs()

    def finger_width(self) -> float:
        """Current distance between the fingers [m]."""
        return float(self.robot.get_fingers_width())

    def goal_distances(self) -> np.ndarray:
        """Distance [m] of each object to its goal, in ``TaskSpec.objects`` order."""
        return np.array(
            [
                np.linalg.norm(
                    np.asarray(self.sim.get_base_position(o))
                    - np.asarray(self.sim.get_base_position(g))
                )
                for o, g in zip(self.task_spec.objects, self.task_spec.goals, strict=True)
            ]
        )

    def is_success(self, threshold: float | None = None) -> bool:
        """Every object within ``threshold`` metres (default: the env's) of its goal."""
        thr = self.success_threshold if threshold is None else float(threshold)
        return bool(np.all(self.goal_distances() < thr))

    def _sample_scene(self) -> dict[str, np.ndarray]:
        spec = self.task_spec
        t = self.task
        rng = self.np_random
        for _ in range(1000):
            if spec.name == "stack":
                noise_g = rng.uniform(t.goal_range_low, t.goal_range_high)
                pos = {
                    "target1": np.array([0.0, 0.0, _BLOCK_M / 2]) + noise_g,
                    "target2": np.array([0.0, 0.0, 3 * _BLOCK_M / 2]) + noise_g,
                    # panda-gym drops object2 from 6 cm; we put it on the table so the scene is
                    # at rest when the anchors are read.
                    "object1": np.array([0.0, 0.0, _BLOCK_M / 2])
                    + rng.uniform(t.obj_range_low, t.obj_range_high),
                    "object2": np.array([0.0, 0.0, _BLOCK_M / 2])
                    + rng.uniform(t.obj_range_low, t.obj_range_high),
                }
                pairs = [("object1", "object2"), ("object1", "target1"), ("object2", "target1")]
            else:
                pos = {"target": t._sample_goal(), "object": t._sample_object()}
                pairs = [("object", "target")]
            if all(np.linalg.norm(pos[a][:2] - pos[b][:2]) >= MIN_SEPARATION_M for a, b in pairs):
                return pos
        raise RuntimeError("could not sample a scene with separated bodies")  # pragma: no cover

    def _place(self, positions: Mapping[str, np.ndarray]) -> None:
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        # Move every body out of contact and run collision detection first: that drops the
        # contact manifolds (and their warm-start impulses) left by the previous episode, which
        # restoreState does not clear and which otherwise make the first steps differ by ~1e-6 m.
        for i, body in enumerate(self.task_spec.bodies):
            self.sim.set_base_pose(body, np.array([10.0 + i, 10.0, 10.0]), quat)
        self.sim.physics_client.performCollisionDetection()
        for body, xyz in positions.items():
            self.sim.set_base_pose(body, np.asarray(xyz, dtype=np.float64), quat)
        if self.task_spec.name == "stack":
            self.task.goal = np.concatenate([positions["target1"], positions["target2"]])
        else:
            self.task.goal = np.asarray(positions["target"], dtype=np.float64)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset robot and scene. ``options`` may place bodies: ``{"object": [x, y, z], ...}``."""
        super().reset(seed=seed)
        self.task.np_random = self.np_random
        positions = self._sample_scene()
        if options:
            positions.update(self.task_spec.check_placement(options))
        with self.sim.no_rendering():
            self.sim.restore_state(self._initial_state)
            self.robot.set_joint_angles(self._neutral)
            self.robot.control_joints(target_angles=self._neutral)
            self._place(positions)
            # Let contacts settle before anyone reads the scene (anchors, first observation).
            self.sim.step()
        self._last_target = np.concatenate([self.robot.get_ee_position(), [self.finger_width()]])
        return self._get_obs(), self._get_info()

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Drive the EE toward the absolute target ``action`` for one 0.04 s control step."""
        target = np.asarray(action, dtype=np.float64).reshape(-1)
        if target.shape != (4,):
            raise ValueError(f"action must be [x, y, z, width] (4,), got shape {target.shape}")
        if not np.all(np.isfinite(target)):
            raise ValueError(f"action contains NaN or inf: {target}")
        target = np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH)
        self._last_target = target
        command = self.controller.command(target, self.robot.get_ee_position(), self.finger_width())
        self.robot.set_action(command.astype(np.float32))
        self.sim.step()
        success = self.is_success()
        obs = self._get_obs()
        info = self._get_info(success)
        reward = 0.0 if success else -1.0
        terminated = bool(success and self.terminate_on_success)
        return obs, reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        """The iso camera at ``render_size`` pixels when ``render_mode == "rgb_array"``; with
        "human" the GUI window shows the scene already (``None``)."""
        if self.render_mode != "rgb_array":
            return None
        if self._render_renderer is None:
            self._render_renderer = Renderer(
                self.sim.physics_client, self.render_size, self._renderer_backend
            )
        return self._render_renderer.render("iso", self.robot.get_ee_position())

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent; an env left open is closed when it is
        garbage-collected or at interpreter exit)."""
        if getattr(self, "sim", None) is not None:
            for r in (self._renderer, self._render_renderer):
                if r is not None:
                    r.close()
            self._finalizer()  # disconnects now; a finalizer runs at most once
            self.sim = None

    # ------------------------------------------------------------------ helpers
    def render_cameras(self) -> dict[str, np.ndarray]:
        """Images of every configured camera (or both cameras in state mode) [uint8 HxWx3]."""
        ee = self.robot.get_ee_position()
        return {cam: self._renderer.render(cam, ee) for cam in (self.cameras or CAMERA_NAMES)}

    def _get_obs(self) -> dict[str, Any]:
        ee = self.robot.get_ee_position()
        obs: dict[str, Any] = {
            "state": np.concatenate([ee, [self.finger_width()]]).astype(np.float32)
        }
        if "scene" in self.observation_space.spaces:
            obs["scene"] = self.task_spec.scene_vector(
                {b: self.sim.get_base_position(b) for b in self.task_spec.bodies}
            )
        if "pixels" in self.observation_space.spaces:
            obs["pixels"] = {cam: self._renderer.render(cam, ee) for cam in self.cameras}
        return obs

    def _get_info(self, success: bool | None = None) -> dict[str, Any]:
        dists = self.goal_distances()
        return {
            "is_success": bool(np.all(dists < self.success_threshold))
            if success is None
            else success,
            "goal_distance": float(dists.max()),
            "target": self._last_target.astype(np.float32),
        }
