"""``oneact-gym bench --policy NAME=DIR``: saved policies -- ours or LeRobot's -- evaluated in
the bench's variants, on the same scenes, episodes and env settings as the grid's cells.

Each policy folder is loaded the way ``oneact-gym eval`` loads it
(:func:`oneact_gym.policies.factory.load_chunk_policy`) and evaluated through
:func:`oneact_gym.experiments.stages.evaluate_variants`, the path and cache key
(:func:`oneact_gym.experiments.stages.
eval_cache_key`) of every grid cell; results are cached as ``OUT/policies/<name>/<task>/
<variant>.json``. A policy of ours runs on the task it was trained on (an error when the bench
does not run that task); a LeRobot policy records no task and runs on every bench task (narrow
them with ``--tasks``; a task whose observation sizes it does not read is refused). The report
(``policies.md``, ``policies.csv``) gives each (policy, variant) with its 95 % Wilson interval
and the exact McNemar comparison, scene by scene, against the first policy and against plain
chunking.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from oneact_gym._io import atomic_write_text
from oneact_gym.experiments.bench.cells import CellResult, aggregate, compare_paired
from oneact_gym.experiments.stages import EvalEnvs, evaluate_variants
from oneact_gym.policies.task_check import check_policy_inputs, trained_task

__all__ = [
    "LoadedPolicy",
    "PolicyCell",
    "load_policies",
    "parse_policy_spec",
    "policies_markdown",
    "run_policies",
    "write_policy_reports",
]

#: the variant every policy is compared with, when the bench evaluates it
PLAIN = "plain_chunking"
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclass(frozen=True)
class PolicyCell:
    """One (policy, task, variant) result: ``cell`` holds it as a one-seed bench cell (seed 0,
    ``n_demos`` 0), so :func:`oneact_gym.experiments.bench.cells.compare_paired` pairs it scene by
    scene."""

    policy: str
    path: str
    kind: str
    cell: CellResult


def parse_policy_spec(text: str) -> tuple[str, str]:
    """``"NAME=DIR"`` -> ``(NAME, DIR)``; NAME is letters, digits, ``_ . -`` (a folder name).

    Raises:
        ValueError: no ``=``, an empty or unsafe name, or an empty folder.
    """
    name, sep, path = text.partition("=")
    if not sep or not _NAME.fullmatch(name) or not path:
        raise ValueError(
            f"--policy {text!r}: expected NAME=DIR, NAME of letters, digits, '_', '.', '-'"
        )
    return name, path


@dataclass(frozen=True)
class LoadedPolicy:
    """A ``--policy`` loaded: its name and folder, the chunk policy, the ``gym.make`` arguments of
    the observations it reads, its weights key, what it is, and the bench tasks it runs on."""

    name: str
    path: str
    policy: Any
    env_kwargs: dict[str, Any]
    weights: str
    kind: str
    tasks: tuple[str, ...]


def load_policies(config: Any, policies: Sequence[tuple[str, str]]) -> list[LoadedPolicy]:
    """Load each ``(name, folder)`` the way ``oneact-gym eval`` does and pick its bench tasks
    (``config``: the bench's :class:`oneact_gym.experiments.bench.grid.BenchConfig`); call it
    before a long
    grid so that a bad ``--policy`` fails at once.

    Raises:
        ValueError: a name given twice, a folder that is not a policy, or a policy that runs on
            none of the bench's tasks (one line, naming the ``--policy``).
    """
    from oneact_gym.policies.factory import load_chunk_policy

    names = [n for n, _ in policies]
    if len(set(names)) != len(names):
        raise ValueError(f"--policy names must differ, got {names}")
    loaded = []
    for name, path in policies:
        try:
            policy, env_kw, weights, kind = load_chunk_policy(path, config.device)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"--policy {name}: {exc}") from None
        tasks = _tasks(name, policy, config)
        p = LoadedPolicy(name, str(path), policy, dict(env_kw), weights, kind, tasks)
        for task in p.tasks:
            with EvalEnvs(task, 1, _env_kwargs(p)) as one:
                _check_inputs(name, task, policy, one)
        loaded.append(p)
    return loaded


def _env_kwargs(p: LoadedPolicy) -> dict[str, Any]:
    """The grid's env settings (published evaluation gain) with the inputs ``p`` reads."""
    from oneact_gym.evaluation.envs import eval_env_kwargs

    return eval_env_kwargs(**p.env_kwargs)


def run_policies(
    config: Any,
    out: str | Path,
    policies: Sequence[tuple[str, str]] | Sequence[LoadedPolicy],
    progress_bar: bool = False,
    say: Callable[[str], None] = lambda msg: None,
) -> list[PolicyCell]:
    """Evaluate each policy (``(name, folder)`` pairs, or :func:`load_policies`' result) in
    ``config``'s variants on its tasks, on the grid's scenes and env settings; every result is
    cached under ``out/policies/<name>/<task>/``. Returns the cells in policy, task, variant
    order.

    Raises:
        ValueError: see :func:`load_policies`, or a task whose observations the policy cannot
            read.
    """
    loaded = [p for p in policies if isinstance(p, LoadedPolicy)]
    if len(loaded) != len(policies):
        loaded = load_policies(config, policies)  # type: ignore[arg-type]
    variants = config.variant_table()
    cells: list[PolicyCell] = []
    for p in loaded:
        say(f"[bench] policy {p.name}: {p.kind} from {p.path} on {', '.join(p.tasks)}")
        for task in p.tasks:
            results = _evaluate(config, Path(out), p, task, variants, progress_bar, say)
            for variant, res in results.items():
                cell = aggregate(task, 0, variant, variants[variant][0], {0: res}, None)
                cells.append(PolicyCell(p.name, p.path, p.kind, cell))
    return cells


def _tasks(name: str, policy: Any, config: Any) -> tuple[str, ...]:
    """The bench tasks ``policy`` runs on: its training task, or every task (LeRobot's)."""
    trained = trained_task(policy)
    if trained is None:
        return tuple(config.tasks)
    if trained not in config.tasks:
        raise ValueError(
            f"--policy {name}: trained on task {trained!r}, which this bench does not run "
            f"(tasks {list(config.tasks)}): add it with --tasks {trained}"
        )
    return (trained,)


def _evaluate(
    config: Any,
    out: Path,
    p: LoadedPolicy,
    task: str,
    variants: Mapping[str, tuple[str, dict[str, Any]]],
    progress_bar: bool,
    say: Callable[[str], None],
) -> dict[str, Any]:
    """One policy on one task (checked by :func:`load_policies`), on the grid's env settings."""

    def report(variant: str, res: Any, cached: bool) -> None:
        took = " (cached)" if cached else f" ({res.wall_time_s:.0f} s)"
        say(f"[bench] policy {p.name} {task} {variant:>31}: {res.summary()}{took}")

    with EvalEnvs(task, min(config.n_envs, config.episodes), _env_kwargs(p)) as envs:
        return evaluate_variants(
            p.policy,
            variants,
            envs,
            out / "policies" / p.name / task,
            weights=p.weights,
            episodes=config.episodes,
            eval_seed=config.eval_seed,
            max_steps=config.max_steps,
            progress_bar=progress_bar,
            on_result=report,
        )


def _check_inputs(name: str, task: str, policy: Any, envs: EvalEnvs) -> None:
    """Raise ``ValueError`` (one line) unless the task's observations fit what ``policy`` reads."""
    try:
        check_policy_inputs(policy, envs.get()[0])
    except ValueError as exc:
        fix = "" if hasattr(policy, "check_env") else "; pick its task with --tasks"
        raise ValueError(f"--policy {name} on {task}: {exc}{fix}") from None


# ---------------------------------------------------------------------- report
def _pct(c: CellResult) -> str:
    return f"{100 * c.success_rate:.1f} [{100 * c.ci95[0]:.0f}-{100 * c.ci95[1]:.0f}]"


def _pairs(cells: Sequence[PolicyCell]) -> list[tuple[str, str, str, CellResult, CellResult]]:
    """(task, A, B, cell A, cell B): each policy vs the first one in the same variant, and each
    variant vs plain chunking within one policy."""
    by = {(p.policy, p.cell.task, p.cell.variant): p.cell for p in cells}
    first = cells[0].policy if cells else ""
    out = []
    for p in cells:
        c = p.cell
        base = by.get((first, c.task, c.variant))
        if p.policy != first and base is not None:
            out.append((c.task, f"{p.policy} {c.variant}", f"{first} {c.variant}", c, base))
    for p in cells:
        c = p.cell
        plain = by.get((p.policy, c.task, PLAIN))
        if c.variant != PLAIN and plain is not None:
            out.append((c.task, f"{p.policy} {c.variant}", f"{p.policy} {PLAIN}", c, plain))
    return out


def policies_markdown(cells: Sequence[PolicyCell], config: Any) -> str:
    """The ``--policy`` section: per task a table (rows: policies, columns: variants), then the
    paired comparisons."""
    lines = [
        "## Saved policies (`--policy`)",
        "",
        f"{config.episodes} evaluation episodes per cell on the grid's scenes (scene seeds "
        f"{config.eval_seed}..), the grid's env settings. Cell: success rate [%] "
        "[95 % Wilson interval].",
        "",
    ]
    variants = list(dict.fromkeys(p.cell.variant for p in cells))
    by = {(p.policy, p.cell.task, p.cell.variant): p for p in cells}
    for task in dict.fromkeys(p.cell.task for p in cells):
        lines += [f"### {task}", "", "| policy | kind | " + " | ".join(variants) + " |"]
        lines.append("|---|---" + "|---" * len(variants) + "|")
        for name in dict.fromkeys(p.policy for p in cells if p.cell.task == task):
            kind = next(p.kind for p in cells if p.policy == name)
            row = [
                _pct(by[(name, task, v)].cell) if (name, task, v) in by else "" for v in variants
            ]
            lines.append(f"| {name} | {kind} | " + " | ".join(row) + " |")
        lines.append("")
    rows = []
    for task, a_name, b_name, a, b in _pairs(cells):
        n, only_a, only_b, p = compare_paired(a, b)
        rows.append(
            f"| {task} | {a_name} | {b_name} | {100 * a.success_rate:.1f} | "
            f"{100 * b.success_rate:.1f} | {n} | {only_a} | {only_b} | {p:.3g} |"
        )
    if rows:
        lines += [
            "### Paired comparisons",
            "",
            "Same scenes: `only A` / `only B` count the scenes only A / only B solved; p is the "
            "two-sided exact McNemar test.",
            "",
            "| task | A | B | A [%] | B [%] | scenes | only A | only B | p |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
        ]
    return "\n".join(lines)


def write_policy_reports(
    cells: Sequence[PolicyCell], config: Any, out: str | Path
) -> dict[str, str]:
    """Write ``policies.md`` and ``policies.csv`` under ``out``; returns name -> path."""
    drop = ("n_demos", "n_seeds", "std_over_seeds", "paper_percent", "diff_points")
    rows = [
        {"policy": p.policy, "kind": p.kind, "path": p.path,
         **{k: v for k, v in p.cell.to_row().items() if k not in drop}}
        for p in cells
    ]  # fmt: skip
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    out = Path(out)
    md = atomic_write_text(
        out / "policies.md", "# oneact-gym bench\n\n" + policies_markdown(cells, config)
    )
    return {"md": str(md), "csv": str(atomic_write_text(out / "policies.csv", buf.getvalue()))}
