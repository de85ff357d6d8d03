"""``oneact-gym bench --suite execution``: execution rules x perturbations on the same models.

Grid: tasks x demo counts x training seeds (the Table 1 grid's models, shared with it through
``OUT/models``) x conditions x rules. A condition is ``clean`` or a perturbation of
:mod:`oneact_gym.wrappers.perturbations` at one size; a rule is a name of :data:`RULES`. Every
cell runs the same seeded scenes (``eval_seed ..``) and, for one perturbation seed, the same
perturbation of each scene, so two rules of one condition compare pair by pair (exact McNemar,
as the Table 1 report does). Each cell is cached in
``OUT/execution/<task>/d<N>_s<seed>/<condition>/<rule>.json`` under the one evaluation cache key
(:func:`oneact_gym.experiments.stages.eval_cache_key`, the perturbation added to the env part), so
a killed
suite resumes and a bigger grid reuses a smaller one's cells. Reports:
``execution_results.csv`` / ``.md`` / ``.json`` and ``success_vs_perturbation.png``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from oneact_gym._io import atomic_write_text
from oneact_gym._outputs import writes_output
from oneact_gym.evaluation.smoothness import smoothness_csv
from oneact_gym.experiments.bench.cells import (
    CellResult,
    aggregate,
    compare_jerk,
    compare_paired,
    smoothness_lines,
)
from oneact_gym.experiments.bench.execution_models import ensure_models, ensure_variant_model
from oneact_gym.experiments.bench.grid import BenchConfig
from oneact_gym.experiments.stages import (
    EvalEnvs,
    check_dataset,
    ensure_dataset,
    eval_cache_key,
    evaluate_cached,
    weights_key,
)

__all__ = [
    "PERTURBATION_SIZES",
    "RULES",
    "ExecutionSuite",
    "cell_plan",
    "condition_name",
    "model_keys",
    "policy_variants",
    "rule_table",
    "suite_rules",
    "run_execution_suite",
    "rule_policy",
    "run_model_cells",
    "scoreboard",
]

def suite_rules() -> tuple[str, ...]:
    """The suite's default rules: every registered execution mode with ``in_suite``, in
    registration order (a mode you register joins them)."""
    from oneact_gym.execution.registry import get_mode, registered_modes

    return tuple(n for n in registered_modes() if get_mode(n).in_suite)


RULES: tuple[str, ...] = suite_rules()
"""The built-in rules of the suite (the names of its CSV): none, chunk_m, fixed, adaptive,
adaptive+reset, cogact, async, bid, consensus, rtc; ``docs/ensembling.md`` writes each down.
``consensus`` is this project's own rule (issue #14, :mod:`oneact_gym.execution.consensus`);
``rtc`` runs on a second model trained with the committed prefix as an input (issue #28,
:mod:`oneact_gym.execution.rtc`)."""

PERTURBATION_SIZES: dict[str, tuple[float, ...]] = {
    "displace": (0.04, 0.08),  # metres, once per episode in steps 10..30
    "obs_noise": (0.005, 0.02),  # metres, std on state and scene
    "action_noise": (0.01, 0.03),  # metres, std on the commanded x, y, z
    "latency": (2, 5),  # control steps (80 and 200 ms at 25 Hz)
    "wallclock": (1, 2, 5, 10),  # control ticks one inference takes (40-400 ms at 25 Hz)
}
"""Two sizes per perturbation of the world: a small one and one that hurts; ``wallclock``
(inference that takes d ticks while the arm moves, :mod:`oneact_gym.execution.wallclock`) at
the four delays of issue #28."""

CLOCK_CONDITIONS: frozenset[str] = frozenset({"wallclock"})
"""Conditions that change how a rule runs rather than the env (no wrapper of the env)."""


BID_STEPS: int = 5
"""Actions executed per ``bid`` decision in the suite (``chunk_m``'s m)."""


def rule_table(rules: tuple[str, ...] | None = None) -> dict[str, tuple[str, dict[str, Any]]]:
    """Rule name -> ``(mode, params)``: the registered mode and its full parameters (the keys
    of the suite's cached cells); ``rules`` default :func:`suite_rules`."""
    from oneact_gym.execution.registry import get_mode

    return {r: (r, dict(get_mode(r).params)) for r in (rules or suite_rules())}


def condition_name(perturbation: str, size: float) -> str:
    """``clean`` or ``<perturbation>_<size>`` (the folder of a condition's cells)."""
    return "clean" if perturbation == "clean" else f"{perturbation}_{size:g}"


@dataclass
class ExecutionSuite:
    """One execution-suite grid.

    Attributes:
        bench: the models and evaluation settings (tasks, demos, seeds, episodes, steps, preset,
            obs, n_envs, eval_seed, max_steps, device) -- a :class:`BenchConfig`.
        rules: registered execution modes (``None``: :func:`suite_rules`).
        perturbations: ``clean`` and names of :data:`PERTURBATION_SIZES`.
        sizes: perturbation -> sizes.
        perturbation_seed: seed of every perturbation wrapper (and of ``bid``'s samples).
    """

    bench: BenchConfig
    rules: tuple[str, ...] | None = None
    perturbations: tuple[str, ...] = ("clean", *PERTURBATION_SIZES)
    sizes: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(PERTURBATION_SIZES))
    perturbation_seed: int = 0

    def __post_init__(self) -> None:
        from oneact_gym.execution.registry import check_modes

        self.rules = check_modes(suite_rules() if self.rules is None else tuple(self.rules))
        known = ("clean", *PERTURBATION_SIZES)
        bad = [p for p in self.perturbations if p not in known]
        if bad or not self.perturbations:
            raise ValueError(f"perturbations must be among {list(known)}; got {bad}")
        self.rules = tuple(self.rules)
        self.perturbations = tuple(self.perturbations)

    def conditions(self) -> list[tuple[str, float]]:
        """``(perturbation, size)`` of every condition, ``("clean", 0)`` first when asked."""
        out: list[tuple[str, float]] = []
        for p in self.perturbations:
            out += [("clean", 0.0)] if p == "clean" else [(p, s) for s in self.sizes[p]]
        return out


#: (task, demos, perturbation, size, rule) -> training seed -> EvalResult
_Grid = dict[tuple[str, int, str, float, str], dict[int, Any]]


@writes_output("out")  # one writer per bench folder
def run_execution_suite(
    suite: ExecutionSuite, out: str | Path, progress_bar: bool = True, verbose: bool = True
) -> dict[str, Any]:
    """Run (or resume) the suite and write its reports under ``out``.

    Returns ``{"cells": {(task, demos, perturbation, size, rule): CellResult}, "wall_time_s",
    "files"}``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    cfg = suite.bench
    for task in cfg.tasks:
        check_dataset(task, out / "data" / task, obs=cfg.obs, image_size=cfg.image_size)
    out.mkdir(parents=True, exist_ok=True)
    say: Callable[[str], None] = (lambda m: print(m, flush=True)) if verbose else (lambda m: None)
    grid: _Grid = {}
    for task in cfg.tasks:
        grid.update(_run_task(suite, out, task, say, progress_bar))
    table = rule_table(suite.rules)
    cells = {
        key: aggregate(key[0], key[1], key[4], table[key[4]][0], per_seed, None)
        for key, per_seed in grid.items()
    }
    wall = time.perf_counter() - t0
    files = write_reports(cells, suite, out, wall)
    return {"cells": cells, "wall_time_s": wall, "files": files}


def _run_task(
    suite: ExecutionSuite, out: Path, task: str, say: Callable[[str], None], progress_bar: bool
) -> _Grid:
    cfg = suite.bench
    ensure_dataset(task, out / "data" / task, max(cfg.demos), obs=cfg.obs,
                   image_size=cfg.image_size, workers=cfg.workers,
                   progress_bar=progress_bar)  # fmt: skip
    grid: _Grid = {}
    with EvalEnvs(task, min(cfg.n_envs, cfg.episodes), cfg.env_kwargs()) as envs:
        for n_demos in cfg.demos:
            for seed in cfg.seeds:
                cells = run_model_cells(suite, out, task, n_demos, seed, envs, say, progress_bar)
                for (pert, size, rule), res in cells.items():
                    grid.setdefault((task, n_demos, pert, size, rule), {})[seed] = res
    return grid


def policy_variants(suite: ExecutionSuite) -> dict[str, dict[str, Any]]:
    """Tag -> ACTConfig fields of each policy the suite's rules need besides the plain model
    (``rtc``: ``"+rtc_max_prefix_10+rtc_prefix_dropout_0.5" -> {"rtc_max_prefix": 10,
    "rtc_prefix_dropout": 0.5}``); the tag ends the model's
    folder name (``models/<task>/d<N>_s<seed><tag>``). The plain model's tag is ``""``."""
    from oneact_gym.execution.registry import get_mode

    out: dict[str, dict[str, Any]] = {}
    for rule in suite.rules:
        conf = dict(get_mode(rule).policy_config)
        if conf:
            out["+" + "+".join(f"{k}_{v}" for k, v in sorted(conf.items()))] = conf
    return out


def rule_policy(rule: str) -> str:
    """The tag of the policy ``rule`` runs on (:func:`policy_variants`; ``""``: the plain one)."""
    from oneact_gym.execution.registry import get_mode

    conf = dict(get_mode(rule).policy_config)
    return "+" + "+".join(f"{k}_{v}" for k, v in sorted(conf.items())) if conf else ""


def run_model_cells(
    suite: ExecutionSuite,
    out: Path,
    task: str,
    n_demos: int,
    seed: int,
    envs: EvalEnvs,
    say: Callable[[str], None],
    progress_bar: bool,
) -> dict[tuple[str, float, str], Any]:
    """One (task, demos, seed) model of the suite (trained or loaded from ``out/models``), the
    models its rules need besides it (:func:`policy_variants`), and every cell of them:
    ``(perturbation, size, rule) -> EvalResult``. The local suite and each Ray task of
    :mod:`~oneact_gym.experiments.bench.ray_suite` run this."""
    cfg = suite.bench
    model_dir = out / "models" / task / f"d{n_demos}_s{seed}"
    steps = int(cfg.steps.get(task, 3000))
    policy, weak = ensure_models(
        task, out / "data" / task, model_dir, n_demos, steps,
        preset=cfg.preset, seed=seed, obs=cfg.obs, device=cfg.device,
        tensorboard_log=out / "runs", progress_bar=progress_bar, say=say,
        act_overrides=cfg.act_overrides,
    )  # fmt: skip
    policies = {"": policy, "weak": weak}
    for tag, conf in policy_variants(suite).items():
        policies[tag] = ensure_variant_model(
            task, out / "data" / task, model_dir.with_name(model_dir.name + tag), n_demos, steps,
            preset=str(cfg.preset), seed=seed, obs=cfg.obs, device=cfg.device,
            act_overrides={**cfg.act_overrides, **conf}, tensorboard_log=out / "runs",
            progress_bar=progress_bar, say=say,
        )  # fmt: skip
    keys = model_keys(suite, model_dir)
    cell_dir = out / "execution" / task / f"d{n_demos}_s{seed}"
    results = {}
    for pert, size in suite.conditions():
        for rule, res in _run_condition(
            suite, policies, keys, envs, cell_dir, pert, size, say, progress_bar
        ).items():
            results[(pert, size, rule)] = res
    return results


def model_keys(suite: ExecutionSuite, model_dir: Path) -> dict[str, str]:
    """Tag -> :func:`~oneact_gym.experiments.stages.weights_key` of the model at ``model_dir``,
    its early snapshot (``"weak"``) and its :func:`policy_variants`."""
    keys = {"": weights_key(model_dir), "weak": weights_key(model_dir / "early")}
    for tag in policy_variants(suite):
        keys[tag] = weights_key(model_dir.with_name(model_dir.name + tag))
    return keys


def cell_plan(
    suite: ExecutionSuite, keys: Mapping[str, str], pert: str, size: float
) -> list[tuple[str, str, dict[str, Any], str, dict[str, Any]]]:
    """The cells of one condition of a model whose weights have ``keys`` (:func:`model_keys`):
    ``(rule, mode, params, cache file relative to the model's cell folder, cache settings)``;
    a rule with no variant for the condition (``bid`` on the wall clock) is left out."""
    from oneact_gym.execution.registry import get_mode
    from oneact_gym.execution.wallclock import runs_on_wall_clock

    cfg = suite.bench
    env_key = {**cfg.env_kwargs(), "perturbation": pert, "size": size,
               "perturbation_seed": suite.perturbation_seed}  # fmt: skip
    plan = []
    for rule, (mode, params) in rule_table(suite.rules).items():
        if pert in CLOCK_CONDITIONS and not runs_on_wall_clock(rule):
            continue  # bid: two sampled policies per decision, no wall-clock variant
        weak_key = get_mode(rule).needs_weak_policy
        key_params = {**params, "weak_weights": keys["weak"]} if weak_key else params
        settings = eval_cache_key(weights=keys[rule_policy(rule)], mode=mode, params=key_params,
                                  episodes=cfg.episodes, eval_seed=cfg.eval_seed,
                                  env_kwargs=env_key, max_steps=cfg.max_steps)  # fmt: skip
        rel = f"{condition_name(pert, size)}/{rule.replace('+', '_')}.json"
        plan.append((rule, mode, params, rel, settings))
    return plan


def _run_condition(
    suite: ExecutionSuite,
    policies: Mapping[str, Any],
    keys: Mapping[str, str],
    envs: EvalEnvs,
    cell_dir: Path,
    pert: str,
    size: float,
    say: Callable[[str], None],
    progress_bar: bool,
) -> dict[str, Any]:
    """Every rule on one condition: the same scenes, the same perturbation of each."""
    from oneact_gym.evaluation.rollouts import evaluate_success
    from oneact_gym.execution.wallclock import wall_clock_executor
    from oneact_gym.wrappers.perturbations import make_perturbation

    cfg = suite.bench
    cond = condition_name(pert, size)
    results: dict[str, Any] = {}
    for rule, mode, params, rel, settings in cell_plan(suite, keys, pert, size):

        def evaluate(rule: str = rule, mode: str = mode, params: dict = params) -> Any:
            policy, weak = policies[rule_policy(rule)], policies["weak"]
            if pert in CLOCK_CONDITIONS:
                wrapped, executor = list(envs.get()), wall_clock_executor(
                    mode, policy, int(size), **params)  # fmt: skip
            else:
                wrapped = [make_perturbation(e, pert, size, seed=suite.perturbation_seed)
                           for e in envs.get()]  # fmt: skip
                executor = _executor(rule, mode, params, policy, weak, suite.perturbation_seed)
            return evaluate_success(
                executor, wrapped, cfg.episodes, seed=cfg.eval_seed, max_steps=cfg.max_steps,
                progress_bar=progress_bar, desc=f"{cond} {rule}",
            )  # fmt: skip

        res, cached = evaluate_cached(cell_dir / rel, settings, evaluate)
        took = " (cached)" if cached else f" ({res.wall_time_s:.0f} s)"
        say(f"[execution] {cell_dir.parent.name} {cell_dir.name} {cond:>16} {rule:>15}: "
            f"{res.summary()}{took}")  # fmt: skip
        results[rule] = res
    return results


def _executor(
    rule: str, mode: str, params: Mapping[str, Any], policy: Any, weak: Any, seed: int
) -> Any:
    """The SB3-``predict`` object that executes ``policy`` under ``rule`` (the registry's)."""
    from oneact_gym.execution.registry import make_executor

    return make_executor(mode, policy, weak_policy=weak, seed=seed, **params)


# ---------------------------------------------------------------------- reports
_Cells = Mapping[tuple[str, int, str, float, str], CellResult]


def _verdict(only_a: int, only_b: int, p: float) -> str:
    if p >= 0.05:
        return "tie"
    return "ahead" if only_a > only_b else "behind"


def rows(cells: _Cells) -> list[dict[str, Any]]:
    """One CSV row per cell, with the paired comparison against ``none`` of its condition."""
    out = []
    for (task, d, pert, size, rule), c in cells.items():
        base = cells.get((task, d, pert, size, "none"))
        n, only_a, only_b, p = (
            compare_paired(c, base) if base and rule != "none" else (0, 0, 0, 1.0)
        )
        jn, smoother, rougher, jdiff, jp = (
            compare_jerk(c, base) if base and rule != "none" else (0, 0, 0, math.nan, 1.0)
        )
        out.append({
            "task": task, "n_demos": d, "perturbation": pert,
            "size": f"{size:g}", "rule": rule, "n_seeds": len(c.per_seed),
            "n_episodes": c.n_episodes, "success_rate": f"{c.success_rate:.4f}",
            "ci95_lo": f"{c.ci95[0]:.4f}", "ci95_hi": f"{c.ci95[1]:.4f}",
            "std_over_seeds": f"{c.std_over_seeds:.4f}", "pairs_vs_none": n,
            "only_rule": only_a, "only_none": only_b, "p_vs_none": f"{p:.4g}",
            "verdict_vs_none": "" if rule == "none" else _verdict(only_a, only_b, p),
            **smoothness_csv(c.smoothness),
            "jerk_pairs_vs_none": jn, "jerk_diff_vs_none": _fmt(jdiff),
            "jerk_p_vs_none": f"{jp:.4g}", "jerk_vs_none": "" if rule == "none" else
            _jerk_verdict(smoother, rougher, jp),
        })  # fmt: skip
    return out


def _fmt(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.4g}"


def _jerk_verdict(smoother: int, rougher: int, p: float) -> str:
    """``smoother`` / ``rougher`` than ``none`` where the paired sign test says so (p < 0.05)."""
    if p >= 0.05:
        return "same"
    return "smoother" if smoother > rougher else "rougher"


def markdown_report(cells: _Cells, suite: ExecutionSuite, wall_time_s: float) -> str:
    """Per (task, demos): rules x conditions, then which rule wins where."""
    cfg = suite.bench
    lines = [
        "# oneact-gym bench --suite execution",
        "",
        f"Input `{cfg.obs}`, ACT preset `{cfg.preset}`, training steps {cfg.steps}, training "
        f"seeds {list(cfg.seeds)}, {cfg.episodes} scenes per cell and seed (scene seeds "
        f"{cfg.eval_seed}..), perturbation seed {suite.perturbation_seed}, wall time "
        f"{wall_time_s:.0f} s.",
        "",
        "Cell: success [%] [95 % Wilson interval]; `+` / `-`: ahead of / behind plain chunking "
        "(`none`) on the same (model, scene) pairs, exact McNemar p < 0.05.",
        "",
    ]
    by_row = {(r["task"], r["n_demos"], r["perturbation"], r["size"], r["rule"]): r
              for r in rows(cells)}  # fmt: skip
    conds = [(p, s) for p, s in suite.conditions()]
    for task, d in dict.fromkeys((k[0], k[1]) for k in cells):
        names = [condition_name(p, s) for p, s in conds]
        lines += [f"## {task}, {d} demos", "", "| rule | " + " | ".join(names) + " |",
                  "|---" * (len(names) + 1) + "|"]  # fmt: skip
        for rule in suite.rules:
            row = []
            for p, s in conds:
                c = cells.get((task, d, p, s, rule))
                if c is None:
                    row.append("")
                    continue
                mark = {"ahead": " +", "behind": " -"}.get(
                    by_row[(task, d, p, f"{s:g}", rule)]["verdict_vs_none"], ""
                )
                row.append(f"{100 * c.success_rate:.0f} [{100 * c.ci95[0]:.0f}-"
                           f"{100 * c.ci95[1]:.0f}]{mark}")  # fmt: skip
            lines.append(f"| {rule} | " + " | ".join(row) + " |")
        lines += ["", *_winners(cells, by_row, task, d, conds, suite.rules), ""]
        smooth = {(k[4], condition_name(k[2], k[3])): c for k, c in cells.items()
                  if k[:2] == (task, d)}  # fmt: skip
        lines += ["Smoothness: RMS jerk [m/s^3] / mean jump at chunk switches [mm] of the "
                  "executed targets (docs/ensembling.md).", "",
                  *smoothness_lines(smooth, suite.rules, names), ""]  # fmt: skip
    lines += ["## Every rule against `none`", "", *scoreboard(list(by_row.values())), ""]
    return "\n".join(lines)


def scoreboard(table: Sequence[Mapping[str, Any]]) -> list[str]:
    """Per rule, over every (task, demos, condition) cell of ``table`` (rows as :func:`rows`
    writes them, or read back from ``execution_results.csv``): how often it is ahead of / behind
    ``none`` (paired, p < 0.05), and behind in the clean setting; how often its RMS jerk is
    below / above ``none``'s (paired sign test, p < 0.05; :func:`~oneact_gym.experiments.bench.
    cells.compare_jerk`). Markdown lines."""
    counts: dict[str, list[int]] = {}
    for r in table:
        if r["rule"] == "none":
            continue
        c = counts.setdefault(str(r["rule"]), [0, 0, 0, 0, 0, 0])
        c[0] += 1
        c[1] += r["verdict_vs_none"] == "ahead"
        c[2] += r["verdict_vs_none"] == "behind"
        c[3] += r["verdict_vs_none"] == "behind" and r["perturbation"] == "clean"
        c[4] += r.get("jerk_vs_none", "") == "smoother"  # CSVs of earlier releases: no column
        c[5] += r.get("jerk_vs_none", "") == "rougher"
    out = ["| rule | cells | ahead of none | behind none | behind none, clean | smoother (jerk) "
           "| rougher (jerk) |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    out += [f"| {rule} | {' | '.join(str(x) for x in c)} |" for rule, c in counts.items()]
    return out


def _winners(cells: _Cells, by_row: Mapping, task: str, d: int,
             conds: Sequence[tuple[str, float]], rules: Sequence[str]) -> list[str]:  # fmt: skip
    """The short table a user chooses from: per condition, the best rule and its verdict."""
    out = [
        "| condition | best rule | success [%] | none [%] | vs none (only rule / only none, p) |",
        "|---|---|---|---|---|",
    ]
    for p, s in conds:
        present = [(r, cells[(task, d, p, s, r)]) for r in rules if (task, d, p, s, r) in cells]
        if not present:
            continue
        best, c = max(present, key=lambda rc: rc[1].success_rate)
        base = cells.get((task, d, p, s, "none"))
        r = by_row[(task, d, p, f"{s:g}", best)]
        vs = "" if best == "none" else (f"{r['verdict_vs_none']} ({r['only_rule']} / "
                                        f"{r['only_none']}, p = {r['p_vs_none']})")  # fmt: skip
        none_txt = "" if base is None else f"{100 * base.success_rate:.0f}"
        out.append(f"| {condition_name(p, s)} | {best} | {100 * c.success_rate:.0f} | "
                   f"{none_txt} | {vs} |")  # fmt: skip
    return out


def plot_success_vs_perturbation(cells: _Cells, suite: ExecutionSuite, path: Path) -> None:
    """Success vs perturbation size per rule: one panel per perturbation, first (task, demos)
    of each row; size 0 is the clean condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    perts = [p for p in suite.perturbations if p != "clean"] or ["clean"]
    groups = list(dict.fromkeys((k[0], k[1]) for k in cells))
    fig, axes = plt.subplots(len(groups), len(perts), figsize=(3.6 * len(perts),
                             3.0 * len(groups)), squeeze=False)  # fmt: skip
    for gi, (task, d) in enumerate(groups):
        for pi, pert in enumerate(perts):
            ax = axes[gi][pi]
            for ri, rule in enumerate(suite.rules):
                xs, ys = [], []
                for s in [0.0, *suite.sizes.get(pert, ())]:
                    c = cells.get((task, d, "clean" if s == 0 else pert, s, rule))
                    if c is not None:
                        xs.append(s)
                        ys.append(100 * c.success_rate)
                if xs:
                    ax.plot(xs, ys, "o-", color=f"C{ri}", label=rule)
            ax.set_title(f"{task} {d} demos: {pert}", fontsize=9)
            ax.set_ylim(-2, 102)
            ax.grid(alpha=0.3)
            ax.set_xlabel({"latency": "steps", "wallclock": "ticks per inference"}.get(
                pert, "size [m]"))
    axes[0][0].set_ylabel("success rate [%]")
    axes[0][-1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_reports(cells: _Cells, suite: ExecutionSuite, out: Path, wall: float) -> dict[str, str]:
    """``execution_results.csv`` / ``.md`` / ``.json`` and ``success_vs_perturbation.png``."""
    table = rows(cells)
    buf = io.StringIO()
    if table:
        w = csv.DictWriter(buf, fieldnames=list(table[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(table)
    files = {
        "csv": atomic_write_text(out / "execution_results.csv", buf.getvalue()),
        "md": atomic_write_text(out / "execution_results.md", markdown_report(cells, suite, wall)),
        "json": atomic_write_text(out / "execution_results.json", json.dumps(
            {"wall_time_s": wall, "rules": list(suite.rules), "cells": table}, indent=2) + "\n"),
    }  # fmt: skip
    png = out / "success_vs_perturbation.png"
    if cells:
        plot_success_vs_perturbation(cells, suite, png)
        files["png"] = png
    return {k: str(v) for k, v in files.items()}
