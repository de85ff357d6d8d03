"""Acceptance of demos recorded through `oneact-gym record` against the bundled demos.

For each task, a scripted keyboard operator (oneact_gym.teleop.scripted.keyboard_events: keys
held tick by tick at the session's speeds, space to grasp / release, M where the goal is in the
air) records one demo headless through the events device in the scene of each ``--record-seeds``
seed; each demo, and the bundled demo, is then replayed warped onto ``--scenes`` seeded scenes
(attempt_seed(0, i), as augmentation draws them) and the share within 2 cm is printed.

    python benchmarks/record_acceptance.py --scenes 50 --record-seeds 3 4
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.augment import attempt_seed
from oneact_gym.envs import ENV_IDS
from oneact_gym.teleop.events import EventsDevice
from oneact_gym.teleop.scripted import keyboard_events
from oneact_gym.teleop.session import RecordSession, TeleopDriver

PANDA = ("push", "pick_and_place", "stack")


def _record(env, task: str, seed: int):
    env.reset(seed=seed)
    pos = env.unwrapped.body_positions()
    device = EventsDevice(({"oneact_events": 1}, keyboard_events(task, pos["ee"], pos)))
    session = RecordSession(
        TeleopDriver(env, realtime=False), device, seed=seed, say=lambda s: None
    )
    return session.run().demo


def _acceptance(env, demo, scenes: int) -> tuple[int, float]:
    aug = DemoAugmentationEnv(env, demo)
    results = [aug.replay(attempt_seed(0, i)) for i in range(scenes)]
    return sum(r[0] for r in results), float(np.median([r[1] for r in results]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(PANDA))
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--record-seeds", type=int, nargs="+", default=[3, 4])
    args = parser.parse_args()
    print(f"{args.scenes} warped replays per demo (attempt_seed(0, i)), kept within 2 cm")
    print("| task | demo | samples | within 2 cm | median final error [cm] | s |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks:
        env = gym.make(ENV_IDS[task], terminate_on_success=False)
        demos = [("bundled", oneact_gym.bundled_demo(task))]
        demos += [(f"recorded, seed {s}", _record(env, task, s)) for s in args.record_seeds]
        for name, demo in demos:
            t0 = time.perf_counter()
            kept, median = _acceptance(env, demo, args.scenes)
            print(
                f"| {task} | {name} | {len(demo)} | {kept}/{args.scenes} = "
                f"{100 * kept / args.scenes:.0f} % | {median * 100:.2f} | "
                f"{time.perf_counter() - t0:.1f} |",
                flush=True,
            )
        env.close()


if __name__ == "__main__":
    main()
