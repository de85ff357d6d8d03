"""``oneact-gym run``: one demonstration -> augmented data -> ACT -> every ensembling mode."""

from __future__ import annotations

import argparse

from oneact_gym.cli import positive_int as _positive

__all__ = ["add_arguments", "run"]

_TASKS = ("push", "pick_and_place", "stack")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym run``."""
    parser.add_argument("--task", default="push", choices=_TASKS)
    parser.add_argument("--demos", type=_positive, default=100, help="augmented demos to train on")
    parser.add_argument(
        "--demo",
        default=None,
        help="demonstration file (oneact-gym JSON or published One ACT Play JSON); "
        "default: the bundled demo of the task",
    )
    parser.add_argument(
        "--obs",
        choices=("state", "pixels"),
        default="state",
        help="state: EE + object/goal positions (CPU-sized); pixels: the paper's two cameras "
        "(sized for a GPU)",
    )
    parser.add_argument("--out", default=None, help="report folder (default: oneact_run_<task>)")
    parser.add_argument("--preset", choices=("cpu", "paper"), default=None)
    parser.add_argument("--steps", type=int, default=None, help="training steps")
    parser.add_argument(
        "--modes",
        default="all",
        help="comma-separated ensembling modes (none, fixed, adaptive, reset, adaptive+reset) "
        "or 'all'",
    )
    parser.add_argument("--episodes", type=_positive, default=50, help="evaluation episodes/mode")
    parser.add_argument("--envs", type=_positive, default=4, help="evaluation envs in lockstep")
    parser.add_argument("--eval-seed", type=int, default=None, help="first evaluation scene seed")
    parser.add_argument("--seed", type=int, default=0, help="augmentation and training seed")
    parser.add_argument("--workers", type=_positive, default=1, help="augmentation processes")
    parser.add_argument("--image-size", type=_positive, default=96, help="camera side [px]")
    parser.add_argument("--videos", type=int, default=1, help="episodes filmed per mode")
    parser.add_argument("--max-steps", type=_positive, default=None, help="cap on episode length")
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--threads", type=_positive, default=None, help="torch CPU threads (default: 1 on CPU)"
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="hide progress bars (stage lines stay)"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="print only the final summary (implies --no-progress)"
    )


def run(args: argparse.Namespace) -> int:
    """Run or resume the main job and print a one-line summary."""
    from oneact_gym.pipeline import (
        EVAL_SEED,
        RunConfig,
        parse_modes,
        run_pipeline,
        set_torch_threads,
        summary_line,
    )

    cfg = RunConfig(
        task=args.task,
        out=args.out or f"oneact_run_{args.task}",
        n_demos=args.demos,
        demo=args.demo,
        obs=args.obs,
        preset=args.preset,
        steps=args.steps,
        modes=parse_modes(args.modes),
        episodes=args.episodes,
        eval_seed=EVAL_SEED if args.eval_seed is None else args.eval_seed,
        n_envs=args.envs,
        seed=args.seed,
        workers=args.workers,
        image_size=args.image_size,
        videos=max(0, args.videos),
        max_steps=args.max_steps,
        device=args.device,
        progress_bar=not (args.no_progress or args.quiet),
        verbose=not args.quiet,
    )
    set_torch_threads(args.threads, args.device)
    payload = run_pipeline(cfg)
    print(summary_line(payload))
    return 0
