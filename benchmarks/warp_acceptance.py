"""Acceptance of plain vs blended piecewise warps on the same scenes (state obs, no writing).

Replays the bundled demo of each task on ``--scenes`` seeded scenes for every ``--blend``
setting and prints the share that ends within the recording threshold (2 cm) and within the
evaluation threshold (5 cm push / pick-and-place, 4 cm per block stack).

    python benchmarks/warp_acceptance.py --scenes 100 --blend 0 4 10
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.augment import attempt_seed
from oneact_gym.envs import ENV_IDS, TASKS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--blend", type=int, nargs="+", default=[0, 4, 10])
    args = parser.parse_args()
    print(f"{args.scenes} scenes per cell (seeds attempt_seed(0, i)), bundled demos")
    print("| task | blend_steps | within 2 cm | within eval threshold | median final error [cm] |")
    print("|---|---|---|---|---|")
    for task in args.tasks:
        for blend in args.blend:
            aug = DemoAugmentationEnv(
                gym.make(ENV_IDS[task]), oneact_gym.bundled_demo(task), blend_steps=blend
            )
            errors = np.array([aug.replay(attempt_seed(0, i))[1] for i in range(args.scenes)])
            aug.close()
            thr = TASKS[task].success_threshold_m
            print(
                f"| {task} | {blend} | {100 * np.mean(errors < 0.02):.0f} % "
                f"| {100 * np.mean(errors < thr):.0f} % | {100 * np.median(errors):.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
