"""The benchmark: the paper's Table 1 grid, measured here and printed beside the paper's numbers.

Grid: tasks x augmented-demo counts x training seeds x ensembling variants. One ACT model per
(task, demos, seed) serves every variant, and every cell is evaluated on the same seeded scenes.
Variants are the paper's Table 1 columns (:data:`oneact_gym.wrappers.temporal_ensemble.
PAPER_VARIANTS`), ours (plain chunking, newest-weighted reset+adaptive), and a cutoff sweep of
reset+adaptive (beta 1): the published cutoff 0.5 was tuned on pixel inputs.

Everything is cached per cell (``OUT/cells/<task>/d<N>_s<seed>/<variant>.json``) and per model
(``OUT/models/<task>/d<N>_s<seed>``), so an interrupted bench resumes, and a bigger grid reuses
the cells of a smaller one. One dataset per task (``OUT/data/<task>``, the largest demo count);
a model for N demos trains on its first N episodes.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BUDGETS",
    "PAIRED_QUESTIONS",
    "BenchConfig",
    "CellResult",
    "all_variants",
    "compare_paired",
    "load_paper_table",
    "paper_value",
    "run_benchmark",
]

TASKS: tuple[str, ...] = ("push", "pick_and_place", "stack")
DEMOS: tuple[int, ...] = (25, 50, 100, 200, 400)
CUTOFF_SWEEP: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)

#: The questions the report answers pair by pair (variant A, variant B, what "A beats B" asks).
PAIRED_QUESTIONS: tuple[tuple[str, str, str], ...] = (
    ("reset_and_adaptive_k_beta_1", "baseline_fixed_k", "the paper's method vs ACT's ensembling"),
    ("plain_chunking", "reset_and_adaptive_k_beta_1", "no ensembling vs the paper's method"),
    ("reset_and_adaptive_k_beta_1", "only_adaptive_k_beta_1", "do resets add to adaptive k?"),
    ("only_reset", "baseline_fixed_k", "do resets add to fixed k?"),
)
EVAL_SEED = 200_000
"""First evaluation scene seed of the bench (no augmentation attempt uses seeds this large)."""


@dataclass
class BenchConfig:
    """One benchmark grid (sizes in demos / episodes / gradient steps).

    Attributes:
        tasks: tasks to run.
        demos: augmented-demo counts.
        seeds: training seeds (one model per seed).
        episodes: evaluation episodes per cell.
        steps: training steps per task.
        obs: ``"state"`` or ``"pixels"``.
        preset: ACT preset.
        variants: variant names (``None``: :func:`all_variants` with ``cutoffs``).
        cutoffs: reset+adaptive (beta 1) cutoffs swept.
        baselines: ``("bc",)`` adds imitation's BC (needs the ``[imitation]`` extra).
        bc_batches: BC gradient steps.
        n_envs: evaluation envs in lockstep.
        eval_seed: first evaluation scene seed.
        max_steps: cap on evaluation episode length (``None``: the env's time limit).
        image_size: camera side [px] for pixels.
        device: torch device.
        workers: augmentation processes.
    """

    tasks: tuple[str, ...] = TASKS
    demos: tuple[int, ...] = DEMOS
    seeds: tuple[int, ...] = (0, 1)
    episodes: int = 50
    steps: dict[str, int] = field(
        default_factory=lambda: {"push": 3000, "pick_and_place": 3000, "stack": 6000}
    )
    obs: str = "state"
    preset: str = "cpu"
    variants: tuple[str, ...] | None = None
    cutoffs: tuple[float, ...] = CUTOFF_SWEEP
    baselines: tuple[str, ...] = ()
    bc_batches: int = 3000
    n_envs: int = 5
    eval_seed: int = EVAL_SEED
    max_steps: int | None = None
    image_size: int = 96
    device: str = "auto"
    workers: int = 1

    def __post_init__(self) -> None:
        bad = [t for t in self.tasks if t not in TASKS]
        if bad or not self.tasks:
            raise ValueError(f"tasks must be among {list(TASKS)}, got {list(self.tasks)}")
        if not self.demos or min(self.demos) < 1:
            raise ValueError(f"demos must be >= 1, got {list(self.demos)}")
        if not self.seeds:
            raise ValueError("seeds must not be empty")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.obs not in ("state", "pixels"):
            raise ValueError(f"obs must be 'state' or 'pixels', got {self.obs!r}")
        known = all_variants(self.cutoffs)
        if self.variants is not None:
            unknown = [v for v in self.variants if v not in known]
            if unknown:
                raise ValueError(f"unknown variants {unknown}; known: {list(known)}")
        bad_b = [b for b in self.baselines if b != "bc"]
        if bad_b:
            raise ValueError(f"baselines must be among ['bc'], got {bad_b}")
        self.tasks = tuple(self.tasks)
        self.demos = tuple(sorted(int(d) for d in self.demos))
        self.seeds = tuple(int(s) for s in self.seeds)

    def variant_table(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """The variants this grid evaluates: name -> (mode, params)."""
        table = all_variants(self.cutoffs)
        names = self.variants if self.variants is not None else tuple(table)
        return {n: table[n] for n in names}

    def env_kwargs(self) -> dict[str, Any]:
        """Evaluation env keyword arguments (published evaluation gain K_pos 20)."""
        from oneact_gym.envs.controller import EVAL_K_POS

        kw: dict[str, Any] = {"obs_mode": self.obs, "k_pos": EVAL_K_POS}
        if self.obs != "state":
            kw["image_size"] = self.image_size
        return kw


def all_variants(cutoffs: Sequence[float] = CUTOFF_SWEEP) -> dict[str, tuple[str, dict[str, Any]]]:
    """Every variant name -> ``(mode, params)``: the paper's columns, ours, the cutoff sweep.

    The sweep entry for the published cutoff 0.5 is the paper's ``reset_and_adaptive_k_beta_1``
    column itself and is not repeated.
    """
    from oneact_gym.wrappers.temporal_ensemble import ENSEMBLE_VARIANTS

    table = dict(ENSEMBLE_VARIANTS)
    for c in cutoffs:
        if float(c) == 0.5:
            continue
        table[f"reset_and_adaptive_k_beta_1_cutoff_{c:g}"] = (
            "adaptive+reset",
            {"beta": 1.0, "cutoff": float(c)},
        )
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
        steps={"push": 20000, "pick_and_place": 20000, "stack": 20000},
        n_envs=10,
    ),
}
"""Named grids of ``oneact-gym bench --budget``; command-line options override their fields."""


# ---------------------------------------------------------------------- the paper's numbers
def load_paper_table() -> dict[str, Any]:
    """The paper's Table 1 (percent), from the package data file ``reference/paper_table1.json``
    (its ``"source"`` field cites the paper)."""
    text = resources.files("oneact_gym").joinpath("reference/paper_table1.json").read_text()
    return json.loads(text)


def paper_value(table: Mapping[str, Any], variant: str, task: str, n_demos: int) -> float | None:
    """The paper's success rate [%] for a cell, or ``None`` where the paper has no such cell."""
    from oneact_gym.wrappers.temporal_ensemble import TABLE1_KEYS

    keys = TABLE1_KEYS.get(variant)
    if keys is None or n_demos not in table["demos"]:
        return None
    node: Any = table["modes"]
    for k in keys:
        node = node.get(k) if isinstance(node, Mapping) else None
        if node is None:
            return None
    values = node.get(task) if isinstance(node, Mapping) else None
    if values is None:
        return None
    return float(values[table["demos"].index(n_demos)])


# ---------------------------------------------------------------------- aggregation
@dataclass
class CellResult:
    """One (task, demos, variant) cell aggregated over training seeds.

    Attributes:
        success_rate: mean over seeds of each seed's success rate, in ``[0, 1]``.
        std_over_seeds: population std of the per-seed rates (0 with one seed).
        ci95: 95 % Wilson interval of all episodes pooled over seeds.
        n_episodes: episodes pooled over seeds.
        per_seed: seed -> success rate.
        mean_resets: ensembling resets per episode (NaN without diagnostics).
        mean_k: mean position k (NaN where undefined).
        paper: the paper's number [%] or ``None``.
        outcomes: ``(training seed, scene seed) -> success`` of every pooled episode, so two
            cells of the same models and scenes can be compared pair by pair
            (:func:`compare_paired`).
    """

    task: str
    n_demos: int
    variant: str
    mode: str
    success_rate: float
    std_over_seeds: float
    ci95: tuple[float, float]
    n_episodes: int
    per_seed: dict[int, float]
    mean_resets: float
    mean_k: float
    paper: float | None
    outcomes: dict[tuple[int, int], bool] = field(default_factory=dict, repr=False)

    def to_row(self) -> dict[str, Any]:
        """A flat CSV row (rates in [0, 1], the paper's number in percent)."""
        return {
            "task": self.task,
            "n_demos": self.n_demos,
            "variant": self.variant,
            "mode": self.mode,
            "n_seeds": len(self.per_seed),
            "n_episodes": self.n_episodes,
            "success_rate": f"{self.success_rate:.4f}",
            "ci95_lo": f"{self.ci95[0]:.4f}",
            "ci95_hi": f"{self.ci95[1]:.4f}",
            "std_over_seeds": f"{self.std_over_seeds:.4f}",
            "paper_percent": "" if self.paper is None else f"{self.paper:.1f}",
            "diff_points": ""
            if self.paper is None
            else f"{100 * self.success_rate - self.paper:+.1f}",
            "mean_resets": "" if math.isnan(self.mean_resets) else f"{self.mean_resets:.3f}",
            "mean_k_position": "" if math.isnan(self.mean_k) else f"{self.mean_k:.4g}",
        }


def aggregate(
    task: str,
    n_demos: int,
    variant: str,
    mode: str,
    per_seed: Mapping[int, Any],
    paper: float | None,
) -> CellResult:
    """Pool the per-seed :class:`~oneact_gym.evaluation.EvalResult` of one cell."""
    from oneact_gym.evaluation import wilson_interval

    rates = np.array([r.success_rate for r in per_seed.values()])
    n_ok = sum(r.n_successes for r in per_seed.values())
    n = sum(r.n_episodes for r in per_seed.values())
    resets = [x for r in per_seed.values() for x in r.resets_per_episode]
    ks = [r.mean_k for r in per_seed.values() if not math.isnan(r.mean_k)]
    return CellResult(
        task=task,
        n_demos=n_demos,
        variant=variant,
        mode=mode,
        success_rate=float(rates.mean()),
        std_over_seeds=float(rates.std()),
        ci95=wilson_interval(n_ok, n),
        n_episodes=n,
        per_seed={int(s): float(r.success_rate) for s, r in per_seed.items()},
        mean_resets=float(np.mean(resets)) if resets else math.nan,
        mean_k=float(np.mean(ks)) if ks else math.nan,
        paper=paper,
        outcomes={
            (int(s), int(scene)): bool(ok)
            for s, r in per_seed.items()
            for scene, ok in zip(r.seeds, r.successes, strict=True)
        },
    )


def compare_paired(a: CellResult, b: CellResult) -> tuple[int, int, int, float]:
    """Compare two cells episode by episode on the (training seed, scene) pairs they share.

    Same model and same scene isolate the ensembling variant, so this is a stronger test than
    overlapping intervals. Returns ``(n_pairs, only_a, only_b, p)``: shared pairs, pairs only
    ``a`` / only ``b`` solved, and the exact McNemar p-value (1.0 without shared pairs).
    """
    from oneact_gym.evaluation import mcnemar_exact

    shared = a.outcomes.keys() & b.outcomes.keys()
    only_a = sum(a.outcomes[k] and not b.outcomes[k] for k in shared)
    only_b = sum(b.outcomes[k] and not a.outcomes[k] for k in shared)
    return len(shared), only_a, only_b, mcnemar_exact(only_a, only_b)


def compare(a: CellResult, b: CellResult) -> str:
    """``"yes"`` if ``a`` beats ``b`` (``a``'s interval above ``b``'s), ``"no"`` if below,
    ``"within noise"`` if the pooled 95 % intervals overlap."""
    if a.ci95[0] > b.ci95[1]:
        return "yes"
    if a.ci95[1] < b.ci95[0]:
        return "no"
    return "within noise"


# ---------------------------------------------------------------------- running
def run_benchmark(
    config: BenchConfig, out: str | Any, progress_bar: bool = True, verbose: bool | None = None
) -> dict[str, Any]:
    """Run (or resume) the grid and write ``results.csv``, ``results_per_seed.csv``,
    ``results.md``, ``results.json`` and ``success_vs_demos.png`` under ``out``.

    ``progress_bar`` shows tqdm bars; ``verbose`` prints one line per model and cell (default:
    the same as ``progress_bar``, so library callers that turn the bars off get a silent run).

    Returns ``{"cells": [CellResult, ...], "wall_time_s", "files"}``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    variants = config.variant_table()
    paper = load_paper_table()
    per_seed: dict[tuple[str, int, str], dict[int, Any]] = {}
    modes: dict[str, str] = {v: m for v, (m, _) in variants.items()}
    say = _say if (progress_bar if verbose is None else verbose) else _quiet
    cameras = () if config.obs == "state" else None
    env_pool = _EnvPool(min(config.n_envs, config.episodes), config.env_kwargs())
    try:
        _run_grid(config, out, variants, per_seed, modes, env_pool, cameras, say, progress_bar)
    finally:
        env_pool.close()
    cells = [
        aggregate(t, d, v, modes[v], rs, paper_value(paper, v, t, d))
        for (t, d, v), rs in per_seed.items()
    ]
    wall = time.perf_counter() - t0
    files = write_reports(cells, config, out, wall)
    return {"cells": cells, "wall_time_s": wall, "files": files}


def _say(msg: str) -> None:
    print(msg, flush=True)  # flushed: the log of a long bench is read while it runs


def _quiet(msg: str) -> None:
    del msg


class _EnvPool:
    """The evaluation envs of the current task, built once and shared by every cell (building a
    PyBullet env costs ~0.5 s, more than a short evaluation)."""

    def __init__(self, n_envs: int, env_kwargs: Mapping[str, Any]) -> None:
        self.n_envs = n_envs
        self.env_kwargs = dict(env_kwargs)
        self.task: str | None = None
        self.envs: list[Any] = []

    def get(self, task: str) -> list[Any]:
        import gymnasium as gym

        from oneact_gym.envs import ENV_IDS

        if task != self.task:
            self.close()
            kw = {"terminate_on_success": True, **self.env_kwargs}
            self.envs = [gym.make(ENV_IDS[task], **kw) for _ in range(self.n_envs)]
            self.task = task
        return self.envs

    def close(self) -> None:
        for e in self.envs:
            e.close()
        self.envs, self.task = [], None


def _run_grid(
    config: BenchConfig,
    out: Path,
    variants: Mapping[str, tuple[str, dict[str, Any]]],
    per_seed: dict[tuple[str, int, str], dict[int, Any]],
    modes: dict[str, str],
    env_pool: _EnvPool,
    cameras: Any,
    say: Any,
    progress_bar: bool,
) -> None:
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.pipeline import (
        ensure_dataset,
        ensure_policy,
        evaluate_cached,
        load_dataset_subset,
        weights_key,
    )
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    for task in config.tasks:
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
        say(f"[bench] {task}: {info['n_episodes']} augmented demos in {data_dir}")
        steps = int(config.steps.get(task, 3000))
        for n_demos in config.demos:
            for seed in config.seeds:
                tag = f"d{n_demos}_s{seed}"
                model_dir = out / "models" / task / tag
                ds = load_dataset_subset(data_dir, n_demos, cameras=cameras)
                policy, tinfo = ensure_policy(
                    ds,
                    model_dir,
                    steps,
                    preset=config.preset,
                    seed=seed,
                    device=config.device,
                    tensorboard_log=out / "runs",
                    tb_log_name=f"{task}_{tag}",
                    progress_bar=progress_bar,
                    dataset_key=f"{ds.fingerprint()}:{n_demos}",
                )
                say(
                    f"[bench] {task} {tag}: model "
                    + ("cached" if tinfo["skipped"] else f"trained in {tinfo['wall_time_s']:.0f} s")
                )
                wkey = weights_key(model_dir)
                for variant, (mode, params) in variants.items():
                    key = {
                        "weights": wkey,
                        "mode": mode,
                        "params": params,
                        "episodes": config.episodes,
                        "eval_seed": config.eval_seed,
                        "env": config.env_kwargs(),
                        "max_steps": config.max_steps,
                    }

                    def evaluate(
                        p: Any, mode: str = mode, params: dict = params, task: str = task
                    ) -> Any:
                        return evaluate_success(
                            TemporalEnsembleWrapper(p, mode=mode, **params),
                            env_pool.get(task),
                            config.episodes,
                            seed=config.eval_seed,
                            max_steps=config.max_steps,
                        )

                    cache = out / "cells" / task / tag / f"{variant}.json"
                    res, cached = evaluate_cached(policy, cache, key, evaluate)
                    per_seed.setdefault((task, n_demos, variant), {})[seed] = res
                    say(
                        f"[bench] {task} {tag} {variant:>38}: {res.summary()}"
                        + (" (cached)" if cached else f" ({res.wall_time_s:.0f} s)")
                    )
                if "bc" in config.baselines:
                    from oneact_gym.baselines import evaluate_bc_cached

                    res = evaluate_bc_cached(
                        data_dir,
                        n_demos,
                        out / "cells" / task / tag / "bc_mlp.json",
                        task=task,
                        seed=seed,
                        n_batches=config.bc_batches,
                        episodes=config.episodes,
                        eval_seed=config.eval_seed,
                        n_envs=config.n_envs,
                        env_kwargs=config.env_kwargs(),
                        max_steps=config.max_steps,
                    )
                    modes["bc_mlp"] = "imitation BC (MLP, one step)"
                    per_seed.setdefault((task, n_demos, "bc_mlp"), {})[seed] = res
                    say(f"[bench] {task} {tag} {'bc_mlp':>38}: {res.summary()}")
                del policy, ds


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
    from oneact_gym.pipeline import atomic_write_text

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
