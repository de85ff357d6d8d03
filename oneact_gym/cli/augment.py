"""``oneact-gym augment``: one demonstration in, a dataset of successful replays out."""

from __future__ import annotations

import argparse

from oneact_gym._outputs import refuse_overlap
from oneact_gym._text import plural
from oneact_gym.cli._args import (
    UserError,
    add_backend_arguments,
    add_workers_argument,
    backend_session,
    check_input_file,
    check_output_dir,
    default_local_workers,
    nonnegative_int,
    positive_float,
    positive_int,
    task_name,
)
from oneact_gym.envs.spaces import OBS_MODES
from oneact_gym.tasks import task_names

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym augment``."""
    parser.add_argument(
        "--task", required=True, type=task_name, choices=task_names(), help="task to augment"
    )
    parser.add_argument("--demos", type=positive_int, default=100, help="accepted episodes to keep")
    parser.add_argument("--out", required=True, help="dataset folder (resumed if it exists)")
    parser.add_argument(
        "--demo",
        default=None,
        help="demonstration file (oneact-gym JSON or the published One ACT Play JSON); "
        "default: the bundled demo of the task",
    )
    parser.add_argument(
        "--obs",
        choices=OBS_MODES,
        default="state",
        help="what each episode stores: EE state + scene vector, camera images, or both",
    )
    parser.add_argument(
        "--image-size", type=positive_int, default=96, help="camera image side [px]"
    )
    add_workers_argument(parser, "replay processes")
    add_backend_arguments(parser)
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the scenes and warps (>= 0)"
    )
    parser.add_argument(
        "--threshold", type=positive_float, default=0.02, help="recording success distance [m]"
    )
    parser.add_argument(
        "--blend-steps",
        type=nonnegative_int,
        default=0,
        help="demo samples blended at segment boundaries",
    )
    parser.add_argument(
        "--renderer", choices=("tiny", "egl"), default="tiny", help="pybullet camera renderer"
    )
    parser.add_argument(
        "--max-attempts",
        type=positive_int,
        default=None,
        help="give up after this many replays in this call (default: 20 per episode still needed)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Generate (or top up) the dataset and print a one-line summary."""
    refuse_overlap([("--out", args.out)], [("--demo", args.demo)])
    check_output_dir(args.out)
    if args.demo is not None:
        check_input_file(
            args.demo, "--demo", fix="give a demonstration file, or no --demo for the bundled one"
        )

    import gymnasium as gym

    from oneact_gym.demo.value import Demonstration, bundled_demo
    from oneact_gym.tasks import get_task
    from oneact_gym.wrappers import DemoAugmentationEnv

    demo = Demonstration.load(args.demo) if args.demo is not None else bundled_demo(args.task)
    if demo.task != args.task:
        raise UserError(
            f"--demo {args.demo} records task {demo.task!r} but --task is {args.task!r}: "
            f"pass --task {demo.task} or a {args.task} demo"
        )
    from oneact_gym.envs.protocol import check_task_constructor

    check_task_constructor(args.task)
    # --renderer is PyBullet's: passed only when asked for, so that other envs need not take it
    extra = {"renderer": args.renderer} if args.renderer != "tiny" else {}
    env = gym.make(
        get_task(args.task).env_id,
        obs_mode=args.obs,
        image_size=args.image_size,
        terminate_on_success=False,
        **extra,
    )
    aug = DemoAugmentationEnv(
        env, demo, record_threshold=args.threshold, blend_steps=args.blend_steps
    )
    try:
        with backend_session(args) as ray_backend:
            local = default_local_workers()
            workers = args.workers or (ray_backend.cpus() if ray_backend else local)
            report = aug.generate(
                args.demos,
                args.out,
                seed=args.seed,
                workers=workers,
                max_attempts=args.max_attempts,
                progress_bar=not args.no_progress,
            )
    finally:
        aug.close()
    print(report.summary())
    if report.n_episodes < args.demos:
        print(
            f"oneact-gym augment: only {report.n_episodes} of {plural(args.demos, 'episode')} "
            f"after {plural(report.attempts, 'replay')}; raise --max-attempts or check the demo"
        )
        return 1
    return 0
