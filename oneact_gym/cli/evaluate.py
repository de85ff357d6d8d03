"""``oneact-gym eval POLICY``: evaluate a saved policy -- ours or a LeRobot one -- on a task in
every execution mode, on the same seeded scenes as ``run`` and ``bench``.

POLICY is one of our policy folders (``policy.json`` + ``weights.pt``, or a ``train --out``
folder), an exported ``.onnx`` file (``oneact-gym export POLICY OUT.onnx --format onnx``, run by
onnxruntime; needs the ``[onnx]`` extra) or a LeRobot policy folder (``config.json`` +
``model.safetensors``, or a
``lerobot-train`` output folder; needs the ``[lerobot]`` extra). Each mode's result is cached
as JSON under ``--out`` (rerun to reuse it); the env is built with the observations the policy
reads.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from oneact_gym._outputs import output_lock, refuse_overlap
from oneact_gym.cli._args import (
    UserError,
    check_input_dir,
    check_output_dir,
    device_name,
    execution_modes,
    nonnegative_int,
    positive_int,
    task_name,
)
from oneact_gym.policies.factory import load_chunk_policy
from oneact_gym.tasks import EVAL_SEED, task_names

__all__ = ["add_arguments", "load_chunk_policy", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym eval``."""
    parser.add_argument(
        "policy", metavar="POLICY", help="our policy folder, an .onnx file or a LeRobot one"
    )
    parser.add_argument(
        "--task", default="push", type=task_name, choices=task_names(), help="task to run it on"
    )
    parser.add_argument("--out", required=True, help="folder for the cached results (JSON)")
    parser.add_argument(
        "--modes",
        type=execution_modes,
        default="none,fixed,adaptive+reset",
        help="comma-separated execution modes (any registered name, a group such as "
        "ensembling, or 'all'; bid needs --weak-policy)",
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
    parser.add_argument(
        "--weak-policy",
        default=None,
        help="for modes that need one (bid): a weaker policy of the same training",
    )


def _check_fits(path: str, task: str, policy: object, envs: object) -> None:
    """Refuse, on one line, a policy trained on another task or reading other inputs (the
    checks of ``bench --policy``)."""
    from oneact_gym.policies.task_check import check_policy_inputs, check_policy_task, trained_task

    try:
        check_policy_task(policy, task)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}: evaluate it with --task {trained_task(policy)}") from None
    try:
        check_policy_inputs(policy, envs.get()[0])
    except ValueError as exc:
        raise UserError(f"{path} on --task {task}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    """Evaluate and print one line per mode (success rate, Wilson interval)."""
    if not str(args.policy).endswith(".onnx"):  # an exported policy is one file
        check_input_dir(args.policy, "POLICY", "policy folder")
    refuse_overlap([("--out", args.out)], [("POLICY", args.policy)])
    out = check_output_dir(args.out)
    with output_lock(out):  # one writer per cache folder
        return _evaluate(args, out)


def _evaluate(args: argparse.Namespace, out: Path) -> int:
    """:func:`run` once ``--out`` is checked and locked."""
    variants = {m: (m, {}) for m in args.modes}
    from oneact_gym.execution.registry import get_mode
    from oneact_gym.experiments.stages import EvalEnvs, evaluate_variants
    from oneact_gym.policies.devices import set_torch_threads

    weak_modes = [m for m in args.modes if get_mode(m).needs_weak_policy]
    if weak_modes and args.weak_policy is None:
        raise UserError(
            f"--modes {','.join(weak_modes)} needs --weak-policy DIR (an earlier checkpoint of "
            "the same training, e.g. a run's model_early)"
        )
    set_torch_threads(args.threads, args.device)
    policy, env_kwargs, weights, kind = load_chunk_policy(args.policy, args.device)
    weak, weak_weights = None, ""
    if weak_modes:
        check_input_dir(args.weak_policy, "--weak-policy", "policy folder")
        weak, _, weak_weights, _ = load_chunk_policy(args.weak_policy, args.device)
    from oneact_gym.evaluation.envs import eval_env_kwargs

    env_kwargs = eval_env_kwargs(**env_kwargs)  # the settings of run and bench
    t0 = time.perf_counter()

    def report(name: str, result: object, cached: bool) -> None:
        print(f"  {name:>15}: {result.summary()}{' (cached)' if cached else ''}", flush=True)

    with EvalEnvs(args.task, min(args.envs, args.episodes), env_kwargs) as envs:
        _check_fits(args.policy, args.task, policy, envs)
        print(f"{kind} from {args.policy} on {args.task} ({env_kwargs['obs_mode']} observations)")
        evaluate_variants(
            policy,
            variants,
            envs,
            out,
            weights=weights,
            episodes=args.episodes,
            eval_seed=args.eval_seed,
            max_steps=args.max_steps,
            weak_policy=weak,
            weak_weights=weak_weights,
            on_result=report,
        )
    print(f"evaluated {len(variants)} modes in {time.perf_counter() - t0:.1f} s; results in {out}")
    return 0
