"""``oneact-gym run``: one demonstration -> augmented data -> ACT -> every ensembling mode."""

from __future__ import annotations

import argparse

from oneact_gym._outputs import refuse_overlap
from oneact_gym.cli._args import (
    THREADS_HELP,
    act_overrides,
    add_backend_arguments,
    add_wandb_arguments,
    add_workers_argument,
    backend_session,
    check_input_file,
    check_output_dir,
    default_local_workers,
    device_name,
    execution_modes,
    nonnegative_int,
    positive_int,
    steps_scale_note,
    task_name,
    wandb_session,
)
from oneact_gym.policies.config import PRESET_DEFAULT_STEPS, PRESETS
from oneact_gym.tasks import EVAL_SEED, task_names

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym run``."""
    steps = ", ".join(f"{k} {v}" for k, v in PRESET_DEFAULT_STEPS.items()) + steps_scale_note()
    parser.add_argument(
        "--task", default="push", type=task_name, choices=task_names(), help="task to learn"
    )
    parser.add_argument(
        "--demos", type=positive_int, default=100, help="augmented demos to train on"
    )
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
        "(the paper preset on a GPU, cpu-pixels without one)",
    )
    parser.add_argument("--out", default=None, help="report folder (default: oneact_run_<task>)")
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="ACT size preset (default: cpu for --obs state; for --obs pixels paper with CUDA, "
        "cpu-pixels without)",
    )
    parser.add_argument(
        "--steps",
        type=nonnegative_int,
        default=None,
        help=f"training steps (default: the preset's: {steps})",
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="ACTConfig fields changed from the preset, values as JSON (e.g. --set "
        "pretrained_backbone=false to train pixels without downloading ImageNet weights)",
    )
    parser.add_argument(
        "--modes",
        type=execution_modes,
        default="ensembling",
        help="comma-separated execution modes (any registered name: none, fixed, adaptive, "
        "reset, adaptive+reset, chunk_m, cogact, async, bid, consensus, the Table 1 variants), "
        "a group (ensembling = the paper's five, rules, paper, ours) or 'all'",
    )
    parser.add_argument(
        "--episodes", type=positive_int, default=50, help="evaluation episodes per mode"
    )
    parser.add_argument(
        "--envs", type=positive_int, default=8, help="evaluation envs stepped in lockstep"
    )
    parser.add_argument(
        "--eval-seed",
        type=nonnegative_int,
        default=EVAL_SEED,
        help="first evaluation scene seed (episode i uses eval-seed + i)",
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="augmentation and training seed"
    )
    add_workers_argument(parser, "augmentation processes")
    add_backend_arguments(parser)
    add_wandb_arguments(parser)
    parser.add_argument(
        "--image-size",
        type=positive_int,
        default=None,
        help="camera side [px] (--obs pixels; default: the preset's, 64 for cpu-pixels, else 96)",
    )
    parser.add_argument(
        "--videos", type=nonnegative_int, default=1, help="episodes filmed per mode"
    )
    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="cap on evaluation episode length [steps] (default: the task's time limit)",
    )
    parser.add_argument(
        "--device", type=device_name, default="auto", help="auto, cpu, cuda, cuda:1 ..."
    )
    parser.add_argument("--threads", type=positive_int, default=None, help=THREADS_HELP)
    parser.add_argument(
        "--no-progress", action="store_true", help="hide progress bars (stage lines stay)"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="print only the final summary (implies --no-progress)"
    )


def run(args: argparse.Namespace) -> int:
    """Run or resume the main job and print a one-line summary."""
    out = args.out or f"oneact_run_{args.task}"
    refuse_overlap([("--out", out)], [("--demo", args.demo)])
    check_output_dir(out)
    if args.demo is not None:
        check_input_file(
            args.demo, "--demo", fix="give a demonstration file, or no --demo for the bundled one"
        )
    overrides = act_overrides(
        args.set,
        reserved={"cameras": "--obs", "image_size": "--image-size"},
    )
    from oneact_gym.experiments.run import RunConfig, run_pipeline, summary_line, time_breakdown
    from oneact_gym.policies.devices import set_torch_threads

    cfg = RunConfig(
        task=args.task,
        out=out,
        n_demos=args.demos,
        demo=args.demo,
        obs=args.obs,
        preset=args.preset,
        steps=args.steps,
        modes=args.modes,
        episodes=args.episodes,
        eval_seed=args.eval_seed,
        n_envs=args.envs,
        seed=args.seed,
        workers=args.workers or default_local_workers(),
        image_size=args.image_size,
        videos=args.videos,
        max_steps=args.max_steps,
        device=args.device,
        progress_bar=not (args.no_progress or args.quiet),
        verbose=not args.quiet,
        # the ACTConfig overrides go into the model's stage key, so a changed --set retrains
        **({"act_overrides": overrides} if overrides else {}),
    )
    set_torch_threads(args.threads, args.device)
    with backend_session(args) as ray_backend:
        if ray_backend is not None and args.workers is None:
            from dataclasses import replace

            cfg = replace(cfg, workers=ray_backend.cpus())
        from dataclasses import asdict

        with wandb_session(args, out, {k: str(v) for k, v in asdict(cfg).items()}):
            payload = run_pipeline(cfg)
    if not args.quiet:
        print(f"time: {time_breakdown(payload)} (wall {payload['wall_time_s']:.0f} s)")
    print(summary_line(payload))
    return 0
