"""``oneact-gym eval POLICY``: evaluate a saved policy -- ours or a LeRobot one -- on a task in
every execution mode, on the same seeded scenes as ``run`` and ``bench``.

POLICY is one of our policy folders (``policy.json`` + ``weights.pt``, or a ``train --out``
folder) or a LeRobot policy folder (``config.json`` + ``model.safetensors``, or a
``lerobot-train`` output folder; needs the ``[lerobot]`` extra). Each mode's result is cached
as JSON under ``--out`` (rerun to reuse it); the env is built with the observations the policy
reads.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from oneact_gym._outputs import output_lock, refuse_overlap, snapshot_folder
from oneact_gym.cli._args import (
    UserError,
    check_input_dir,
    check_output_dir,
    device_name,
    nonnegative_int,
    positive_int,
    task_name,
)
from oneact_gym.tasks import EVAL_SEED, task_names

__all__ = ["add_arguments", "load_chunk_policy", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym eval``."""
    parser.add_argument("policy", metavar="POLICY", help="our policy folder or a LeRobot one")
    parser.add_argument(
        "--task", default="push", type=task_name, choices=task_names(), help="task to run it on"
    )
    parser.add_argument("--out", required=True, help="folder for the cached results (JSON)")
    parser.add_argument(
        "--modes",
        default="none,fixed,adaptive+reset",
        help="comma-separated execution modes (none, fixed, adaptive, reset, adaptive+reset, "
        "chunk_m, cogact, async) or 'all' (the five ensembling modes)",
    )
    parser.add_argument("--episodes", type=positive_int, default=50, help="episodes per mode")
    parser.add_argument("--envs", type=positive_int, default=4, help="envs stepped in lockstep")
    parser.add_argument(
        "--eval-seed",
        type=nonnegative_int,
        default=EVAL_SEED,
        help="first scene seed (episode i uses eval-seed + i)",
    )
    parser.add_argument(
        "--max-steps", type=positive_int, default=None, help="cap on episode length [steps]"
    )
    parser.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:1 ...")
    parser.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads")


def load_chunk_policy(path: str, device: str) -> tuple[object, dict, str, str]:
    """``(policy, env_kwargs, weights_key, kind)`` of a saved policy folder (ours or LeRobot's)."""
    from oneact_gym.policies.lerobot_adapter import is_lerobot_policy_dir

    if is_lerobot_policy_dir(path):
        from oneact_gym.policies.lerobot_adapter import LeRobotChunkPolicy

        policy = LeRobotChunkPolicy(path, device="cpu" if device == "auto" else device)
        return policy, policy.env_kwargs(), policy.weights_key(), f"LeRobot {policy.config.type}"
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.serialization import resolve_saved
    from oneact_gym.stages import weights_key

    folder = resolve_saved(path)
    # a training may be rewriting the folder (best/ at each better validation): the policy,
    # its record and the cache key must all come from one save of it
    with tempfile.TemporaryDirectory(prefix=".oneact-gym-eval-") as tmp:
        snap = snapshot_folder(folder, tmp, _weights_match_record)
        try:
            ours = ActionChunkPolicy.load(snap, device=device)
        except (OSError, ValueError) as exc:  # name the user's folder, not the copy
            if str(snap) not in str(exc):
                raise
            raise ValueError(str(exc).replace(str(snap), str(folder))) from None
        key = weights_key(snap)
    cfg = ours.config
    kw: dict = {"obs_mode": "state"}
    if cfg.cameras:
        kw = {"obs_mode": "both" if cfg.use_scene else "pixels", "image_size": cfg.image_size}
    return ours, kw, key, "oneact-gym ACT"


def _weights_match_record(folder: Path) -> bool:
    """Whether ``folder``'s ``weights.pt`` is the file its ``policy.json`` names by hash (a
    record without the hash, or files that do not parse, are left to the loader's checks)."""
    import json

    from oneact_gym.policies.serialization import CONFIG_FILE, WEIGHTS_FILE, sha256_file

    try:
        expected = json.loads((folder / CONFIG_FILE).read_text()).get("weights_sha256")
        return not expected or sha256_file(folder / WEIGHTS_FILE) == expected
    except (OSError, ValueError, AttributeError):
        return True


def _variants(text: str) -> dict[str, tuple[str, dict]]:
    from oneact_gym.pipeline import parse_modes
    from oneact_gym.wrappers import ENSEMBLE_MODES, EXECUTION_MODES

    modes = parse_modes(text)
    known = (*ENSEMBLE_MODES, *EXECUTION_MODES)
    unknown = [m for m in modes if m not in known]
    if unknown or not modes:
        raise UserError(f"--modes {text!r}: modes must be among {', '.join(known)}, or 'all'")
    return {m: (m, {}) for m in modes}


def run(args: argparse.Namespace) -> int:
    """Evaluate and print one line per mode (success rate, Wilson interval)."""
    check_input_dir(args.policy, "POLICY", "policy folder")
    refuse_overlap([("--out", args.out)], [("POLICY", args.policy)])
    out = check_output_dir(args.out)
    with output_lock(out):  # one writer per cache folder
        return _evaluate(args, out)


def _evaluate(args: argparse.Namespace, out: Path) -> int:
    """:func:`run` once ``--out`` is checked and locked."""
    variants = _variants(args.modes)
    from oneact_gym.pipeline import set_torch_threads
    from oneact_gym.stages import EvalEnvs, evaluate_variants

    set_torch_threads(args.threads, args.device)
    policy, env_kwargs, weights, kind = load_chunk_policy(args.policy, args.device)
    from oneact_gym.envs.controller import EVAL_K_POS

    # the evaluation gain of run and bench (the envs' default is the recording gain)
    env_kwargs = {**env_kwargs, "k_pos": EVAL_K_POS}
    print(f"{kind} from {args.policy} on {args.task} ({env_kwargs['obs_mode']} observations)")
    t0 = time.perf_counter()

    def report(name: str, result: object, cached: bool) -> None:
        print(f"  {name:>15}: {result.summary()}{' (cached)' if cached else ''}", flush=True)

    with EvalEnvs(args.task, min(args.envs, args.episodes), env_kwargs) as envs:
        evaluate_variants(
            policy,
            variants,
            envs,
            out,
            weights=weights,
            episodes=args.episodes,
            eval_seed=args.eval_seed,
            max_steps=args.max_steps,
            on_result=report,
        )
    print(f"evaluated {len(variants)} modes in {time.perf_counter() - t0:.1f} s; results in {out}")
    return 0
