"""Run a policy trained in sim through ``FrankaEnv`` -- the hardware code path -- on the
simulated backend, with temporal ensembling, and report its success rate.

    oneact-gym run --task push --out runs/push                            # writes runs/push/model
    python examples/deploy_franka_sim.py --policy runs/push/model         # that saved policy
    python examples/deploy_franka_sim.py --train-steps 3000 --demos 100   # train one first
    python examples/deploy_franka_sim.py --expert                         # the scripted expert
    python examples/deploy_franka_sim.py --obs pixels --demos 100 --train-steps 6000  # cameras

``--obs pixels`` is what a robot runs: the policy reads the two cameras (``wrist``, ``iso``, laid
out as in training: the simulated backend renders them as the sim tasks do) and the joints'
state, not the scene vector. A policy trained with ``oneact-gym run --obs pixels`` deploys the
same way (``--policy runs/push_pixels/model``): a saved policy sets the env's input and image
side (``--obs`` and ``--image-size`` override them).

``--policy`` takes a saved policy folder (``oneact-gym run`` writes ``OUT/model``), a training
output folder (``oneact-gym train --out OUT`` writes ``OUT/best``, which is loaded) or an
exported ``.onnx`` file (``oneact-gym export POLICY OUT.onnx --format onnx``, run by
onnxruntime: what a robot computer without PyTorch runs). Without
``--policy`` a small policy is trained first in a temporary folder, removed at the end.

On a real robot the only change is the env (``--config my_robot.toml`` builds it with
``FrankaEnv.from_config``); there is no success signal there, so the operator is asked after
each episode:

    python examples/deploy_franka_sim.py --config my_robot.toml --policy runs/robot_push
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import oneact_gym
from oneact_gym.envs import FrankaEnv
from oneact_gym.policies.config import PRESET_IMAGE_SIZE
from oneact_gym.tasks import ENV_IDS, task_names


class PlanChunker:
    """The augmenter's warped demo as a chunking "policy": chunk = the next H plan targets.

    Used as the scripted expert when no trained policy is at hand. Call :meth:`start` with
    the plan of each new episode and set :attr:`t` to the current step before each query.
    """

    def __init__(self, chunk_size: int = 25) -> None:
        self.chunk_size = int(chunk_size)
        self._plan: np.ndarray | None = None
        self.t = 0

    def start(self, plan: np.ndarray) -> None:
        self._plan, self.t = np.asarray(plan, dtype=np.float32), 0

    def predict_chunk(self, observation: Any) -> np.ndarray:
        assert self._plan is not None, "call start(plan) first"
        idx = np.minimum(np.arange(self.t, self.t + self.chunk_size), len(self._plan) - 1)
        return self._plan[idx][None]


def run_policy(
    env: gym.Env,
    policy: Any,
    episodes: int = 10,
    mode: str = "adaptive+reset",
    seed: int = 1000,
    max_steps: int | None = None,
    expert: PlanChunker | None = None,
    demo: Any = None,
) -> dict[str, Any]:
    """Roll ``policy`` (``predict_chunk``) out with :class:`TemporalEnsembleWrapper` on ``env``.

    Success is ``info["is_success"]`` at any step (the simulated backend's sim). Returns the
    success rate and the safety and timing figures summed over the episodes.
    """
    from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper

    base: FrankaEnv = env.unwrapped  # type: ignore[assignment]
    planner = DemoAugmentationEnv(env, demo) if expert is not None else None
    ens = TemporalEnsembleWrapper(policy, mode=mode)
    horizon = max_steps or base.max_episode_steps
    wins, clamps, stops, jitter = 0, 0, 0, 0.0
    for i in range(episodes):
        if planner is not None:
            obs, info = planner.reset(seed=seed + i)
            expert.start(info["plan"])  # type: ignore[union-attr]
        else:
            obs, info = env.reset(seed=seed + i)
        success = bool(info.get("is_success", False))
        measured = "is_success" in info
        for t in range(horizon):
            if expert is not None:
                expert.t = t
            action, _ = ens.predict(obs, episode_start=np.array([t == 0]))
            obs, _, terminated, truncated, info = env.step(action)
            success = success or bool(info.get("is_success", False))
            if terminated or truncated:
                break
        if not measured:  # a real robot: the operator says
            success = bool(base.operator.label(env, None))
        s = info["safety"]
        clamps += s["step_clamps"] + s["box_clamps"] + s["floor_clamps"]
        stops += s["stops"]
        jitter = max(jitter, info["timing"]["max_abs_jitter_s"])
        wins += int(success)
    return {
        "success_rate": wins / max(episodes, 1),
        "episodes": episodes,
        "clamps": clamps,
        "stops": stops,
        "max_abs_jitter_s": jitter,
    }


def train_quick_policy(
    task: str,
    demos: int,
    steps: int,
    out: Path,
    progress: bool = True,
    obs: str = "state",
    image_size: int = PRESET_IMAGE_SIZE["cpu-pixels"],
    **overrides: Any,
):
    """Augment ``demos`` sim demos and train a small ACT on them: state input, or with
    ``obs="pixels"`` the two cameras (recorded with the scene too, as ``run --obs pixels``
    does; the policy reads only the cameras and the joints' state)."""
    from oneact_gym.wrappers import DemoAugmentationEnv

    from oneact_gym.policies import ActionChunkPolicy

    data = out / "data"
    kw = {} if obs == "state" else {"obs_mode": "both", "image_size": image_size}
    aug = DemoAugmentationEnv(gym.make(ENV_IDS[task], **kw), oneact_gym.bundled_demo(task))
    aug.generate(demos, data, seed=0, progress_bar=progress)
    aug.close()
    preset = "cpu" if obs == "state" else "cpu-pixels"
    policy = ActionChunkPolicy.from_dataset(data, preset=preset, device="cpu", **overrides)
    policy.learn(data, steps, progress_bar=progress, tensorboard_log=None)
    return policy.save(out / "policy")


def load_saved(path: str) -> tuple[Any, str, int | None]:
    """``(policy, obs_mode, image_side)`` of a saved policy folder or ``.onnx`` file: what the
    env must give it (``"pixels"`` and the image side [px] for a camera policy; ``"both"`` for
    one that also reads the scene vector, which only a sim has)."""
    from oneact_gym.policies.factory import load_chunk_policy

    policy, kw, _, _ = load_chunk_policy(path, device="cpu")
    return policy, kw["obs_mode"], kw.get("image_size")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="push", choices=task_names())
    p.add_argument(
        "--policy", default=None, help="saved policy folder (e.g. runs/push/model of `run`)"
    )
    p.add_argument("--expert", action="store_true", help="run the scripted expert instead")
    p.add_argument("--demos", type=int, default=100, help="demos to train on (no --policy)")
    p.add_argument("--train-steps", type=int, default=3000)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--mode", default="adaptive+reset", help="ensembling mode")
    p.add_argument("--realtime", action="store_true", help="run the loop on the wall clock")
    p.add_argument("--config", default=None, help="hardware config: run on that robot")
    p.add_argument(
        "--obs", default=None, choices=("state", "pixels", "both"),
        help="policy input on the sim backend (default: the --policy's; else state)",
    )  # fmt: skip
    p.add_argument(
        "--image-size", type=int, default=None,
        help="camera image side [px] (default: the --policy's; else "
        f"{PRESET_IMAGE_SIZE['cpu-pixels']}, as `run --obs pixels`)",
    )  # fmt: skip
    args = p.parse_args()

    saved, obs, side = None, args.obs or "state", args.image_size
    if args.policy is not None and not args.expert:
        try:  # the policy says what the env must give it: cameras and their image side
            saved, policy_obs, policy_side = load_saved(args.policy)
        except (OSError, ValueError, ImportError) as exc:  # one line naming the file and the fix
            p.exit(2, f"{p.prog}: error: {exc}\n")
        obs, side = args.obs or policy_obs, args.image_size or policy_side
    side = side or PRESET_IMAGE_SIZE["cpu-pixels"]
    if args.config:
        if args.policy is None:
            p.error("--config needs --policy (train in sim or on robot data first)")
        env = FrankaEnv.from_config(args.config)
    else:
        env = gym.make(
            "OneAct/FrankaSimulated-v0",
            task=args.task,
            obs_mode=obs,
            image_size=side,
            realtime=args.realtime,
        )
    with env.unwrapped:
        if args.expert:
            result = run_policy(
                env,
                (expert := PlanChunker()),
                args.episodes,
                args.mode,
                expert=expert,
                demo=oneact_gym.bundled_demo(args.task),
            )
            what = "scripted expert"
        else:
            from oneact_gym.policies import ActionChunkPolicy

            if saved is None:
                # the weights are in memory once loaded: the folder goes when training is done
                with tempfile.TemporaryDirectory(prefix="deploy_franka_sim_") as tmp:
                    folder = train_quick_policy(
                        args.task, args.demos, args.train_steps, Path(tmp),
                        obs=obs, image_size=side,
                    )  # fmt: skip
                    policy = ActionChunkPolicy.load(folder, device="cpu", env=env)
                what = f"{obs} policy trained {args.train_steps} steps on {args.demos} demos"
            else:
                policy = saved
                check = getattr(policy, "check_env", None)
                try:  # ours checks its spaces against the env's (ONNX files are checked by shape)
                    if check is not None:
                        check(env)
                except ValueError as exc:
                    p.exit(2, f"{p.prog}: error: {args.policy}: {exc}\n")
                kind = "ONNX policy" if args.policy.endswith(".onnx") else "policy"
                what = f"{kind} {args.policy} ({obs}{f', {side} px' if obs == 'pixels' else ''})"
            result = run_policy(env, policy, args.episodes, args.mode)
    where = "real robot" if args.config else "simulated backend"
    print(
        f"{what} on FrankaEnv ({where}, {args.task}, {args.mode}): success "
        f"{100 * result['success_rate']:.0f} % of {result['episodes']} episodes, "
        f"{result['clamps']} safety clamps, {result['stops']} stops, max jitter "
        f"{1000 * result['max_abs_jitter_s']:.1f} ms"
    )


if __name__ == "__main__":
    main()
