"""The benchmark: the paper's Table 1 grid, measured here and printed beside the paper's numbers.

Grid: tasks (default: every task of :mod:`oneact_gym.tasks`) x augmented-demo counts x training
seeds x ensembling variants. One ACT model per (task, demos, seed) serves every variant, and
every cell is evaluated on the same seeded scenes (:data:`oneact_gym.tasks.EVAL_SEED` ..).
Variants are the paper's Table 1 columns (:data:`oneact_gym.execution.presets.
PAPER_VARIANTS`), ours (plain chunking, newest-weighted reset+adaptive), and a cutoff sweep of
reset+adaptive (beta 1): the published cutoff 0.5 was tuned on pixel inputs.

Everything is cached per cell (``OUT/cells/<task>/d<N>_s<seed>/<variant>.json``, through
:func:`oneact_gym.experiments.stages.evaluate_variants`, the evaluation path and cache key ``run``
uses too)
and per model (``OUT/models/<task>/d<N>_s<seed>``), so an interrupted bench resumes, and a
bigger grid reuses the cells of a smaller one. One dataset per task (``OUT/data/<task>``, the
largest demo count); a model for N demos trains on its first N episodes. The cells, the paper's
numbers and the comparisons live in :mod:`oneact_gym.experiments.bench.cells`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym._io import atomic_write_text
from oneact_gym._outputs import writes_output
from oneact_gym._text import plural
from oneact_gym.experiments.bench.cells import (
    CellResult,
    aggregate,
    compare,
    compare_paired,
    load_paper_table,
    paper_value,
    smoothness_lines,
)
from oneact_gym.experiments.stages import (
    EvalEnvs,
    check_dataset,
    check_device,
    ensure_dataset,
    ensure_policy,
    evaluate_variants,
    weights_key,
)
from oneact_gym.tasks import EVAL_SEED, canonical_task_name, task_names

__all__ = [
    "BUDGETS",
    "PAIRED_QUESTIONS",
    "BenchConfig",
    "CellResult",
    "all_variants",
    "sweep_variants",
    "compare_paired",
    "load_paper_table",
    "paper_value",
    "run_benchmark",
]

DEMOS: tuple[int, ...] = (25, 50, 100, 200, 400)
CUTOFF_SWEEP: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)

#: The questions the report answers pair by pair (variant A, variant B, what "A beats B" asks).
PAIRED_QUESTIONS: tuple[tuple[str, str, str], ...] = (
    ("reset_and_adaptive_k_beta_1", "baseline_fixed_k", "the paper's method vs ACT's ensembling"),
    ("plain_chunking", "reset_and_adaptive_k_beta_1", "no ensembling vs the paper's method"),
    ("reset_and_adaptive_k_beta_1", "only_adaptive_k_beta_1", "do resets add to adaptive k?"),
    ("only_reset", "baseline_fixed_k", "do resets add to fixed k?"),
)


def table1_tasks() -> tuple[str, ...]:
    """The registered tasks the paper's Table 1 has numbers for: the grid's default tasks.

    Other registered tasks (the Fetch tasks, your own) run when named with ``--tasks``; their
    rows have no paper column.
    """
    modes = load_paper_table()["modes"]
    in_paper: set[str] = set()

    def collect(node: Any) -> None:
        for key, value in node.items():
            if isinstance(value, list):
                in_paper.add(key)
            elif isinstance(value, Mapping):
                collect(value)

    collect(modes)
    return tuple(t for t in task_names() if t in in_paper)


_PANDA_TASKS = ("push", "pick_and_place", "stack")


def _task_steps(preset: str) -> dict[str, int]:
    """The Panda tasks' training steps with ``preset`` where ``--steps`` is not given: what
    ``run`` trains (:meth:`~oneact_gym.tasks.TaskSpec.default_train_steps`)."""
    from oneact_gym.policies.config import PRESET_DEFAULT_STEPS
    from oneact_gym.tasks import get_task

    steps = PRESET_DEFAULT_STEPS[preset]
    return {t: get_task(t).default_train_steps(steps, preset) for t in _PANDA_TASKS}


#: Training steps per task a grid trains with each ACT preset when no steps are given (``bench
#: --steps``). ``cpu`` and ``cpu-pixels``: the main job's (``run``'s) steps, so the grid's models
#: are the main job's models: ``cpu`` 750 (#29: batch 128 at lr 3e-4), stack 3000 (the task's
#: own, :attr:`~oneact_gym.tasks.TaskSpec.train_steps`: at 1500 every ensembled stack cell at 400
#: demos fell 34-48 points, docs/results.md, "The cpu Table 1 grid with the new recipe");
#: ``cpu-pixels`` 6000 (100 push demos reach 92 % at 6000 steps, 54-64 % at 3000, #13), stack
#: 12000; ``paper``: 20000.
PRESET_BENCH_STEPS: dict[str, dict[str, int]] = {
    "cpu": _task_steps("cpu"),
    "cpu-pixels": _task_steps("cpu-pixels"),
    "paper": dict.fromkeys(_PANDA_TASKS, 20000),
}


@dataclass
class BenchConfig:
    """One benchmark grid (sizes in demos / episodes / gradient steps).

    Attributes:
        tasks: tasks to run (default: :func:`table1_tasks`, the registered tasks of the paper's
            Table 1; any registered task may be named).
        demos: augmented-demo counts.
        seeds: training seeds (one model per seed).
        episodes: evaluation episodes per cell.
        steps: training steps per task (a task not listed: 3000; ``None``: the preset's,
            :data:`PRESET_BENCH_STEPS`).
        obs: ``"state"`` or ``"pixels"``.
        preset: ACT preset (``None``: ``"cpu"`` for state; for pixels ``"paper"`` where CUDA
            is available, else ``"cpu-pixels"``: :func:`oneact_gym.policies.config.default_preset`).
        variants: execution modes and variants (registered names, groups, the sweep's names,
            ``"all"``, as a tuple or a comma-separated string; ``None``: :func:`all_variants`
            with ``cutoffs``).
        cutoffs: reset+adaptive (beta 1) cutoffs swept.
        baselines: ``("bc",)`` adds imitation's BC (needs the ``[imitation]`` extra).
        bc_batches: BC gradient steps.
        n_envs: evaluation envs in lockstep.
        eval_seed: first evaluation scene seed (:data:`oneact_gym.tasks.EVAL_SEED`).
        max_steps: cap on evaluation episode length (``None``: the env's time limit).
        image_size: camera side [px] for pixels (``None``: the preset's, 64 for ``cpu-pixels``,
            else 96).
        device: torch device (``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:N"``).
        workers: augmentation processes.
        act_overrides: :class:`~oneact_gym.policies.ACTConfig` fields changed from the preset
            in every model (``bench --set KEY=VALUE``; part of each model's stage key, so a
            bench folder never mixes models of two settings).
    """

    tasks: tuple[str, ...] = field(default_factory=table1_tasks)
    demos: tuple[int, ...] = DEMOS
    seeds: tuple[int, ...] = (0, 1)
    episodes: int = 50
    steps: dict[str, int] | None = None
    obs: str = "state"
    preset: str | None = None
    variants: tuple[str, ...] | None = None
    cutoffs: tuple[float, ...] = CUTOFF_SWEEP
    baselines: tuple[str, ...] = ()
    bc_batches: int = 3000
    n_envs: int = 5
    eval_seed: int = EVAL_SEED
    max_steps: int | None = None
    image_size: int | None = None
    device: str = "auto"
    workers: int = 1
    act_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError(f"tasks must not be empty; use some of {list(task_names())}")
        from oneact_gym.policies.config import PRESET_IMAGE_SIZE, default_preset

        if self.preset is None and self.obs in ("state", "pixels"):
            self.preset = default_preset(self.obs)[0]
        if self.image_size is None:
            self.image_size = PRESET_IMAGE_SIZE.get(str(self.preset), 96)
        self.act_overrides = dict(self.act_overrides)
        try:
            self.tasks = tuple(canonical_task_name(t) for t in self.tasks)
        except ValueError:
            raise ValueError(
                f"tasks must be among {list(task_names())}, got {list(self.tasks)}"
            ) from None
        if not self.demos or not all(_is_int(d, 1) for d in self.demos):
            raise ValueError(f"demos must be integers >= 1, got {list(self.demos)}")
        if not self.seeds or not all(_is_int(s, 0) for s in self.seeds):
            raise ValueError(f"seeds must be integers >= 0 (at least one), got {list(self.seeds)}")
        for name, low in (("episodes", 1), ("n_envs", 1), ("bc_batches", 1), ("eval_seed", 0),
                          ("image_size", 1), ("workers", 1)):  # fmt: skip
            if not _is_int(getattr(self, name), low):
                raise ValueError(f"{name} must be an integer >= {low}, got {getattr(self, name)!r}")
        if self.max_steps is not None and not _is_int(self.max_steps, 1):
            raise ValueError(f"max_steps must be an integer >= 1 or None, got {self.max_steps!r}")
        if self.obs not in ("state", "pixels"):
            raise ValueError(f"obs must be 'state' or 'pixels', got {self.obs!r}")
        if self.preset not in PRESET_BENCH_STEPS:
            raise ValueError(
                f"preset must be one of {sorted(PRESET_BENCH_STEPS)}, got {self.preset!r}"
            )
        if self.steps is None:
            self.steps = dict(PRESET_BENCH_STEPS[str(self.preset)])
        bad_steps = {t: n for t, n in dict(self.steps).items() if not _is_int(n, 0)}
        if bad_steps:
            raise ValueError(f"steps must be integers >= 0 per task, got {bad_steps}")
        if not all(
            isinstance(c, (int, float)) and math.isfinite(c) and c > 0 for c in self.cutoffs
        ):
            raise ValueError(f"cutoffs must be finite numbers > 0, got {list(self.cutoffs)}")
        if self.variants is not None:
            from oneact_gym.execution.registry import ModeError, get_mode, parse_modes

            sweep = sweep_variants(self.cutoffs)
            every = isinstance(self.variants, str) and self.variants.strip() == "all"
            self.variants = parse_modes(self.variants, extra=sweep)
            if every:  # all the grid can run: every mode without a weak policy, and the sweep
                self.variants = tuple(
                    v for v in self.variants if not get_mode(v, sweep).needs_weak_policy
                )
            weak = [v for v in self.variants if get_mode(v, sweep).needs_weak_policy]
            if weak:
                raise ModeError(
                    f"{', '.join(weak)} needs a weak policy, which the Table 1 grid does not "
                    "train: run it with bench --suite execution"
                )
        bad_b = [b for b in self.baselines if b != "bc"]
        if bad_b:
            raise ValueError(f"baselines must be among ['bc'], got {bad_b}")
        check_device(self.device)
        self.demos = tuple(sorted(int(d) for d in self.demos))
        self.seeds = tuple(int(s) for s in self.seeds)
        if self.act_overrides and self.preset is not None:
            from oneact_gym.envs.cameras import CAMERA_NAMES
            from oneact_gym.policies.config import make_config

            # unknown or invalid --set fields fail here, before any work
            make_config(str(self.preset), cameras=() if self.obs == "state" else CAMERA_NAMES,
                        image_size=self.image_size, **self.act_overrides)  # fmt: skip

    def variant_table(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """The variants this grid evaluates: name -> (mode, params)."""
        if self.variants is None:
            return all_variants(self.cutoffs)
        from oneact_gym.execution.registry import get_mode

        sweep = sweep_variants(self.cutoffs)
        return {n: get_mode(n, sweep).cache_key() for n in self.variants}

    def env_kwargs(self) -> dict[str, Any]:
        """Evaluation env keyword arguments (published evaluation gain K_pos 20)."""
        from oneact_gym.evaluation.envs import eval_env_kwargs

        return eval_env_kwargs(self.obs, self.image_size)


def _is_int(value: Any, minimum: int) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= minimum


def sweep_variants(cutoffs: Sequence[float] = CUTOFF_SWEEP) -> dict[str, Any]:
    """The cutoff sweep of reset+adaptive (beta 1): name -> an unregistered
    :class:`~oneact_gym.execution.registry.ModeSpec` variant of ``adaptive+reset``. The entry
    for the published cutoff 0.5 is the paper's ``reset_and_adaptive_k_beta_1`` column itself
    and is not repeated."""
    from oneact_gym.execution.registry import get_mode

    base = get_mode("adaptive+reset")
    out = {}
    for c in cutoffs:
        if float(c) != 0.5:
            name = f"reset_and_adaptive_k_beta_1_cutoff_{c:g}"
            out[name] = base.variant(name, beta=1.0, cutoff=float(c))
    return out


def all_variants(cutoffs: Sequence[float] = CUTOFF_SWEEP) -> dict[str, tuple[str, dict[str, Any]]]:
    """``bench``'s default variants, name -> ``(mode, params)``: the registry's ``bench`` group
    (the paper's Table 1 columns, then ours) and the cutoff sweep (:func:`sweep_variants`)."""
    from oneact_gym.execution.registry import get_mode, registered_modes

    table = {n: get_mode(n).cache_key() for n in registered_modes("bench")}
    table.update({n: s.cache_key() for n, s in sweep_variants(cutoffs).items()})
    return table


BUDGETS: dict[str, BenchConfig] = {
    # CI-sized: a few minutes on 2 CPU cores; exercises every stage, proves nothing.
    "smoke": BenchConfig(
        tasks=("push",),
        demos=(10,),
        seeds=(0,),
        episodes=10,
        steps={"push": 300, "pick_and_place": 300, "stack": 300},
        cutoffs=(0.25, 2.0),
        n_envs=5,
    ),
    # the whole grid with state input on 2 CPU cores (hours; see docs/results.md)
    "cpu": BenchConfig(),
    # the paper's configuration: two 96 px cameras + EE state, the paper-sized ACT (GPU)
    "paper": BenchConfig(
        obs="pixels",
        preset="paper",
        n_envs=10,
    ),
}
"""Named grids of ``oneact-gym bench --budget``; command-line options override their fields."""


# ---------------------------------------------------------------------- running
#: variant label of imitation's BC baseline in the reports
BC_VARIANT = "bc_mlp"
_BC_MODE = "imitation BC (MLP, one step)"

#: (task, demos, variant) -> training seed -> EvalResult
_Grid = dict[tuple[str, int, str], dict[int, Any]]


@writes_output("out")  # one writer per bench folder
def run_benchmark(
    config: BenchConfig, out: str | Any, progress_bar: bool = True, verbose: bool | None = None
) -> dict[str, Any]:
    """Run (or resume) the grid and write ``results.csv``, ``results_per_seed.csv``,
    ``results.md``, ``results.json`` and ``success_vs_demos.png`` under ``out``.

    ``progress_bar`` shows tqdm bars; ``verbose`` prints one line per model and cell (default:
    the same as ``progress_bar``, so library callers that turn the bars off get a silent run).
    Every task's dataset folder is checked before any work (see
    :func:`oneact_gym.experiments.stages.check_dataset`).

    Returns ``{"cells": [CellResult, ...], "wall_time_s", "files"}``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    for task in config.tasks:
        check_dataset(task, out / "data" / task, obs=config.obs, image_size=config.image_size)
    out.mkdir(parents=True, exist_ok=True)
    variants = config.variant_table()
    say = _say if (progress_bar if verbose is None else verbose) else _quiet
    grid: _Grid = {}
    for task in config.tasks:
        grid.update(_run_task(config, out, task, variants, say, progress_bar))
    modes = {v: m for v, (m, _) in variants.items()}
    modes[BC_VARIANT] = _BC_MODE
    paper = load_paper_table()
    cells = [
        aggregate(t, d, v, modes[v], rs, paper_value(paper, v, t, d))
        for (t, d, v), rs in grid.items()
    ]
    wall = time.perf_counter() - t0
    files = write_reports(cells, config, out, wall)
    return {"cells": cells, "wall_time_s": wall, "files": files}


def _say(msg: str) -> None:
    print(msg, flush=True)  # flushed: the log of a long bench is read while it runs


def _quiet(msg: str) -> None:
    del msg


def task_dataset(
    config: BenchConfig, out: Path, task: str, progress_bar: bool
) -> tuple[Path, dict[str, Any]]:
    """The grid's dataset of ``task`` (``OUT/data/<task>``, the most demos any cell uses), made
    or resumed: ``(folder, ensure_dataset's info)``. Every backend's bench builds it here."""
    data_dir = out / "data" / task
    info = ensure_dataset(
        task,
        data_dir,
        max(config.demos),
        obs=config.obs,
        image_size=config.image_size,
        workers=config.workers,
        progress_bar=progress_bar,
    )
    return data_dir, info


def _run_task(
    config: BenchConfig,
    out: Path,
    task: str,
    variants: Mapping[str, tuple[str, dict[str, Any]]],
    say: Callable[[str], None],
    progress_bar: bool,
) -> _Grid:
    """Every (demos, seed) model of one task and its cells, on one set of evaluation envs."""
    data_dir, info = task_dataset(config, out, task, progress_bar)
    say(f"[bench] {task}: {plural(info['n_episodes'], 'augmented demo')} in {data_dir}")
    grid: _Grid = {}
    with EvalEnvs(task, min(config.n_envs, config.episodes), config.env_kwargs()) as envs:
        for n_demos in config.demos:
            for seed in config.seeds:
                results = _run_model(
                    config, out, task, n_demos, seed, variants, envs, say, progress_bar
                )
                for variant, res in results.items():
                    grid.setdefault((task, n_demos, variant), {})[seed] = res
    return grid


def _run_model(
    config: BenchConfig,
    out: Path,
    task: str,
    n_demos: int,
    seed: int,
    variants: Mapping[str, tuple[str, dict[str, Any]]],
    envs: EvalEnvs,
    say: Callable[[str], None],
    progress_bar: bool,
) -> dict[str, Any]:
    """Train (or load) the model of one (task, demos, seed) and evaluate every variant of it
    (plus the BC baseline when asked); returns variant -> EvalResult."""
    from oneact_gym.policies import ChunkDataset

    data_dir = out / "data" / task
    tag = f"d{n_demos}_s{seed}"
    model_dir = out / "models" / task / tag
    cameras = () if config.obs == "state" else None
    ds = ChunkDataset.from_folder(data_dir, cameras=cameras, n_episodes=n_demos)
    policy, tinfo = ensure_policy(
        ds,
        model_dir,
        int(config.steps.get(task, 3000)),
        preset=config.preset,
        seed=seed,
        device=config.device,
        tensorboard_log=out / "runs",
        tb_log_name=f"{task}_{tag}",
        progress_bar=progress_bar,
        dataset_key=f"{ds.fingerprint()}:{n_demos}",
        act_overrides=config.act_overrides,
    )
    del ds  # the evaluation does not need the episodes in memory
    trained = "cached" if tinfo["skipped"] else f"trained in {tinfo['wall_time_s']:.0f} s"
    say(f"[bench] {task} {tag}: model {trained}")

    def report(variant: str, res: Any, cached: bool) -> None:
        took = " (cached)" if cached else f" ({res.wall_time_s:.0f} s)"
        say(f"[bench] {task} {tag} {variant:>38}: {res.summary()}{took}")

    results = evaluate_variants(
        policy,
        variants,
        envs,
        out / "cells" / task / tag,
        weights=weights_key(model_dir),
        episodes=config.episodes,
        eval_seed=config.eval_seed,
        max_steps=config.max_steps,
        progress_bar=progress_bar,
        on_result=report,
    )
    if "bc" in config.baselines:
        from oneact_gym.experiments.baselines import evaluate_bc_cached

        res = evaluate_bc_cached(
            data_dir,
            n_demos,
            out / "cells" / task / tag / f"{BC_VARIANT}.json",
            task=task,
            seed=seed,
            n_batches=config.bc_batches,
            episodes=config.episodes,
            eval_seed=config.eval_seed,
            n_envs=config.n_envs,
            env_kwargs=config.env_kwargs(),
            max_steps=config.max_steps,
        )
        say(f"[bench] {task} {tag} {BC_VARIANT:>38}: {res.summary()}")
        results = {**results, BC_VARIANT: res}
    return results


# ---------------------------------------------------------------------- reports
def _csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def _fmt_cell(c: CellResult, paper: bool = True) -> str:
    ours = f"{100 * c.success_rate:.1f}"
    if len(c.per_seed) > 1:
        ours += f"±{100 * c.std_over_seeds:.1f}"
    ours += f" [{100 * c.ci95[0]:.0f}-{100 * c.ci95[1]:.0f}]"
    return ours + (f" / {c.paper:.1f}" if paper and c.paper is not None else "")


def markdown_report(cells: Sequence[CellResult], config: BenchConfig, wall_time_s: float) -> str:
    """The Markdown tables: one per task, rows = variants, columns = demo counts."""
    lines = [
        "# oneact-gym bench",
        "",
        f"Input `{config.obs}`, ACT preset `{config.preset}`, training steps {config.steps}, "
        f"training seeds {list(config.seeds)}, {config.episodes} evaluation episodes per cell and "
        f"seed (scene seeds {config.eval_seed}..), wall time {wall_time_s:.0f} s.",
        "",
        "Cell: our success rate [%] (mean over seeds ± one std over seeds where > 1 seed) "
        "[95 % Wilson interval of the pooled episodes] / the paper's Table 1 number (pixel input).",
        "",
    ]
    by = {(c.task, c.n_demos, c.variant): c for c in cells}
    variants = list(dict.fromkeys(c.variant for c in cells))
    demos = sorted({c.n_demos for c in cells})
    for task in dict.fromkeys(c.task for c in cells):
        lines += [f"## {task}", "", "| variant | " + " | ".join(f"{d} demos" for d in demos) + " |"]
        lines.append("|---" * (len(demos) + 1) + "|")
        for v in variants:
            row = [_fmt_cell(by[(task, d, v)]) if (task, d, v) in by else "" for d in demos]
            lines.append(f"| {v} | " + " | ".join(row) + " |")
        resets = [
            f"{v} {by[(task, d, v)].mean_resets:.2f}"
            for v in variants
            for d in demos[-1:]
            if (task, d, v) in by
            and not math.isnan(by[(task, d, v)].mean_resets)
            and by[(task, d, v)].mean_resets > 0
        ]
        if resets:
            lines += ["", f"Resets per episode at {demos[-1]} demos: " + ", ".join(resets) + "."]
        lines.append("")
    verdicts = []
    for task in dict.fromkeys(c.task for c in cells):
        for d in demos:
            a = by.get((task, d, "reset_and_adaptive_k_beta_1"))
            b = by.get((task, d, "baseline_fixed_k"))
            if a and b:
                n, only_a, only_b, p = compare_paired(a, b)
                paired = (
                    f"; paired on the same {n} (model, scene) pairs: only reset+adaptive "
                    f"succeeded {only_a}, only fixed k {only_b}, exact McNemar p = {p:.3g}"
                    if n
                    else ""
                )
                verdicts.append(
                    f"- {task}, {d} demos: reset+adaptive (beta 1) "
                    f"{_fmt_cell(a, paper=False)} vs fixed k {_fmt_cell(b, paper=False)}"
                    f" -> beats fixed k: **{compare(a, b)}** (intervals){paired}"
                )
    if verdicts:
        lines += ["## Does reset+adaptive (beta 1) beat fixed k?", "", *verdicts, ""]
    lines += _paired_table(by, demos)
    cols = {f"{c.task} {c.n_demos}": None for c in cells}
    lines += ["## Smoothness", "", "Cell: RMS jerk [m/s^3] / mean jump at chunk switches [mm] of "
              "the executed targets, over the pooled episodes (docs/ensembling.md).", "",
              *smoothness_lines({(c.variant, f"{c.task} {c.n_demos}"): c for c in cells},
                                variants, list(cols)), ""]  # fmt: skip
    return "\n".join(lines)


def _paired_table(by: Mapping[tuple[str, int, str], CellResult], demos: Sequence[int]) -> list[str]:
    """The :data:`PAIRED_QUESTIONS` as one Markdown table (only cells present in ``by``)."""
    rows = []
    for va, vb, question in PAIRED_QUESTIONS:
        for task in dict.fromkeys(t for t, _, _ in by):
            for d in demos:
                a, b = by.get((task, d, va)), by.get((task, d, vb))
                if not (a and b):
                    continue
                n, only_a, only_b, p = compare_paired(a, b)
                if n:
                    rows.append(
                        f"| {question} | {task} | {d} | {100 * a.success_rate:.1f} | "
                        f"{100 * b.success_rate:.1f} | {n} | {only_a} | {only_b} | {p:.3g} |"
                    )
    if not rows:
        return []
    return [
        "## Paired comparisons",
        "",
        "Same models, same scenes: `only A` / `only B` count the (model, scene) pairs that only "
        "A / only B solved; p is the two-sided exact McNemar test.",
        "",
        "| question (A vs B) | task | demos | A [%] | B [%] | pairs | only A | only B | p |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def plot_success_vs_demos(cells: Sequence[CellResult], path: str | Path) -> None:
    """Success vs demos per task (one std over seeds shaded); the paper's curves dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = load_paper_table()
    tasks = list(dict.fromkeys(c.task for c in cells))
    shown = [
        ("reset_and_adaptive_k_beta_1", "reset+adaptive k, beta 1", "C0"),
        ("baseline_fixed_k", "fixed k (ACT)", "C1"),
        ("plain_chunking", "plain chunking", "C2"),
        ("bc_mlp", "imitation BC (MLP)", "C3"),
    ]
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for variant, label, color in shown:
            sel = sorted(
                (c for c in cells if c.task == task and c.variant == variant),
                key=lambda c: c.n_demos,
            )
            if sel:
                x = np.array([c.n_demos for c in sel])
                y = np.array([100 * c.success_rate for c in sel])
                s = np.array([100 * c.std_over_seeds for c in sel])
                ax.plot(x, y, "o-", color=color, label=f"ours: {label}")
                ax.fill_between(x, y - s, y + s, color=color, alpha=0.2)
            py = [paper_value(table, variant, task, d) for d in table["demos"]]
            if all(v is not None for v in py):
                ax.plot(table["demos"], py, "--", color=color, alpha=0.8, label=f"paper: {label}")
        ax.set_xscale("log")
        ax.set_xticks(table["demos"])
        ax.set_xticklabels([str(d) for d in table["demos"]])
        ax.minorticks_off()  # log-axis minor labels ("3 x 10^1") clutter the demo counts
        ax.set_ylim(-2, 102)
        ax.set_xlabel("augmented demos")
        ax.set_title(task)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate [%]")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_reports(
    cells: Sequence[CellResult], config: BenchConfig, out: Path, wall_time_s: float
) -> dict[str, str]:
    """Write the CSV / Markdown / JSON / PNG outputs; returns name -> path."""
    rows = [c.to_row() for c in cells]
    seed_rows = [
        {
            "task": c.task,
            "n_demos": c.n_demos,
            "variant": c.variant,
            "seed": s,
            "success_rate": f"{r:.4f}",
            "episodes": c.n_episodes // len(c.per_seed),
        }
        for c in cells
        for s, r in c.per_seed.items()
    ]
    files = {
        "csv": atomic_write_text(out / "results.csv", _csv(rows)),
        "per_seed_csv": atomic_write_text(out / "results_per_seed.csv", _csv(seed_rows)),
        "md": atomic_write_text(out / "results.md", markdown_report(cells, config, wall_time_s)),
    }
    cfg = {k: v for k, v in vars(replace(config)).items()}
    payload = {
        "config": json.loads(json.dumps(cfg, default=list)),
        "wall_time_s": wall_time_s,
        "cells": [
            {**c.to_row(), "per_seed": {str(k): v for k, v in c.per_seed.items()}} for c in cells
        ],
    }
    files["json"] = atomic_write_text(out / "results.json", json.dumps(payload, indent=2) + "\n")
    png = out / "success_vs_demos.png"
    plot_success_vs_demos(cells, png)
    files["png"] = png
    return {k: str(v) for k, v in files.items()}
