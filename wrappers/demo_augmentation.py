"""``DemoAugmentationEnv``: one demonstration in, many successful replayed demonstrations out.

On every ``reset`` the wrapped task env samples a scene (its own seeded sampling), the
demonstration is warped piecewise onto the live bodies (:func:`oneact_gym.augment.warp.warp_demo`)
and
resampled to the replay length (:func:`oneact_gym.augment.warp.resample_plan`). The plan is exposed
in
``info["plan"]`` and, step by step, as ``info["expert_action"]`` / :meth:`expert_action`, so the
wrapper doubles as a scripted expert for other tools.

:meth:`DemoAugmentationEnv.replay` replays a plan through the env's own proportional
controller, records each step's observation and the commanded absolute target (the action
label, "as if human-controlled") and accepts the episode only if it ends within the recording
threshold (2 cm by default, stricter than the evaluation's 5 / 4 cm).
:meth:`DemoAugmentationEnv.generate` hands those replays to the dataset-generation loop
(:func:`oneact_gym.augment.generation.generate_dataset`: attempt order, worker processes, resume,
crash-safe files).

The wrapped env must implement :class:`oneact_gym.envs.protocol.TaskEnv` (checked at
construction, one line per missing piece). The wrapper reads only protocol members and owns
only its own state (the plan and its clock): it changes nothing on the env it wraps.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

from oneact_gym.augment.generation import (
    AugmentationReport,
    attempt_seed,
    check_counts,
    generate_dataset,
)
from oneact_gym.augment.warp import DEFAULT_SMOOTHING_M, resample_plan, warp_demo
from oneact_gym.data.episodes import DATASET_VERSION, Episode
from oneact_gym.demo.value import Demonstration
from oneact_gym.envs.protocol import check_task_env

__all__ = [
    "DEFAULT_RECORD_THRESHOLD_M",
    "AugmentationReport",
    "DemoAugmentationEnv",
    "attempt_seed",
]

#: recording success distance of every object to its goal [m]
DEFAULT_RECORD_THRESHOLD_M = 0.02


class DemoAugmentationEnv(gym.Wrapper, RecordConstructorArgs):
    """Replays a demonstration, warped onto each new scene, through a task env.

    Args:
        env: a task env implementing :class:`oneact_gym.envs.protocol.TaskEnv`
            (``gym.make("OneAct/Push-v0", ...)``, or ``FrankaEnv``). It is not modified: a
            replay runs its full plan whatever ``terminated`` says, so ``terminate_on_success``
            may stay on.
        demo: the single demonstration (its task must match the env's).
        replay_steps: plan length [control steps]; default the task's recording length
            (50 push / pick-and-place, 100 stack, as the published code).
        record_threshold: an episode is kept if every object ends within this distance of its
            goal [m].
        blend_steps: demo samples on each side of a segment boundary over which consecutive
            segment transforms are blended (0 = the paper's plain piecewise warp).
        smoothing: RMS tolerance of the smoothing spline used for resampling [m].
        success_fn: decides acceptance instead of ``record_threshold``: called as
            ``success_fn(env, episode)`` after each replay, returns ``True`` / ``False``, or
            ``None`` to replay the same scene again. Default: the env's
            ``default_success_fn`` if it has one (the hardware env asks its operator), else the
            threshold on ``goal_distances()``.

    Raises:
        TaskEnvError: ``env`` lacks part of the protocol (one line per missing piece).
        ValueError: the demo's task is not the env's, or an argument is out of range.
    """

    def __init__(
        self,
        env: gym.Env,
        demo: Demonstration,
        replay_steps: int | None = None,
        record_threshold: float = DEFAULT_RECORD_THRESHOLD_M,
        blend_steps: int = 0,
        smoothing: float = DEFAULT_SMOOTHING_M,
        success_fn: Callable[[gym.Env, Episode], bool | None] | None = None,
    ) -> None:
        RecordConstructorArgs.__init__(
            self,
            demo=demo,
            replay_steps=replay_steps,
            record_threshold=record_threshold,
            blend_steps=blend_steps,
            smoothing=smoothing,
            success_fn=success_fn,
        )
        gym.Wrapper.__init__(self, env)
        check_task_env(env)
        task = env.unwrapped.task_spec
        if not isinstance(demo, Demonstration):
            raise TypeError(f"demo must be a oneact_gym.Demonstration, got {type(demo).__name__}")
        if demo.task != task.name:
            raise ValueError(
                f"the demo records task {demo.task!r} but the env is {task.name!r}: "
                "use the matching env or demo"
            )
        self.demo = demo
        self._demo_hash = demo.hash()  # written into every episode: compute it once
        self.replay_steps = int(replay_steps or task.record_steps)
        if self.replay_steps < 2:
            raise ValueError(f"replay_steps must be >= 2 control steps, got {replay_steps}")
        if not record_threshold > 0:
            raise ValueError(f"record_threshold must be > 0 metres, got {record_threshold}")
        self.record_threshold = float(record_threshold)
        self.blend_steps = int(blend_steps)
        self.smoothing = float(smoothing)
        self.success_fn = success_fn or env.unwrapped.default_success_fn
        self._plan: np.ndarray | None = None
        self._t = 0

    # ------------------------------------------------------------------ gym API
    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env, warp the demo onto the new scene and start the plan."""
        obs, info = self.env.reset(**kwargs)
        live = self.env.unwrapped.body_positions()
        waypoints = warp_demo(self.demo, live, blend_steps=self.blend_steps)
        self._plan = resample_plan(
            waypoints,
            self.demo.times,
            self.replay_steps,
            end_wait_portion=self.demo.end_wait_portion,
            smoothing=self.smoothing,
        ).astype(np.float32)
        self._t = 0
        info = dict(info)
        info["plan"] = self._plan.copy()
        info["expert_action"] = self.expert_action()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env with ``action`` (any action: the plan only advances its clock)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        info = dict(info)
        info["expert_action"] = self.expert_action()
        info["plan_done"] = self._t >= self.replay_steps
        return obs, reward, terminated, truncated, info

    @property
    def plan(self) -> np.ndarray:
        """The current replay plan, (replay_steps, 4) absolute ``[x, y, z, width]`` [m]."""
        if self._plan is None:
            raise RuntimeError("call reset() first: the plan is made for the scene at reset")
        return self._plan

    def expert_action(self) -> np.ndarray:
        """The plan's target for the current step (the last one once the plan has ended)."""
        plan = self.plan
        return plan[min(self._t, len(plan) - 1)].copy()

    # ------------------------------------------------------------------ replay
    def replay(self, seed: int) -> tuple[bool, float, Episode]:
        """Replay the warped demo on the scene of ``seed`` and record it.

        Returns:
            ``(accepted, final_error_m, episode)``: whether every object ended within
            ``record_threshold`` (or what ``success_fn`` said; a ``None`` verdict replays the
            scene again), the largest final object-goal distance [m] (NaN where the env does
            not measure it), and the record (observation before each step, commanded target
            as the action).
        """
        while True:
            accepted, error, episode = self._replay_once(seed)
            if self.success_fn is None:
                return accepted, error, episode
            verdict = self.success_fn(self.env, episode)
            if verdict is not None:
                accepted = bool(verdict)
                attrs = {**episode.attrs, "success": accepted}
                episode = Episode(
                    episode.qpos, episode.action, episode.scene, episode.images, attrs
                )
                return accepted, error, episode

    def _replay_once(self, seed: int) -> tuple[bool, float, Episode]:
        base = self.env.unwrapped
        task = base.task_spec
        obs, _ = self.reset(seed=seed)
        plan = self.plan
        n = len(plan)
        qpos = np.empty((n, 4), np.float32)
        scene = np.empty((n, task.scene_dim), np.float32)
        images: dict[str, np.ndarray] = {}
        if "pixels" in obs:
            images = {
                cam: np.empty((n, *img.shape), np.uint8) for cam, img in obs["pixels"].items()
            }
        actions = np.empty((n, 4), np.float32)
        for t in range(n):
            qpos[t] = obs["state"]
            scene[t] = task.scene_vector(base.body_positions())
            for cam in images:
                images[cam][t] = obs["pixels"][cam]
            action = np.clip(plan[t], base.action_space.low, base.action_space.high)
            actions[t] = action
            # `terminated` is ignored on purpose: the recording is the whole plan, and a task
            # env keeps stepping after a successful step (see envs/protocol.py)
            obs, _, _, _, info = self.step(action)
            if info.get("safety", {}).get("stopped"):
                raise RuntimeError(
                    f"the env stopped the replay of scene {seed} at step {t}: "
                    f"{info['safety'].get('stop_reason')}"
                )
        dists = base.goal_distances()
        error = float(np.max(dists)) if dists is not None else float("nan")
        accepted = bool(error < self.record_threshold)
        episode = Episode(
            qpos=qpos,
            action=actions,
            scene=scene,
            images=images,
            attrs={
                "task": task.name,
                "seed": int(seed),
                "success": accepted,
                "final_error_m": error,
                "demo_hash": self._demo_hash,
                "version": DATASET_VERSION,
                "control_period_s": float(base.control_period_s),
            },
        )
        return accepted, error, episode

    # ------------------------------------------------------------------ datasets
    def generate(
        self,
        n_success: int,
        out_dir: str | os.PathLike,
        seed: int = 0,
        workers: int = 1,
        max_attempts: int | None = None,
        progress_bar: bool = True,
    ) -> AugmentationReport:
        """Replay warped demos until ``out_dir`` holds ``n_success`` accepted episodes.

        Attempt ``i`` uses the scene seed :func:`attempt_seed` ``(seed, i)``; episodes are
        accepted in attempt order, so the dataset is the same for any ``workers``. Each episode
        is written atomically as ``episode_<k>.hdf5``; rerunning the same call after a crash
        resumes after the last valid episode and tops the folder up to exactly ``n_success``.
        The loop is :func:`oneact_gym.augment.generation.generate_dataset`.

        Args:
            n_success: episodes the folder must hold at the end.
            out_dir: dataset folder (created if missing).
            seed: base seed of the scene sequence.
            workers: replay processes (each rebuilds the env with ``gym.make(env.spec)`` and
                has its own PyBullet client). From a script, call this under
                ``if __name__ == "__main__":``: every worker re-imports the script.
            max_attempts: stop after this many replays in this call (default ``20 * needed``).
            progress_bar: show a tqdm bar.

        Raises:
            DatasetError: ``out_dir`` holds a dataset made with another task, demo, seed or
                observation settings.
            ValueError: ``workers > 1`` with an env that cannot be rebuilt in a process.
            ReplayWorkerError: a worker failed to start or died (one line with the fix).
        """
        check_counts(n_success, workers)
        return generate_dataset(
            self.replay,
            self.dataset_meta(seed),
            n_success,
            out_dir,
            workers=workers,
            worker_env_spec=self.worker_env_spec() if workers > 1 else None,
            max_attempts=max_attempts,
            progress_bar=progress_bar,
            desc=f"augment {self.demo.task}",
        )

    def dataset_meta(self, seed: int) -> dict[str, Any]:
        """The ``meta.json`` of a dataset this wrapper generates with ``seed``.

        Its :data:`~oneact_gym.augment.generation.IDENTITY_KEYS` are what
        :func:`~oneact_gym.augment.generation.check_dataset_matches` compares with a folder.
        """
        from oneact_gym._version import __version__

        base = self.env.unwrapped
        return {
            "format": "oneact-gym-dataset",
            "version": DATASET_VERSION,
            "task": base.task_spec.name,
            "env_id": self.env.spec.id if self.env.spec is not None else None,
            "obs_mode": base.obs_mode,
            "cameras": list(base.cameras),
            "image_size": base.image_size,
            # how the arm is drawn in the images (envs/cameras.py): an identity key, ``None``
            # without cameras (state datasets made before the key existed still match)
            "robot_meshes": getattr(base, "robot_meshes", None) if base.cameras else None,
            # camera poses and goal colours (envs/cameras.py): images made before the iso view
            # was framed on the workspace (#13) are other images
            "camera_layout": getattr(base, "camera_layout", None) if base.cameras else None,
            "control_period_s": float(base.control_period_s),
            "k_pos": base.controller.k_pos,
            "k_grip": base.controller.k_grip,
            "replay_steps": self.replay_steps,
            "record_threshold_m": self.record_threshold,
            "blend_steps": self.blend_steps,
            "smoothing_m": self.smoothing,
            "seed": int(seed),
            "demo_source": self.demo.source,
            "demo_hash": self._demo_hash,
            "attempts": 0,
            "next_attempt": 0,
            "n_episodes": 0,
            "oneact_gym_version": __version__,
        }

    def worker_env_spec(self) -> gym.envs.registration.EnvSpec:
        """The spec a worker process rebuilds this wrapper (and its env) from.

        It is this wrapper's own gymnasium spec (the env's, plus every wrapper's recorded
        arguments), without ``render_mode``: workers do not render.

        Raises:
            ValueError: the env drives a real robot, acceptance is a ``success_fn``, the env
                was not made with ``gym.make``, or a wrapper does not record its arguments.
        """
        if not self.env.unwrapped.supports_worker_processes:
            raise ValueError("this env drives one real robot: use workers=1")
        if self.success_fn is not None:
            raise ValueError("a success_fn (operator labels) needs workers=1")
        spec = self.spec
        if spec is None:
            raise ValueError(
                "workers > 1 rebuild the env in each process with gym.make(env.spec), and this "
                "env has no spec: build it with gym.make (e.g. gym.make('OneAct/Push-v0', ...)) "
                "or use workers=1"
            )
        opaque = [w.name for w in spec.additional_wrappers if w.kwargs is None]
        if opaque:
            raise ValueError(
                f"workers > 1 rebuild the env from env.spec, and the wrappers {opaque} do not "
                "record their arguments: make them inherit gymnasium.utils."
                "RecordConstructorArgs, or use workers=1"
            )
        *inner, own = spec.additional_wrappers  # the last one is this wrapper
        # the settings as they are now (what dataset_meta records), not as constructed
        own = dataclasses.replace(
            own,
            kwargs={
                **own.kwargs,
                "demo": self.demo,
                "replay_steps": self.replay_steps,
                "record_threshold": self.record_threshold,
                "blend_steps": self.blend_steps,
                "smoothing": self.smoothing,
            },
        )
        kwargs = {k: v for k, v in spec.kwargs.items() if k != "render_mode"}
        return dataclasses.replace(spec, kwargs=kwargs, additional_wrappers=(*inner, own))
