"""``oneact-gym train``: train an ACT policy on a dataset folder.

    oneact-gym train --data data/push --out models/push --steps 3000 --preset cpu
    oneact-gym train --data data/push --out models/push --steps 3000 --resume   # after a kill
    oneact-gym train --data data/push_pixels --out models/head --preset cpu-pixels \
        --encoder-from models/push_pixels --set freeze_encoder=true   # a frozen, cached encoder

``--out`` receives ``checkpoints/last.pt`` (resumable), ``best/`` (the best-validation policy,
what ``ActionChunkPolicy.load(out)`` loads), ``final/`` (the last weights) and ``runs/`` (the
TensorBoard run, unless ``--tensorboard-log`` points elsewhere).

``--resume`` continues with the checkpoint's config, seed and train/validation split: the
command that started the run, rerun with ``--resume``, continues it; an option whose value
differs from the checkpoint's is refused rather than silently ignored.
"""

from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path
from typing import Any

from oneact_gym._outputs import output_lock, refuse_overlap
from oneact_gym.cli._args import (
    UserError,
    act_overrides,
    add_wandb_arguments,
    check_input_dir,
    check_output_dir,
    device_name,
    fraction,
    nonnegative_int,
    positive_float,
    positive_int,
    steps_scale_note,
    wandb_session,
)
from oneact_gym.policies.config import PRESET_DEFAULT_STEPS, PRESETS

__all__ = ["add_arguments", "run"]

_DEFAULT_PRESET = "cpu"
_DEFAULT_SEED = 0
_DEFAULT_VAL_FRACTION = 0.1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``oneact-gym train``."""
    steps = ", ".join(f"{k} {v}" for k, v in PRESET_DEFAULT_STEPS.items()) + steps_scale_note()
    parser.add_argument("--data", required=True, help="dataset folder (episode_<i>.hdf5 files)")
    parser.add_argument("--out", required=True, help="output folder (checkpoints, best policy)")
    parser.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        help="gradient steps to reach, counted from 0 also when resuming (default: the "
        f"preset's: {steps}; with --resume, that of the checkpoint's preset)",
    )
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help=f"ACT size preset (default: {_DEFAULT_PRESET}; --resume uses the checkpoint's)",
    )
    parser.add_argument("--resume", action="store_true", help="continue from --out's checkpoint")
    parser.add_argument(
        "--cameras",
        nargs="*",
        default=None,
        help="cameras to read (default: all of the dataset's; none for a state dataset)",
    )
    parser.add_argument(
        "--batch-size",
        type=positive_int,
        default=None,
        help="episodes per batch (default: preset's)",
    )
    parser.add_argument(
        "--lr", type=positive_float, default=None, help="learning rate (default: the preset's)"
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="other ACTConfig fields, values as JSON (e.g. --set hidden_dim=256 dropout=0.0 "
        "pretrained_backbone=false)",
    )
    parser.add_argument(
        "--encoder-from",
        default=None,
        metavar="POLICY",
        help="start the camera encoder from this trained policy folder (the rest starts fresh); "
        "with --set freeze_encoder=true it stays fixed and its keypoints are cached",
    )
    parser.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help=f"initialisation, split and batch seed (default: {_DEFAULT_SEED})",
    )
    parser.add_argument(
        "--device", type=device_name, default="auto", help="auto, cpu, cuda, cuda:1 ..."
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="torch intra-op threads while training (default: 2 for state-input models on a CPU "
        "with 2 cores or more, capped by OMP_NUM_THREADS; 1 for the cpu-pixels camera net; "
        "torch's own setting otherwise)",
    )
    parser.add_argument(
        "--val-fraction",
        type=fraction,
        default=None,
        help=f"episodes held out for val/l1 (default: {_DEFAULT_VAL_FRACTION})",
    )
    parser.add_argument(
        "--val-every", type=positive_int, default=250, help="steps between validations"
    )
    parser.add_argument(
        "--checkpoint-every", type=positive_int, default=500, help="steps between checkpoints"
    )
    parser.add_argument(
        "--tensorboard-log", default=None, help="TensorBoard root (default: <out>/runs)"
    )
    parser.add_argument("--no-tensorboard", action="store_true", help="log nothing to TensorBoard")
    add_wandb_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """ACTConfig fields changed from the preset: ``--set`` plus ``--batch-size`` / ``--lr``."""
    out = act_overrides(
        args.set,
        reserved={
            "cameras": "--cameras",
            "image_size": "the dataset (its images' size)",
            "batch_size": "--batch-size",
            "lr": "--lr",
        },
    )
    if args.batch_size is not None:
        out["batch_size"] = args.batch_size
    if args.lr is not None:
        out["lr"] = args.lr
    return out


def _resume_conflicts(args: argparse.Namespace, ckpt: Any) -> list[str]:
    """The options given whose value differs from the checkpoint's (config, seed, split), each
    as ``"--flag (given ...; the checkpoint has ...)"``; the same value is no conflict."""
    from oneact_gym.policies.checkpoint import resume_differences
    from oneact_gym.policies.config import ACTConfig

    set_keys = set(act_overrides(args.set, reserved={}))
    overrides = _overrides(args)
    if args.cameras is not None:
        overrides["cameras"] = list(args.cameras)
    if args.preset is not None:  # every field of the preset, with the options on top
        want = _preset_config(args.preset, overrides, ckpt).to_dict()
    else:
        full = ACTConfig.from_dict({**ckpt.state["config"], **overrides}).to_dict()
        want = {k: full[k] for k in overrides}
    diff = resume_differences(ckpt, config=want, seed=args.seed, val_fraction=args.val_fraction)
    named = {"seed": "--seed", "val_fraction": "--val-fraction", "cameras": "--cameras"}
    if args.batch_size is not None:
        named["batch_size"] = "--batch-size"
    if args.lr is not None:
        named["lr"] = "--lr"
    named.update({k: f"--set {k}" for k in set_keys})
    by_flag: dict[str, list[str]] = {}
    for key, (given, saved) in diff.items():
        item = f"{key}: given {given}, checkpoint {saved}"
        by_flag.setdefault(named.get(key, "--preset"), []).append(item)
    return [
        f"{flag} ({'; '.join(items[:3])}{'; ...' if len(items) > 3 else ''})"
        for flag, items in by_flag.items()
    ]


def _preset_config(preset: str, overrides: dict[str, Any], ckpt: Any) -> Any:
    """``preset`` with ``overrides``, on the checkpoint's cameras and image size unless given."""
    from oneact_gym.policies.config import make_config

    kw = dict(overrides)
    cams = kw.pop("cameras", ckpt.state["config"]["cameras"])
    size = tuple(ckpt.state["config"]["image_size"])
    return make_config(preset, cameras=tuple(cams), image_size=size, **kw)


def _default_steps(data: Path, preset: str) -> int:
    """The steps a run of ``preset`` on ``data`` makes when ``--steps`` is not given."""
    from oneact_gym.data.episodes import read_meta
    from oneact_gym.tasks import get_task

    task = get_task(read_meta(data)["task"])
    return task.default_train_steps(PRESET_DEFAULT_STEPS[preset], preset)


def _resume(args: argparse.Namespace, out: Path, data: Path) -> tuple[Any, int, int]:
    """The checkpoint's policy, the steps to reach and the seed, once the options given agree
    with the checkpoint: the command that started a run, rerun with ``--resume``, continues it."""
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.checkpoint import load_checkpoint

    # an unusable last.pt falls back to prev.pt (with a warning), or is one line naming it
    ckpt = load_checkpoint(out)
    refused = _resume_conflicts(args, ckpt)
    if refused:
        raise UserError(
            f"--resume continues with the checkpoint's config, seed and split ({ckpt.path}): "
            f"drop or change {', '.join(refused)}"
        )
    steps = args.steps
    if steps is None:  # the first run's default, when it was that preset's run
        preset = args.preset or _DEFAULT_PRESET
        overrides = _overrides(args)
        if args.cameras is not None:
            overrides["cameras"] = list(args.cameras)
        if _preset_config(preset, overrides, ckpt).to_dict() != ckpt.state["config"]:
            raise UserError(
                f"--resume needs --steps here: {ckpt.path} is not a run of the {preset} preset "
                "with these options, so its default step count is unknown; give the first "
                "run's --steps"
            )
        steps = _default_steps(data, preset)
    policy = ActionChunkPolicy.from_checkpoint(ckpt, device=args.device)
    return policy, steps, int(ckpt.state.get("seed", policy.seed))


def _build_policy(args: argparse.Namespace, out: Path, data: Path) -> tuple[Any, int, int]:
    """The policy to train, the step count to reach and the seed, after every check on the
    arguments."""
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.checkpoint import checkpoint_path, previous_checkpoint_path

    overrides = _overrides(args)
    ckpt = checkpoint_path(out)
    have_checkpoint = ckpt.is_file() or previous_checkpoint_path(out).is_file()
    if args.resume:
        if not have_checkpoint:
            raise UserError(
                f"--resume: no checkpoint {ckpt}; drop --resume to start a new run in {out}"
            )
        if args.encoder_from is not None:
            raise UserError("--encoder-from starts a new run: the checkpoint holds the encoder")
        return _resume(args, out, data)
    if have_checkpoint:
        raise UserError(
            f"{ckpt} exists: pass --resume to continue that run, or choose another --out"
        )
    preset = args.preset or _DEFAULT_PRESET
    seed = _DEFAULT_SEED if args.seed is None else args.seed
    policy = ActionChunkPolicy.from_dataset(
        data, preset=preset, cameras=args.cameras, device=args.device, seed=seed, **overrides
    )
    if args.encoder_from is not None:
        _copy_encoder(policy, args.encoder_from)
    steps = args.steps if args.steps is not None else _default_steps(data, preset)
    return policy, steps, seed


def _copy_encoder(policy: Any, source: str) -> None:
    """``--encoder-from``: the camera encoder of the policy folder ``source``, or one line."""
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.feature_cache import copy_encoder

    folder = check_input_dir(source, "--encoder-from", "policy folder")
    if not (folder / "policy.json").is_file() and not (folder / "best" / "policy.json").is_file():
        raise UserError(f"--encoder-from {folder}: no saved policy there (no policy.json)")
    try:
        copy_encoder(policy, ActionChunkPolicy.load(folder, device=policy.device))
    except ValueError as exc:
        raise UserError(f"--encoder-from {folder}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    """Train; returns the exit status."""
    out = check_output_dir(args.out)
    data = check_input_dir(args.data, "--data", "dataset folder")
    tb = None
    if not args.no_tensorboard:
        tb = Path(args.tensorboard_log) if args.tensorboard_log is not None else out / "runs"
    refuse_overlap([("--out", out), ("--tensorboard-log", tb)], [("--data", data)])
    if tb is not None:
        check_output_dir(tb, "--tensorboard-log")
    from oneact_gym.policies.distributed import is_main_process

    # one writer per --out, from the checkpoint check to final/ (torchrun: rank 0 writes)
    with output_lock(out) if is_main_process() else contextlib.nullcontext():
        if args.wandb and tb is None:
            raise UserError("--wandb logs what TensorBoard logs: drop --no-tensorboard")
        with wandb_session(args, out) if is_main_process() else contextlib.nullcontext():
            return _train(args, out, data, tb)


def _train(args: argparse.Namespace, out: Path, data: Path, tb: Path | None) -> int:
    """:func:`run` once the arguments are checked (and ``out`` is locked)."""
    policy, steps, seed = _build_policy(args, out, data)
    policy.learn(
        data,
        total_steps=steps,
        out_dir=out,
        resume=args.resume,
        progress_bar=not args.no_progress,
        verbose=True,  # the cost estimate after the first steps, also with --no-progress
        tensorboard_log=tb,
        tb_log_name="act",
        seed=seed,
        val_fraction=_DEFAULT_VAL_FRACTION if args.val_fraction is None else args.val_fraction,
        val_every=args.val_every,
        checkpoint_every=args.checkpoint_every,
        torch_threads=args.threads if args.threads is not None else "auto",
    )
    from oneact_gym.policies.distributed import is_main_process

    if not is_main_process():
        return 0  # a torchrun rank other than 0: rank 0 writes the policy and reports
    policy.save(out / "final")
    _model_cards(out, data)
    from oneact_gym._io import remove_stale_temps

    for folder in (out, out / "best", out / "final", out / "checkpoints"):
        remove_stale_temps(folder)  # what killed runs left in this output folder
    r = policy.train_result
    best = (
        f"best val/l1 {r.best_val_l1:.4f} at step {r.best_step}"
        if math.isfinite(r.best_val_l1)
        else "no validation split"
    )
    print(
        f"trained {r.steps} steps ({r.steps_this_call} now, {r.wall_time_s:.0f} s); "
        f"{best}; policy: {out / 'best'}"
        + (f"; TensorBoard: {r.run_dir}" if r.run_dir is not None else "")
    )
    return 0


def _model_cards(out: Path, data: Path) -> None:
    """``best/README.md``, ``final/README.md`` and ``OUT/README.md`` (the best policy's card):
    model cards naming the dataset and this command, so the folder can go to the Hub as is."""
    from oneact_gym._io import atomic_write_text
    from oneact_gym.data import read_meta
    from oneact_gym.policies.model_card import MODEL_CARD_FILE, write_model_card

    meta = read_meta(data)
    what = f"{meta.get('n_episodes', '?')} episodes of `{data}` ({meta.get('task', '?')} task"
    what += f", obs {meta.get('obs_mode', '?')})"
    for folder in (out / "final", out / "best"):
        if (folder / "policy.json").is_file():
            card = write_model_card(folder, data=what)
    atomic_write_text(out / MODEL_CARD_FILE, card.read_text())
