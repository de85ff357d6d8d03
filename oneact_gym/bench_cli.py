"""``oneact-gym bench``: the Table 1 grid, measured and printed beside the paper's numbers."""

from __future__ import annotations

import argparse

__all__ = ["add_arguments", "run"]


def _list(cast):
    def parse(text: str):
        try:
            return tuple(cast(x) for x in text.split(",") if x.strip())
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"bad list {text!r}: {exc}") from exc

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym bench``; every grid option overrides the budget's value."""
    parser.add_argument("--budget", choices=("smoke", "cpu", "paper"), default="smoke")
    parser.add_argument("--out", default=None, help="output folder (default: bench_<budget>)")
    parser.add_argument("--tasks", type=_list(str), default=None, help="e.g. push,stack")
    parser.add_argument("--demos", type=_list(int), default=None, help="e.g. 25,100,400")
    parser.add_argument("--seeds", type=_list(int), default=None, help="training seeds, e.g. 0,1")
    parser.add_argument("--episodes", type=int, default=None, help="evaluation episodes per cell")
    parser.add_argument("--steps", type=int, default=None, help="training steps (every task)")
    parser.add_argument("--variants", type=_list(str), default=None, help="variant names")
    parser.add_argument("--cutoffs", type=_list(float), default=None, help="reset cutoff sweep")
    parser.add_argument(
        "--baselines",
        type=_list(str),
        default=None,
        help="'bc': imitation's BC (extra)",
    )
    parser.add_argument("--bc-batches", type=int, default=None, help="BC gradient steps")
    parser.add_argument("--envs", type=int, default=None, help="evaluation envs in lockstep")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on episode length")
    parser.add_argument("--device", default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1)")
    parser.add_argument("--list-variants", action="store_true", help="print the variants and exit")
    parser.add_argument(
        "--no-progress", action="store_true", help="hide progress bars (stage lines stay)"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="print only the final summary (implies --no-progress)"
    )


def run(args: argparse.Namespace) -> int:
    """Run or resume the grid, print the Markdown tables and a one-line summary."""
    from dataclasses import replace
    from pathlib import Path

    from oneact_gym.benchmark import BUDGETS, all_variants, run_benchmark

    cfg = BUDGETS[args.budget]
    changes: dict = {}
    for name, attr in (
        ("tasks", "tasks"),
        ("demos", "demos"),
        ("seeds", "seeds"),
        ("episodes", "episodes"),
        ("variants", "variants"),
        ("cutoffs", "cutoffs"),
        ("baselines", "baselines"),
        ("bc_batches", "bc_batches"),
        ("envs", "n_envs"),
        ("max_steps", "max_steps"),
        ("device", "device"),
    ):
        value = getattr(args, name)
        if value is not None:
            changes[attr] = value
    if args.steps is not None:
        changes["steps"] = {t: args.steps for t in ("push", "pick_and_place", "stack")}
    cfg = replace(cfg, **changes)
    if args.list_variants:
        for name, (mode, params) in all_variants(cfg.cutoffs).items():
            print(f"{name}: mode={mode} {params}")
        return 0
    from oneact_gym.pipeline import set_torch_threads

    set_torch_threads(args.threads, cfg.device)
    out = Path(args.out or f"bench_{args.budget}")
    result = run_benchmark(
        cfg, out, progress_bar=not (args.no_progress or args.quiet), verbose=not args.quiet
    )
    print(Path(result["files"]["md"]).read_text())
    print(
        f"oneact-gym bench {args.budget}: {len(result['cells'])} cells "
        f"({len(cfg.tasks)} tasks x {len(cfg.demos)} demo counts x {len(cfg.seeds)} seeds), "
        f"wall time {result['wall_time_s']:.0f} s; tables in {out}/results.md"
    )
    return 0
