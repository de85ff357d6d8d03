"""``oneact-gym train``: train an ACT policy on a dataset folder.

    oneact-gym train --data data/push --out models/push --steps 3000 --preset cpu
    oneact-gym train --data data/push --out models/push --steps 3000 --resume   # after a kill

``--out`` receives ``checkpoints/last.pt`` (resumable), ``best/`` (the best-validation policy,
what ``ActionChunkPolicy.load(out)`` loads), ``final/`` (the last weights) and ``runs/`` (the
TensorBoard run, unless ``--tensorboard-log`` points elsewhere).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``oneact-gym train``."""
    parser.add_argument("--data", required=True, help="dataset folder (episode_<i>.hdf5 files)")
    parser.add_argument("--out", required=True, help="output folder (checkpoints, best policy)")
    parser.add_argument(
        "--steps", type=int, default=None, help="gradient steps to reach (default: the preset's)"
    )
    parser.add_argument("--preset", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--resume", action="store_true", help="continue from --out's checkpoint")
    parser.add_argument(
        "--cameras",
        nargs="*",
        default=None,
        help="cameras to read (default: all of the dataset's; none for a state dataset)",
    )
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="other ACTConfig fields, values as JSON (e.g. --set hidden_dim=256 dropout=0.0)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ...")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch intra-op threads while training (default: 1 for state-input models on CPU, "
        "torch's own setting otherwise)",
    )
    parser.add_argument("--val-fraction", type=float, default=0.1)
    parser.add_argument("--val-every", type=int, default=250)
    parser.add_argument("--checkpoint-every", type=int, default=500)
    parser.add_argument(
        "--tensorboard-log", default=None, help="TensorBoard root (default: <out>/runs)"
    )
    parser.add_argument("--no-tensorboard", action="store_true")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _overrides(args: argparse.Namespace) -> dict:
    from oneact_gym.cli import UserError

    out: dict = {}
    for item in args.set:
        if "=" not in item:
            raise UserError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value  # bare strings, e.g. lr_schedule=cosine
    if args.batch_size is not None:
        out["batch_size"] = args.batch_size
    if args.lr is not None:
        out["lr"] = args.lr
    return out


def run(args: argparse.Namespace) -> int:
    """Train; returns the exit status."""
    from oneact_gym.cli import UserError
    from oneact_gym.policies import PRESET_DEFAULT_STEPS, ActionChunkPolicy
    from oneact_gym.policies.act import PretrainedWeightsError
    from oneact_gym.policies.training import checkpoint_path

    out = Path(args.out)
    data = Path(args.data)
    if not data.is_dir():
        raise UserError(f"--data {data}: no such dataset folder")
    steps = args.steps if args.steps is not None else PRESET_DEFAULT_STEPS[args.preset]
    if steps < 1:
        raise UserError(f"--steps must be >= 1, got {steps}")
    ckpt = checkpoint_path(out)
    if ckpt.exists() and not args.resume:
        raise UserError(
            f"{ckpt} exists: pass --resume to continue that run, or choose another --out"
        )
    overrides = _overrides(args)
    if args.resume and ckpt.exists():
        if overrides or args.cameras is not None:
            raise UserError(
                "--resume continues with the checkpoint's config: drop --set/--lr/--batch-size/"
                "--cameras"
            )
        policy = ActionChunkPolicy.from_checkpoint(out, device=args.device)
    else:
        try:
            policy = ActionChunkPolicy.from_dataset(
                data,
                preset=args.preset,
                cameras=args.cameras,
                device=args.device,
                seed=args.seed,
                **overrides,
            )
        except TypeError as exc:  # unknown keyword from --set
            raise UserError(str(exc)) from exc
        except PretrainedWeightsError as exc:
            raise UserError(str(exc)) from exc
    tb = None
    if not args.no_tensorboard:
        tb = args.tensorboard_log if args.tensorboard_log is not None else out / "runs"
    policy.learn(
        data,
        total_steps=steps,
        out_dir=out,
        resume=args.resume,
        progress_bar=not args.no_progress,
        tensorboard_log=tb,
        tb_log_name="act",
        seed=args.seed,
        val_fraction=args.val_fraction,
        val_every=args.val_every,
        checkpoint_every=args.checkpoint_every,
        torch_threads=args.threads if args.threads is not None else "auto",
    )
    policy.save(out / "final")
    s = policy.train_summary
    best = (
        f"best val/l1 {s['best_val_l1']:.4f} at step {s['best_step']}"
        if s["best_val_l1"] != float("inf")
        else "no validation split"
    )
    print(
        f"trained {s['steps']} steps ({s['steps_this_call']} now, {s['wall_time_s']:.0f} s); "
        f"{best}; policy: {out / 'best'}; TensorBoard: {s['run_dir']}"
    )
    return 0
