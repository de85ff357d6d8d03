"""The cells of the benchmark: one (task, demos, variant) result pooled over training seeds,
the paper's Table 1 number beside it, and the two ways two cells are compared (overlapping
Wilson intervals; the exact McNemar test on the (model, scene) pairs they share).

:mod:`oneact_gym.experiments.bench.grid` runs the grid that fills these cells and writes the
reports.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from oneact_gym.evaluation.smoothness import (
    SMOOTHNESS_METRICS,
    mean_smoothness,
    smoothness_csv,
    smoothness_markdown,
)

__all__ = [
    "CellResult",
    "aggregate",
    "compare",
    "compare_paired",
    "load_paper_table",
    "paper_value",
]


# ---------------------------------------------------------------------- the paper's numbers
def load_paper_table() -> dict[str, Any]:
    """The paper's Table 1 (percent), from the package data file ``reference/paper_table1.json``
    (its ``"source"`` field cites the paper)."""
    text = resources.files("oneact_gym").joinpath("reference/paper_table1.json").read_text()
    return json.loads(text)


def paper_value(table: Mapping[str, Any], variant: str, task: str, n_demos: int) -> float | None:
    """The paper's success rate [%] for a cell, or ``None`` where the paper has no such cell."""
    from oneact_gym.execution.presets import TABLE1_KEYS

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
        smoothness: metric -> mean over the pooled episodes of its finite per-episode values
            (``jerk_rms`` [m/s^3], ``atv`` [m/step], ``max_step_m`` [m], ``switch_jump_m`` [m];
            :mod:`~oneact_gym.evaluation.smoothness`; NaN for results of earlier releases).
        outcomes: ``(training seed, scene seed) -> success`` of every pooled episode, so two
            cells of the same models and scenes can be compared pair by pair
            (:func:`compare_paired`).
        episode_jerk: ``(training seed, scene seed) -> jerk_rms`` [m/s^3] of every pooled
            episode with a finite value, for the paired jerk test (:func:`compare_jerk`).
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
    smoothness: dict[str, float] = field(default_factory=dict)
    episode_jerk: dict[tuple[int, int], float] = field(default_factory=dict, repr=False)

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
            **smoothness_csv(self.smoothness),
        }


def aggregate(
    task: str,
    n_demos: int,
    variant: str,
    mode: str,
    per_seed: Mapping[int, Any],
    paper: float | None,
) -> CellResult:
    """Pool the per-seed :class:`~oneact_gym.evaluation.rollouts.EvalResult` of one cell."""
    from oneact_gym.evaluation import wilson_interval

    rates = np.array([r.success_rate for r in per_seed.values()])
    n_ok = sum(r.n_successes for r in per_seed.values())
    n = sum(r.n_episodes for r in per_seed.values())
    resets = [x for r in per_seed.values() for x in r.resets_per_episode]
    ks = [r.mean_k for r in per_seed.values() if not math.isnan(r.mean_k)]
    pooled = {name: [v for r in per_seed.values() for v in r.episode_smoothness.get(name, ())]
              for name in SMOOTHNESS_METRICS}  # fmt: skip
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
        smoothness=mean_smoothness(pooled),
        outcomes={
            (int(s), int(scene)): bool(ok)
            for s, r in per_seed.items()
            for scene, ok in zip(r.seeds, r.successes, strict=True)
        },
        episode_jerk={
            (int(s), int(scene)): float(j)
            for s, r in per_seed.items()
            for scene, j in zip(r.seeds, r.episode_smoothness.get("jerk_rms", ()), strict=False)
            if math.isfinite(j)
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


def compare_jerk(a: CellResult, b: CellResult) -> tuple[int, int, int, float, float]:
    """Paired sign test on RMS jerk: the (training seed, scene) pairs both cells have a
    ``jerk_rms`` for. Returns ``(n_pairs, a_smoother, b_smoother, median a - b [m/s^3], p)``:
    pairs where ``a``'s jerk is lower / higher than ``b``'s (ties, e.g. two rules that executed
    the same targets, carry no information), the median paired difference (NaN without
    pairs) and the exact two-sided sign-test p-value (the binomial of McNemar's test)."""
    from oneact_gym.evaluation import mcnemar_exact

    shared = sorted(a.episode_jerk.keys() & b.episode_jerk.keys())
    diff = np.array([a.episode_jerk[k] - b.episode_jerk[k] for k in shared])
    lower, higher = int((diff < 0).sum()), int((diff > 0).sum())
    median = float(np.median(diff)) if len(diff) else math.nan
    return len(shared), lower, higher, median, mcnemar_exact(lower, higher)


def compare(a: CellResult, b: CellResult) -> str:
    """``"yes"`` if ``a`` beats ``b`` (``a``'s interval above ``b``'s), ``"no"`` if below,
    ``"within noise"`` if the pooled 95 % intervals overlap."""
    if a.ci95[0] > b.ci95[1]:
        return "yes"
    if a.ci95[1] < b.ci95[0]:
        return "no"
    return "within noise"


def smoothness_lines(
    cells: Mapping[tuple[str, str], CellResult], rows: Sequence[str], columns: Sequence[str]
) -> list[str]:
    """A Markdown table of smoothness: ``cells[(row, column)]``, each cell ``jerk_rms [m/s^3] /
    switch jump [mm]`` (``-`` where undefined, empty where the cell is missing)."""
    lines = ["| | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for r in rows:
        out = []
        for c in columns:
            cell = cells.get((r, c))
            if cell is None:
                out.append("")
                continue
            jerk, _, _, jump = smoothness_markdown(cell.smoothness)
            out.append(f"{jerk} / {jump}")
        lines.append(f"| {r} | " + " | ".join(out) + " |")
    return lines
