"""Acceptance rate and seconds per accepted demo of ``DemoAugmentationEnv.generate``.

For each task, generates ``--demos`` accepted episodes from the bundled demo with 1 worker and
with ``--workers`` workers in the same run (fresh folders), and prints a Markdown table with the
acceptance rate at the recording threshold and the speed ratio.

    python benchmarks/augment_speed.py --demos 50 --obs both --workers 2
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import gymnasium as gym
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.envs import ENV_IDS
from oneact_gym.envs.panda import PANDA_TASKS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--demos", type=int, default=50)
    parser.add_argument("--obs", default="both", choices=("state", "pixels", "both"))
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threshold", type=float, default=0.02)
    parser.add_argument("--blend-steps", type=int, default=0)
    parser.add_argument(
        "--robot-meshes", default="coarse", choices=("coarse", "detailed"),
        help="how the arm is drawn in camera images (oneact_gym/envs/cameras.py)",
    )  # fmt: skip
    args = parser.parse_args()

    rows = []
    root = Path(tempfile.mkdtemp(prefix="oneact_augbench_"))
    try:
        for task in args.tasks:
            res = {}
            for workers in (1, args.workers):
                meshes = {"robot_meshes": args.robot_meshes} if task in PANDA_TASKS else {}
                env = gym.make(
                    ENV_IDS[task], obs_mode=args.obs, image_size=args.image_size, **meshes
                )
                aug = DemoAugmentationEnv(
                    env,
                    oneact_gym.bundled_demo(task),
                    record_threshold=args.threshold,
                    blend_steps=args.blend_steps,
                )
                res[workers] = aug.generate(
                    args.demos,
                    root / f"{task}_{workers}",
                    seed=0,
                    workers=workers,
                    progress_bar=False,
                )
                aug.close()
                print(res[workers].summary(), flush=True)
            one, many = res[1], res[args.workers]
            rows.append(
                f"| {task} | {one.accepted}/{one.attempts} = {100 * one.acceptance_rate:.1f} % "
                f"| {one.seconds_per_accepted:.2f} | {many.seconds_per_accepted:.2f} "
                f"| {one.seconds_per_accepted / many.seconds_per_accepted:.2f}x |"
            )
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print()
    print(
        f"obs={args.obs}, image_size={args.image_size}, robot_meshes={args.robot_meshes}, "
        f"threshold={args.threshold} m, "
        f"blend_steps={args.blend_steps}, {args.demos} accepted demos per run"
    )
    print(
        f"| task | acceptance | s/accepted, 1 worker | s/accepted, {args.workers} workers "
        "| speed-up |"
    )
    print("|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
