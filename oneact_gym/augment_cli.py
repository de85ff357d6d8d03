"""``oneact-gym augment``: one demonstration in, a dataset of successful replays out."""

from __future__ import annotations

import argparse
from pathlib import Path

from oneact_gym.cli import positive_int as _positive

__all__ = ["add_arguments", "run"]

_TASKS = ("push", "pick_and_place", "stack")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym augment``."""
    parser.add_argument("--task", required=True, choices=_TASKS)
    parser.add_argument("--demos", type=_positive, default=100, help="accepted episodes to keep")
    parser.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    parser.add_argument(
        "--demo",
        default=None,
        help="demonstration file (oneact-gym JSON or the published One ACT Play JSON); "
        "default: the bundled demo of the task",
    )
    parser.add_argument("--obs", choices=("state", "pixels", "both"), default="state")
    parser.add_argument("--image-size", type=_positive, default=96, help="camera image side [px]")
    parser.add_argument("--workers", type=_positive, default=1, help="replay processes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--threshold", type=float, default=0.02, help="recording success distance [m]"
    )
    parser.add_argument(
        "--blend-steps", type=int, default=0, help="demo samples blended at segment boundaries"
    )
    parser.add_argument("--renderer", choices=("tiny", "egl"), default="tiny")
    parser.add_argument("--max-attempts", type=_positive, default=None)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Generate (or top up) the dataset and print a one-line summary."""
    import gymnasium as gym

    import oneact_gym
    from oneact_gym.envs import ENV_IDS
    from oneact_gym.wrappers import DemoAugmentationEnv

    if args.demo is not None:
        if not Path(args.demo).is_file():
            raise FileNotFoundError(f"--demo {args.demo}: no such file")
        demo = oneact_gym.Demonstration.load(args.demo)
    else:
        demo = oneact_gym.bundled_demo(args.task)
    if demo.task != args.task:
        raise ValueError(f"--demo records task {demo.task!r} but --task is {args.task!r}")
    env = gym.make(
        ENV_IDS[args.task],
        obs_mode=args.obs,
        image_size=args.image_size,
        renderer=args.renderer,
        terminate_on_success=False,
    )
    aug = DemoAugmentationEnv(
        env, demo, record_threshold=args.threshold, blend_steps=args.blend_steps
    )
    try:
        report = aug.generate(
            args.demos,
            args.out,
            seed=args.seed,
            workers=args.workers,
            max_attempts=args.max_attempts,
            progress_bar=not args.no_progress,
        )
    finally:
        aug.close()
    print(report.summary())
    if report.n_episodes < args.demos:
        print(
            f"oneact-gym augment: only {report.n_episodes} of {args.demos} episodes after "
            f"{report.attempts} replays; raise --max-attempts or check the demo"
        )
        return 1
    return 0
