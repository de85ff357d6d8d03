"""``oneact-gym bench``: the Table 1 grid, measured and printed beside the paper's numbers."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from oneact_gym._outputs import output_lock, refuse_overlap
from oneact_gym._text import plural
from oneact_gym.cli._args import (
    THREADS_HELP,
    UserError,
    add_backend_arguments,
    backend_session,
    check_output_dir,
    comma_list,
    device_name,
    execution_modes,
    nonnegative_int,
    positive_float,
    positive_int,
    registered_task_list,
)
from oneact_gym.policies.config import PRESETS

if TYPE_CHECKING:
    from pathlib import Path

    from oneact_gym.experiments.bench.grid import BenchConfig

__all__ = ["BUDGET_CHOICES", "SUITE_CHOICES", "add_arguments", "bench_config", "run"]

#: the keys of ``oneact_gym.experiments.bench.grid.BUDGETS``, written out because importing the
#: benchmark
#: triples the start-up time of ``--help`` (a test keeps the two equal)
BUDGET_CHOICES = ("smoke", "cpu", "paper")

#: ``table1``: the paper's grid; ``execution``: execution rules x perturbations
#: (oneact_gym.experiments.bench.execution_suite), on the same models
SUITE_CHOICES = ("table1", "execution")
PERTURBATION_CHOICES = ("clean", "displace", "obs_noise", "action_noise", "latency", "wallclock")

# option -> BenchConfig field, for the options that override the budget's value as given
_FIELDS = {
    "tasks": "tasks",
    "demos": "demos",
    "seeds": "seeds",
    "episodes": "episodes",
    "variants": "variants",
    "cutoffs": "cutoffs",
    "baselines": "baselines",
    "bc_batches": "bc_batches",
    "envs": "n_envs",
    "max_steps": "max_steps",
    "device": "device",
    "obs": "obs",
    "preset": "preset",
    "image_size": "image_size",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym bench``; every grid option overrides the budget's value."""
    parser.add_argument(
        "--budget",
        choices=BUDGET_CHOICES,
        default="smoke",
        help="named grid: smoke (minutes, CI), cpu (the state grid, hours), paper (pixels, GPU)",
    )
    parser.add_argument(
        "--suite",
        choices=SUITE_CHOICES,
        default="table1",
        help="table1: the paper's grid; execution: execution rules x perturbations",
    )
    parser.add_argument(
        "--rules",
        type=execution_modes,
        default=None,
        help="--suite execution: execution modes (default: the suite's ten), e.g. "
        "none,cogact,bid, a group, or 'all'",
    )
    parser.add_argument(
        "--perturbations",
        type=comma_list(str, choices=lambda: PERTURBATION_CHOICES),
        default=None,
        help="--suite execution: clean and perturbations, each at two sizes; wallclock: "
        "inference taking 1, 2, 5, 10 ticks (default: all)",
    )
    parser.add_argument(
        "--obs",
        choices=("state", "pixels"),
        default=None,
        help="input (default: the budget's; pixels picks the paper preset with CUDA, cpu-pixels "
        "without, unless --preset names one)",
    )
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default=None, help="ACT preset (default: the budget's)"
    )
    parser.add_argument(
        "--image-size", type=positive_int, default=None, help="camera side [px] (--obs pixels)"
    )
    parser.add_argument("--out", default=None, help="output folder (default: bench_<budget>)")
    parser.add_argument(
        "--tasks", type=registered_task_list(), default=None, help="e.g. push,stack"
    )
    parser.add_argument(
        "--demos", type=comma_list(positive_int), default=None, help="e.g. 25,100,400"
    )
    parser.add_argument(
        "--seeds", type=comma_list(nonnegative_int), default=None, help="training seeds, e.g. 0,1"
    )
    parser.add_argument(
        "--episodes", type=positive_int, default=None, help="evaluation episodes per cell"
    )
    parser.add_argument(
        "--steps", type=positive_int, default=None, help="training steps (every task)"
    )
    parser.add_argument(
        "--variants",
        type=str,
        default=None,
        help="execution modes and variants (any registered name, a group, the cutoff sweep's "
        "names, or 'all'; see --list-variants)",
    )
    parser.add_argument(
        "--cutoffs",
        type=comma_list(positive_float),
        default=None,
        help="reset cutoffs swept for reset+adaptive (beta 1), e.g. 0.25,1,2",
    )
    parser.add_argument(
        "--baselines",
        type=comma_list(str, choices=lambda: ("bc",)),
        default=None,
        help="'bc': imitation's BC (needs the [imitation] extra)",
    )
    parser.add_argument("--bc-batches", type=positive_int, default=None, help="BC gradient steps")
    parser.add_argument(
        "--envs", type=positive_int, default=None, help="evaluation envs in lockstep"
    )
    parser.add_argument(
        "--max-steps", type=positive_int, default=None, help="cap on episode length [steps]"
    )
    parser.add_argument(
        "--device", type=device_name, default=None, help="auto, cpu, cuda, cuda:1 ..."
    )
    parser.add_argument("--threads", type=positive_int, default=None, help=THREADS_HELP)
    _add_policy_arguments(parser)
    parser.add_argument("--list-variants", action="store_true", help="print the variants and exit")
    _add_set_argument(parser)
    add_backend_arguments(parser)
    parser.add_argument(
        "--no-progress", action="store_true", help="hide progress bars (stage lines stay)"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="print only the final summary (implies --no-progress)"
    )


def _add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    """``--policy NAME=DIR`` (repeatable) and ``--no-grid``."""
    parser.add_argument(
        "--policy",
        dest="policies",
        action="append",
        type=_policy_spec,
        default=None,
        metavar="NAME=DIR",
        help="also evaluate a saved policy folder, ours or LeRobot's (as oneact-gym eval loads "
        "it), in the bench's variants on the grid's scenes; repeatable; reported in "
        "policies.md/csv and appended to results.md",
    )
    parser.add_argument(
        "--no-grid",
        action="store_true",
        help="with --policy: evaluate only the given policies (no grid models are trained)",
    )


def _add_set_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="ACTConfig fields changed from the preset in every model, values as JSON (e.g. "
        "--set aux_scene_weight=1.0); part of each model's key",
    )


def bench_config(args: argparse.Namespace) -> BenchConfig:
    """The grid ``args`` asks for: the ``--budget``'s, with the options given overriding it.

    Another ``--obs`` than the budget's picks that input's preset and image size; another preset
    than the budget's trains with that preset's steps (``PRESET_BENCH_STEPS``) unless ``--steps``
    is given or the budget sets its own sizes (``smoke``).
    """
    from dataclasses import replace

    from oneact_gym.cli._args import act_overrides
    from oneact_gym.experiments.bench.grid import BUDGETS, PRESET_BENCH_STEPS
    from oneact_gym.tasks import task_names

    changes = {f: getattr(args, a) for a, f in _FIELDS.items() if getattr(args, a) is not None}
    if args.steps is not None:
        changes["steps"] = {t: args.steps for t in task_names()}
    budget = BUDGETS[args.budget]
    if changes.get("obs", budget.obs) != budget.obs:
        # another input than the budget's: its preset and image size follow the input
        changes.setdefault("preset", None)
        changes.setdefault("image_size", None)
    if (
        changes.get("preset", budget.preset) != budget.preset
        and budget.steps == PRESET_BENCH_STEPS[str(budget.preset)]
    ):
        changes.setdefault("steps", None)
    if getattr(args, "set", None):
        changes["act_overrides"] = act_overrides(
            args.set, reserved={"cameras": "--obs", "image_size": "--image-size"}
        )
    return replace(budget, **changes)


def run(args: argparse.Namespace) -> int:
    """Run or resume the grid, print the Markdown tables and a one-line summary."""
    from pathlib import Path

    from oneact_gym.experiments.bench.grid import all_variants

    cfg = bench_config(args)
    if args.list_variants:
        for name, (mode, params) in all_variants(cfg.cutoffs).items():
            print(f"{name}: mode={mode} {params}")
        return 0
    out = Path(args.out or f"bench_{args.budget}")
    # a grid's own model as a --policy (OUT/models/...) is meant: only OUT itself is refused
    policies = [(f"--policy {n}=", d) for n, d in args.policies or ()]
    refuse_overlap([("--out", out)], policies, holds=False)
    check_output_dir(out)
    if args.policies and args.suite != "table1":
        raise UserError("--policy works with --suite table1 only")
    if args.no_grid and not args.policies:
        raise UserError("--no-grid needs at least one --policy NAME=DIR")
    with output_lock(out):  # one writer per bench folder (the Ray driver holds it)
        return _run_locked(args, cfg, out)


def _run_locked(args: argparse.Namespace, cfg: BenchConfig, out: Path) -> int:
    """:func:`run` once ``--out`` is checked and locked."""
    from dataclasses import replace
    from pathlib import Path

    from oneact_gym.experiments.bench.grid import run_benchmark
    from oneact_gym.policies.devices import set_torch_threads

    set_torch_threads(args.threads, cfg.device)
    if args.policies:
        from oneact_gym.experiments.bench.saved_policies import load_policies

        args.policies = load_policies(cfg, args.policies)  # a bad --policy fails before the grid
    if args.no_grid:
        return _run_policies(args, cfg, out, None)
    with backend_session(args) as ray_backend:
        if ray_backend is not None:
            # Ray replay actors augment; the dataset is the same for any number of them
            cfg = replace(cfg, workers=max(cfg.workers, ray_backend.cpus()))
        if args.suite == "execution":
            return _run_execution(args, cfg, out, ray=ray_backend is not None)
        if ray_backend is not None:
            from oneact_gym.experiments.bench.ray_bench import fill_grid

            fill_grid(
                cfg,
                out,
                progress_bar=not (args.no_progress or args.quiet),
                say=(lambda msg: None) if args.quiet else lambda msg: print(msg, flush=True),
            )
        result = run_benchmark(
            cfg, out, progress_bar=not (args.no_progress or args.quiet), verbose=not args.quiet
        )
    if args.policies:
        _run_policies(args, cfg, out, Path(result["files"]["md"]))
    print(Path(result["files"]["md"]).read_text())
    grid = " x ".join(
        (
            plural(len(cfg.tasks), "task"),
            plural(len(cfg.demos), "demo count"),
            plural(len(cfg.seeds), "seed"),
        )
    )
    print(
        f"oneact-gym bench {args.budget}: {plural(len(result['cells']), 'cell')} ({grid}), "
        f"wall time {result['wall_time_s']:.0f} s; tables in {out}/results.md"
    )
    return 0


def _policy_spec(text: str) -> tuple[str, str]:
    """``argparse`` type of ``--policy``: ``NAME=DIR``."""
    from oneact_gym.experiments.bench.saved_policies import parse_policy_spec

    try:
        return parse_policy_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _run_policies(
    args: argparse.Namespace, cfg: object, out: object, grid_md: object | None
) -> int:
    """``--policy``: evaluate the saved policies, write ``policies.md/csv``; append the section
    to the grid's ``results.md`` (the path ``grid_md``) or, with ``--no-grid``, print it."""
    from pathlib import Path

    from oneact_gym._io import atomic_write_text
    from oneact_gym.experiments.bench.saved_policies import (
        policies_markdown,
        run_policies,
        write_policy_reports,
    )

    say = (lambda msg: None) if args.quiet else lambda msg: print(msg, flush=True)
    progress = not (args.no_progress or args.quiet)
    folder = Path(str(out))
    folder.mkdir(parents=True, exist_ok=True)
    cells = run_policies(cfg, folder, args.policies, progress_bar=progress, say=say)
    files = write_policy_reports(cells, cfg, folder)
    if grid_md is not None:
        md = Path(str(grid_md))
        atomic_write_text(md, md.read_text() + "\n" + policies_markdown(cells, cfg))
        return 0
    print(Path(files["md"]).read_text())
    print(
        f"oneact-gym bench --policy: {plural(len(args.policies), 'policy', 'policies')}, "
        f"{plural(len(cells), 'cell')}; tables in {files['md']}"
    )
    return 0


def _run_execution(args: argparse.Namespace, cfg: object, out: object, ray: bool) -> int:
    """``--suite execution``: the rules x perturbations grid on the budget's models; with
    ``ray``, each model and its cells as a Ray task first (the reports are the local code's)."""
    from pathlib import Path

    from oneact_gym.experiments.bench.execution_suite import ExecutionSuite, run_execution_suite

    kw = {}
    if args.rules is not None:
        kw["rules"] = tuple(args.rules)
    if args.perturbations is not None:
        kw["perturbations"] = tuple(args.perturbations)
    suite = ExecutionSuite(bench=cfg, **kw)  # type: ignore[arg-type]
    if ray:
        from oneact_gym.experiments.bench.ray_suite import fill_suite

        quiet = (lambda msg: None) if args.quiet else lambda msg: print(msg, flush=True)
        fill_suite(suite, out, progress_bar=not (args.no_progress or args.quiet), say=quiet)
    result = run_execution_suite(
        suite, out, progress_bar=not (args.no_progress or args.quiet), verbose=not args.quiet
    )
    print(Path(result["files"]["md"]).read_text())
    print(
        f"oneact-gym bench {args.budget} --suite execution: "
        f"{plural(len(result['cells']), 'cell')}, wall time {result['wall_time_s']:.0f} s; "
        f"tables in {out}/execution_results.md"
    )
    return 0
