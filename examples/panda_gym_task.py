"""An env we did not write -- panda-gym's own ``PandaPickAndPlace-v3`` and ``PandaPush-v3`` -- as
oneact-gym tasks, taken through the CLI.

``PandaGymTaskEnv`` holds panda-gym's env inside a ``gym.Env`` of its own (the protocol is read
from ``env.unwrapped``, so a ``gym.Wrapper`` would not do) and adds what the task-env protocol
asks (``docs/custom_env.md``): absolute end-effector targets through the proportional
controller, ``body_positions``, ``goal_distances``, ``reset(options=)`` placing the block and the
goal, and a reset that depends on the seed alone (panda-gym's own reset keeps PyBullet's contact
caches from the previous episode, so the same seed gives trajectories millimetres apart;
``check_task_env(env, deep=True)`` catches that). Importing this file registers the tasks
``panda_gym_pnp`` and ``panda_gym_push``::

    python examples/panda_gym_task.py --task panda_gym_pnp --save-demo pg_pnp.json
    oneact-gym --import examples/panda_gym_task.py run --task panda_gym_pnp --demo pg_pnp.json

State observations only (panda-gym renders one camera, not the two our camera policies read).
Units: metres, panda-gym's 0.04 s control steps.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401 -- registers panda-gym's envs

from oneact_gym import TaskSpec, check_task_env, register_task
from oneact_gym.envs.controller import DEFAULT_K_POS, ProportionalController
from oneact_gym.envs.spaces import observation_space

OPEN_M = 0.08  # the Panda's fingers fully open [m]
BLOCK_Z_M = 0.02  # a 4 cm block's centre on the table [m]
_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


class PandaGymTaskEnv(gym.Env):
    """panda-gym's ``PandaPickAndPlace-v3`` / ``PandaPush-v3`` with absolute EE targets.

    Args:
        task: the registered oneact-gym task (``panda_gym_pnp`` or ``panda_gym_push``).
        panda_id: the panda-gym env id inside.
        obs_mode: ``"state"`` only (see the module docstring).
        image_size: accepted for the commands' sake; unused.
        terminate_on_success: end an episode at its first success.
        k_pos, k_grip: the proportional controller's gains [1/m].
    """

    metadata = {"render_modes": []}
    cameras: tuple[str, ...] = ()
    control_period_s = 0.04
    supports_worker_processes = True
    default_success_fn = None

    def __init__(
        self,
        task: str = "panda_gym_pnp",
        panda_id: str = "PandaPickAndPlace-v3",
        obs_mode: str = "state",
        image_size: int = 96,
        terminate_on_success: bool = True,
        k_pos: float = DEFAULT_K_POS,
        k_grip: float = 3.0,
    ) -> None:
        if obs_mode != "state":
            raise ValueError(f"PandaGymTaskEnv gives state observations only, got obs_mode="
                             f"{obs_mode!r} (use --obs state)")  # fmt: skip
        from oneact_gym.tasks import get_task

        self.task_spec = get_task(task)
        self.obs_mode, self.image_size = "state", int(image_size)
        self.terminate_on_success = bool(terminate_on_success)
        self.controller = ProportionalController(k_pos=k_pos, k_grip=k_grip)
        self.inner = gym.make(panda_id).unwrapped  # panda-gym's RobotTaskEnv, no time limit
        self.sim, self.robot, self.task = self.inner.sim, self.inner.robot, self.inner.task
        self._grips = not self.robot.block_gripper
        self.observation_space = observation_space(scene_dim=self.task_spec.scene_dim)
        self.action_space = gym.spaces.Box(
            np.array([-0.35, -0.35, 0.0, 0.0], np.float32),
            np.array([0.35, 0.35, 0.35, OPEN_M], np.float32),
        )
        self._initial = self.sim.save_state()  # every reset starts from this snapshot

    # --- the task-env protocol
    def body_positions(self) -> dict[str, np.ndarray]:
        """Live ``[x, y, z]`` [m] of the hand ("ee"), the block ("object") and the goal."""
        return {
            "ee": np.asarray(self.robot.get_ee_position(), dtype=np.float64),
            "object": np.asarray(self.sim.get_base_position("object"), dtype=np.float64),
            "target": np.asarray(self.task.goal, dtype=np.float64).copy(),
        }

    def goal_distances(self) -> np.ndarray:
        """Block-to-goal distance [m]."""
        pos = self.body_positions()
        return np.array([np.linalg.norm(pos["object"] - pos["target"])])

    def finger_width(self) -> float:
        """Finger opening [m] (the recorder stores it)."""
        return float(self.robot.get_fingers_width()) if self._grips else 0.0

    # --- gymnasium
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # panda-gym draws the scene from the seed; a fixed seed when none is given keeps every
        # draw coming from this env's own generator
        draw = int(self.np_random.integers(2**31)) if seed is None else seed
        self.sim.restore_state(self._initial)
        self.inner.reset(seed=draw)
        # panda-gym's robot.reset sets the joint angles but leaves the motors driving towards
        # the previous episode's last targets: point them at the neutral pose too
        self.robot.control_joints(target_angles=self.robot.neutral_joint_values)
        placed = self.task_spec.check_placement(options or {})
        scene = {"object": self.sim.get_base_position("object"), "target": self.task.goal}
        scene.update({k: np.asarray(v, dtype=np.float64) for k, v in placed.items()})
        # Out of contact, collision detection, back: drops the contact manifolds (and their
        # warm-start impulses) that restore_state keeps from the previous episode.
        for i, body in enumerate(("object", "target")):
            self.sim.set_base_pose(body, np.array([10.0 + i, 10.0, 10.0]), _QUAT)
        self.sim.physics_client.performCollisionDetection()
        for body, xyz in scene.items():
            self.sim.set_base_pose(body, np.asarray(xyz, dtype=np.float64), _QUAT)
        self.task.goal = np.asarray(scene["target"], dtype=np.float64)
        self.sim.step()
        return self._obs(), self._info()

    def step(self, action):
        target = np.clip(
            np.asarray(action, np.float64), self.action_space.low, self.action_space.high
        )
        pos = self.body_positions()
        u = self.controller.command(target, pos["ee"], self.finger_width())
        self.robot.set_action(u if self._grips else u[:3])  # panda-gym: 0.05 m per unit
        self.sim.step()
        info = self._info()
        terminated = info["is_success"] and self.terminate_on_success
        return self._obs(), 0.0 if info["is_success"] else -1.0, terminated, False, info

    def close(self) -> None:
        self.inner.close()

    def _obs(self) -> dict[str, np.ndarray]:
        pos = self.body_positions()
        return {
            "state": np.r_[pos["ee"], self.finger_width()].astype(np.float32),
            "scene": self.task_spec.scene_vector(pos),
        }

    def _info(self) -> dict[str, bool]:
        return {"is_success": bool(self.goal_distances()[0] < self.task_spec.success_threshold_m)}


PNP = TaskSpec(
    name="panda_gym_pnp",
    env_id="Example/PandaGymPickAndPlace-v0",
    entry_point=f"{__name__}:PandaGymTaskEnv",
    bodies=("object", "target"),
    objects=("object",),
    goals=("target",),
    success_threshold_m=0.05,  # panda-gym's distance_threshold
    record_steps=50,
    max_episode_steps=100,
    env_kwargs={"panda_id": "PandaPickAndPlace-v3"},
    description="panda-gym's own PandaPickAndPlace-v3 (examples/panda_gym_task.py)",
)
PUSH = dataclasses.replace(
    PNP,
    name="panda_gym_push",
    env_id="Example/PandaGymPush-v0",
    env_kwargs={"panda_id": "PandaPush-v3"},
    push_segments=("target",),
    description="panda-gym's own PandaPush-v3 (examples/panda_gym_task.py)",
)
for _spec in (PNP, PUSH):  # importing the file registers the tasks (oneact-gym --import)
    register_task(_spec, replace=True)


def record_demo(env: gym.Env, seed: int = 0):
    """One demonstration through ``DemoRecorder``, by a straight-line operator: pick the block
    and carry it onto the goal (pick-and-place), or push it there with closed fingers."""
    from oneact_gym.demo.recording import DemoRecorder

    base = env.unwrapped
    push = base.task_spec.name == "panda_gym_push"
    goal = [0.08, -0.06, BLOCK_Z_M] if push else [0.08, -0.06, 0.12]
    rec = DemoRecorder(env, source="examples/panda_gym_task.py straight-line operator")
    rec.start(seed=seed, options={"object": [-0.08, 0.06, BLOCK_Z_M], "target": goal})

    def go(to, width, n):
        start = base.body_positions()["ee"]
        for tau in np.linspace(0, 1, n + 1)[1:]:
            rec.step(start + (np.asarray(to, dtype=np.float64) - start) * tau, width)

    block, goal = base.body_positions()["object"], base.body_positions()["target"]
    if push:  # behind the block, down, through it onto the goal
        away = (block - goal)[:2] / np.linalg.norm((block - goal)[:2])
        behind = np.r_[block[:2] + 0.06 * away, BLOCK_Z_M]
        go(behind + [0, 0, 0.06], 0.0, 25)
        go(behind, 0.0, 12)
        rec.mark_anchor("object")
        go(np.r_[goal[:2] + 0.025 * away, BLOCK_Z_M], 0.0, 45)
        rec.mark_anchor("target")
        go(base.body_positions()["ee"], 0.0, 8)
    else:  # above the block, down, close, carry to the goal, hold
        go(block + [0, 0, 0.08], OPEN_M, 25)
        go(block, OPEN_M, 15)
        rec.mark_anchor("object")
        go(block, 0.0, 12)
        go(goal, 0.0, 45)
        rec.mark_anchor("target")
        go(goal, 0.0, 8)
    return rec.finish()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="panda_gym_pnp", choices=[PNP.name, PUSH.name])
    parser.add_argument("--save-demo", required=True, help="where to write the demonstration")
    args = parser.parse_args()
    spec = PNP if args.task == PNP.name else PUSH
    env = gym.make(spec.env_id, terminate_on_success=False)
    check_task_env(env, deep=True)  # the protocol, and a reset that depends on the seed alone
    demo = record_demo(env)
    env.close()
    print(f"demonstration: {demo.save(args.save_demo)} ({len(demo)} samples)")


if __name__ == "__main__":
    main()
