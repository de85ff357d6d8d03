"""The benchmark: the paper's numbers, variants, aggregation, a smoke grid end to end, baselines."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import replace

import pytest

from oneact_gym.evaluation import EvalResult, mcnemar_exact
from oneact_gym.experiments.bench.grid import (
    BUDGETS,
    aggregate,
    all_variants,
    compare,
    compare_paired,
    load_paper_table,
    paper_value,
    run_benchmark,
    write_reports,
)

TINY = replace(
    BUDGETS["smoke"],
    demos=(3,),
    episodes=2,
    steps={"push": 2},
    n_envs=2,
    max_steps=10,
    variants=(
        "baseline_fixed_k",
        "reset_and_adaptive_k_beta_1",
        "plain_chunking",
        "reset_and_adaptive_k_beta_1_cutoff_2",
    ),
)


def _res(k: int, n: int, resets: int = 0) -> EvalResult:
    return EvalResult(k / n, n, k, (0.0, 1.0), [True] * k + [False] * (n - k), [10] * n,
                      list(range(n)), [resets] * n, [0.1] * n)  # fmt: skip


def test_paper_table_is_packaged_and_cited():
    table = load_paper_table()
    assert "One ACT Play" in table["source"] and "Table 1" in table["source"]
    assert table["demos"] == [25, 50, 100, 200, 400]
    best = "reset_and_adaptive_k_beta_1"
    assert paper_value(table, best, "push", 400) == 99.2
    assert paper_value(table, best, "pick_and_place", 400) == 99.6
    assert paper_value(table, best, "stack", 400) == 78.4
    assert paper_value(table, "baseline_fixed_k", "stack", 25) == 5.6
    assert paper_value(table, "plain_chunking", "push", 400) is None
    assert paper_value(table, best, "push", 3) is None


def test_variants_cover_the_paper_ours_and_the_cutoff_sweep():
    v = all_variants((0.25, 0.5, 1.0, 2.0))
    assert len([n for n in v if n.startswith(("baseline", "only_", "reset_and"))]) >= 8
    assert v["plain_chunking"][0] == "none"
    assert v["reset_and_adaptive_k_beta_1_newest"][1]["weigh"] == "newest"
    assert v["reset_and_adaptive_k_beta_1_cutoff_2"] == (
        "adaptive+reset",
        {"beta": 1.0, "cutoff": 2.0},
    )
    assert "reset_and_adaptive_k_beta_1_cutoff_0.5" not in v  # that is the paper's column
    with pytest.raises(ValueError, match="unknown execution mode"):
        replace(BUDGETS["smoke"], variants=("nope",))
    with pytest.raises(ValueError, match="weak policy"):
        replace(BUDGETS["smoke"], variants=("bid",))
    every = replace(BUDGETS["smoke"], variants="all").variants
    assert "consensus" in every and "reset_and_adaptive_k_beta_1_cutoff_2" in every
    assert "bid" not in every  # the grid trains no weak policy


def test_aggregate_pools_seeds_and_compare():
    cell = aggregate(
        "push", 25, "baseline_fixed_k", "fixed", {0: _res(8, 10), 1: _res(6, 10)}, 29.2
    )
    assert cell.success_rate == pytest.approx(0.7) and cell.std_over_seeds == pytest.approx(0.1)
    assert cell.n_episodes == 20 and cell.ci95[0] < 0.7 < cell.ci95[1]
    assert cell.to_row()["diff_points"] == "+40.8"
    hi = aggregate("push", 25, "a", "fixed", {0: _res(50, 50)}, None)
    lo = aggregate("push", 25, "b", "fixed", {0: _res(5, 50)}, None)
    mid = aggregate("push", 25, "c", "fixed", {0: _res(45, 50)}, None)
    assert compare(hi, lo) == "yes" and compare(lo, hi) == "no"
    assert compare(hi, mid) == "within noise"


def test_mcnemar_exact_matches_the_binomial_tail():
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(5, 0) == pytest.approx(2 / 32)  # 2 * 0.5**5
    assert mcnemar_exact(0, 5) == mcnemar_exact(5, 0)
    assert mcnemar_exact(8, 2) == pytest.approx(2 * (1 + 10 + 45) / 1024)
    assert mcnemar_exact(30, 0) < 1e-8
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)


def _flags(flags: list[bool], scenes: list[int]) -> EvalResult:
    n = len(flags)
    return EvalResult(sum(flags) / n, n, sum(flags), (0.0, 1.0), flags, [10] * n, scenes,
                      [0] * n, [0.1] * n)  # fmt: skip


def test_compare_paired_counts_only_shared_model_scene_pairs():
    a = aggregate("stack", 100, "a", "adaptive+reset",
                  {0: _flags([True, True, False, True], [7, 8, 9, 10]),
                   1: _flags([True, False], [7, 8])}, None)  # fmt: skip
    b = aggregate("stack", 100, "b", "fixed",
                  {0: _flags([False, True, True], [7, 8, 9]),
                   1: _flags([False, False], [7, 8])}, None)  # fmt: skip
    # shared: (0,7) a only, (0,8) both, (0,9) b only, (1,7) a only, (1,8) neither; (0,10) unpaired
    assert compare_paired(a, b) == (5, 2, 1, 1.0)
    assert compare_paired(b, a)[1:3] == (1, 2)
    many_a = aggregate("push", 25, "a", "none", {0: _flags([True] * 12, list(range(12)))}, None)
    many_b = aggregate("push", 25, "b", "none", {0: _flags([False] * 12, list(range(12)))}, None)
    assert compare_paired(many_a, many_b) == (12, 12, 0, pytest.approx(2 / 4096))


def test_compare_jerk_is_a_paired_sign_test_on_shared_finite_episodes():
    from dataclasses import replace as dc_replace

    from oneact_gym.experiments.bench.cells import compare_jerk

    def cell(jerks, scenes):
        r = dc_replace(_flags([True] * len(jerks), scenes),
                       episode_smoothness={"jerk_rms": jerks})  # fmt: skip
        return aggregate("push", 3, "x", "none", {0: r}, None)

    nan = float("nan")
    a = cell([1.0, 2.0, 3.0, 4.0, nan, 9.0], [0, 1, 2, 3, 4, 5])
    b = cell([2.0, 2.0, 5.0, 5.0, 1.0], [0, 1, 2, 3, 4])
    # shared finite: scenes 0..3 (4 is NaN in a, 5 only in a); a lower 3x, one tie
    n, lower, higher, median, p = compare_jerk(a, b)
    assert (n, lower, higher) == (4, 3, 0) and median == pytest.approx(-1.0)
    assert p == pytest.approx(mcnemar_exact(3, 0))
    assert compare_jerk(b, a)[1:3] == (0, 3)
    n, *_, median, p = compare_jerk(a, cell([nan, nan], [0, 1]))
    assert n == 0 and median != median and p == 1.0


def test_reports_put_the_paper_beside_our_number(tmp_path):
    cells = [
        aggregate("stack", d, v, m, {0: _res(k, 50, 1), 1: _res(k - 5, 50, 2)},
                  paper_value(load_paper_table(), v, "stack", d))
        for d in (25, 400)
        for v, m, k in (("baseline_fixed_k", "fixed", 20), ("reset_and_adaptive_k_beta_1",
                                                            "adaptive+reset", 40))
    ]  # fmt: skip
    files = write_reports(cells, BUDGETS["cpu"], tmp_path, 12.0)
    md = (tmp_path / "results.md").read_text()
    assert "/ 78.4" in md and "beats fixed k: **yes**" in md
    paired = "paired on the same 100 (model, scene) pairs: only reset+adaptive succeeded 40, "
    assert paired + "only fixed k 0" in md
    row = "| the paper's method vs ACT's ensembling | stack | 400 | 75.0 | 35.0 | 100 | 40 | 0 |"
    assert row in md and "## Paired comparisons" in md
    rows = list(csv.DictReader(open(files["csv"])))
    assert {r["paper_percent"] for r in rows} >= {"78.4", "5.6"}
    assert (tmp_path / "success_vs_demos.png").stat().st_size > 1000


@pytest.fixture(scope="module")
def smoke_bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    return out, run_benchmark(TINY, out, progress_bar=False)


def test_smoke_bench_end_to_end(smoke_bench):
    out, result = smoke_bench
    n_variants = len(TINY.variant_table())
    assert len(result["cells"]) == n_variants
    for name in ("results.csv", "results.md", "success_vs_demos.png", "results_per_seed.csv"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == n_variants
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)
    assert all(int(r["n_episodes"]) == 2 for r in rows)
    assert all(float(r["max_step_m"]) >= float(r["atv"]) >= 0 for r in rows)
    assert "## Smoothness" in (out / "results.md").read_text()
    assert json.loads((out / "results.json").read_text())["cells"]
    # one model serves all variants
    assert [p.name for p in (out / "models" / "push").iterdir()] == ["d3_s0"]


def test_bench_cli_resumes_from_cells(smoke_bench):
    out, result = smoke_bench
    r = subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", "bench", "--budget", "smoke", "--demos", "3",
         "--episodes", "2", "--steps", "2", "--envs", "2", "--max-steps", "10",
         "--variants", ",".join(TINY.variants), "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("(cached)") == len(TINY.variants) and "trained in" not in r.stdout
    assert r.stdout.strip().splitlines()[-1].startswith("oneact-gym bench smoke:")


def test_bench_refuses_mismatching_data_before_any_work(smoke_bench):
    from oneact_gym.data import DatasetError

    out, _ = smoke_bench
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    with pytest.raises(DatasetError, match="obs_mode='state'.*new --out"):
        run_benchmark(replace(TINY, obs="pixels", demos=(4,)), out, progress_bar=False)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


@pytest.mark.parametrize(
    "field_, value",
    [("eval_seed", -1), ("seeds", (-1,)), ("seeds", ()), ("episodes", 0), ("n_envs", 0),
     ("bc_batches", 0), ("image_size", 0), ("workers", 0), ("max_steps", 0), ("demos", (0,)),
     ("steps", {"push": -5}), ("preset", "huge"), ("device", "tpu"), ("cutoffs", (0.0,)),
     ("tasks", ("fold_laundry",)), ("tasks", ())],
)  # fmt: skip
def test_bench_config_fields_are_validated_by_name(field_, value):
    with pytest.raises(ValueError, match=f"^{field_} ") as err:
        replace(BUDGETS["smoke"], **{field_: value})
    assert "\n" not in str(err.value)


def test_bench_tasks_come_from_the_registry():
    from oneact_gym.experiments.bench.grid import BenchConfig
    from oneact_gym.tasks import EVAL_SEED, task_names

    # the default grid is the paper's Table 1 tasks; every other registered task can be named
    assert BUDGETS["cpu"].tasks == ("push", "pick_and_place", "stack") == BenchConfig().tasks
    assert set(BenchConfig().tasks) <= set(task_names())
    assert replace(BUDGETS["smoke"], tasks=("fetch_push",)).tasks == ("fetch_push",)
    assert BUDGETS["cpu"].eval_seed == EVAL_SEED
    assert replace(BUDGETS["smoke"], tasks=("pick-and-place",)).tasks == ("pick_and_place",)


def test_imitation_export_and_bc_baseline(tmp_path, request, monkeypatch):
    pytest.importorskip("imitation")
    import tempfile

    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # where imitation's logger would write
    push_dataset = request.getfixturevalue("push_dataset")
    from imitation.data import serialize

    from oneact_gym.experiments.baselines import BCPolicy, evaluate_bc_cached, to_trajectories

    trajs = to_trajectories(push_dataset, 3)
    assert len(trajs) == 3
    t = trajs[0]
    assert t.obs.ndim == 2 and len(t.obs) == len(t.acts) + 1 and t.acts.shape[1] == 4
    serialize.save(tmp_path / "trajs", trajs)  # flattened: imitation's serializer accepts it
    res = evaluate_bc_cached(
        push_dataset, 3, tmp_path / "bc.json", task="push", n_batches=5, episodes=2,
        n_envs=2, max_steps=5,
    )  # fmt: skip
    assert res.n_episodes == 2 and res.episode_lengths == [5, 5]
    assert BCPolicy.__doc__
    left = [p.name for p in tmp.iterdir() if not p.name.startswith("torchinductor")]
    assert left == []  # no imitation-<time> log folder left behind (torch's own cache aside)


def test_bc_without_imitation_gives_install_hint():
    try:
        import imitation  # noqa: F401
    except ImportError:
        from oneact_gym.experiments.baselines import require_imitation

        with pytest.raises(ImportError, match=r"oneact-gym\[imitation\]"):
            require_imitation()
    else:
        pytest.skip("imitation is installed")


# ---------------------------------------------------------------------- execution suite
def test_execution_suite_names_match_the_cli_and_the_issue():
    from oneact_gym.cli.bench import PERTURBATION_CHOICES
    from oneact_gym.experiments.bench.execution_suite import PERTURBATION_SIZES, RULES, rule_table

    assert RULES == ("none", "chunk_m", "fixed", "adaptive", "adaptive+reset", "cogact",
                     "async", "bid", "consensus", "rtc")  # fmt: skip (the issue's eight, ours, rtc)
    assert ("clean", *PERTURBATION_SIZES) == PERTURBATION_CHOICES
    assert all(len(s) == 2 for p, s in PERTURBATION_SIZES.items() if p != "wallclock")
    assert PERTURBATION_SIZES["wallclock"] == (1, 2, 5, 10)  # issue #28's d
    assert set(rule_table()) == set(RULES)


def test_execution_suite_validates_rules_and_perturbations():
    from oneact_gym.experiments.bench.execution_suite import ExecutionSuite

    with pytest.raises(ValueError, match="unknown execution mode"):
        ExecutionSuite(bench=TINY, rules=("median",))
    with pytest.raises(ValueError, match="perturbations must be among"):
        ExecutionSuite(bench=TINY, perturbations=("wind",))
    conds = ExecutionSuite(bench=TINY, perturbations=("clean", "latency")).conditions()
    assert conds == [("clean", 0.0), ("latency", 2), ("latency", 5)]


def test_execution_rows_pair_each_rule_with_none():
    from oneact_gym.experiments.bench.cells import aggregate
    from oneact_gym.experiments.bench.execution_suite import rows

    none = aggregate("push", 3, "none", "none", {0: _flags([False] * 10, list(range(10)))}, None)
    good = aggregate("push", 3, "cogact", "cogact", {0: _flags([True] * 10, list(range(10)))}, None)
    cells = {("push", 3, "clean", 0.0, "none"): none, ("push", 3, "clean", 0.0, "cogact"): good}
    by = {r["rule"]: r for r in rows(cells)}
    assert by["cogact"]["only_rule"] == 10 and by["cogact"]["only_none"] == 0
    assert by["cogact"]["verdict_vs_none"] == "ahead" and by["none"]["verdict_vs_none"] == ""
    assert float(by["cogact"]["p_vs_none"]) == pytest.approx(mcnemar_exact(10, 0), rel=1e-3)


def test_execution_scoreboard_counts_each_rules_verdicts_and_the_report_shows_it():
    from oneact_gym.experiments.bench.cells import aggregate
    from oneact_gym.experiments.bench.execution_suite import (
        ExecutionSuite,
        markdown_report,
        rows,
        scoreboard,
    )

    def cell(rule, wins):
        return aggregate("push", 3, rule, rule, {0: _flags(wins, list(range(10)))}, None)

    lose, win = [False] * 10, [True] * 10
    cells = {}
    for pert, size, none_wins, a_wins, b_wins in [
        ("clean", 0.0, win, win, lose),  # a ties, b behind (clean)
        ("latency", 2, lose, win, lose),  # a ahead, b ties
        ("latency", 5, win, lose, win),  # a behind (not clean), b ties
    ]:
        for rule, wins in (("none", none_wins), ("cogact", a_wins), ("async", b_wins)):
            cells[("push", 3, pert, size, rule)] = cell(rule, wins)
    board = scoreboard(rows(cells))
    assert board[2:] == ["| cogact | 3 | 1 | 1 | 0 | 0 | 0 |", "| async | 3 | 0 | 1 | 1 | 0 | 0 |"]
    # the same from the CSV's strings
    as_csv = [{k: str(v) for k, v in r.items()} for r in rows(cells)]
    assert scoreboard(as_csv) == board
    suite = ExecutionSuite(bench=TINY, rules=("none", "cogact", "async"),
                           perturbations=("clean", "latency"))  # fmt: skip
    report = markdown_report(cells, suite, 1.0)
    assert "## Every rule against `none`" in report and board[2] in report


def test_execution_suite_end_to_end_resumes(tmp_path):
    from oneact_gym.experiments.bench.execution_suite import ExecutionSuite, run_execution_suite

    suite = ExecutionSuite(bench=TINY, rules=("none", "async", "bid", "rtc"),
                           perturbations=("clean", "displace"))  # fmt: skip
    result = run_execution_suite(suite, tmp_path, progress_bar=False, verbose=False)
    assert len(result["cells"]) == 3 * 4  # clean + two displace sizes, four rules
    rows = list(csv.DictReader(open(tmp_path / "execution_results.csv")))
    assert {r["perturbation"] for r in rows} == {"clean", "displace"}
    assert {r["rule"] for r in rows} == {"none", "async", "bid", "rtc"}
    assert all(int(r["pairs_vs_none"]) == 2 for r in rows if r["rule"] != "none")
    # 10-step episodes: plain chunking and async run on their first chunk; bid decides each
    # step, rtc queries again after 5
    assert all(r["jerk_rms"] and r["atv"] and r["max_step_m"] for r in rows)
    assert {r["rule"] for r in rows if r["switch_jump_m"]} == {"bid", "rtc"}  # rtc: m = 5
    assert (tmp_path / "success_vs_perturbation.png").stat().st_size > 1000
    assert (tmp_path / "models" / "push" / "d3_s0" / "early" / "policy.json").is_file()
    # rtc runs on a second model of the same data and seed, trained with the prefix input
    tag = "d3_s0+rtc_max_prefix_10+rtc_prefix_dropout_0.5"
    rtc = json.loads((tmp_path / "models" / "push" / tag / "policy.json").read_text())
    assert (rtc["config"]["rtc_max_prefix"], rtc["config"]["rtc_prefix_dropout"]) == (10, 0.5)
    plain = json.loads((tmp_path / "models/push/d3_s0/policy.json").read_text())
    assert plain["config"]["rtc_max_prefix"] == 0
    r = subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", "bench", "--suite", "execution", "--budget",
         "smoke", "--demos", "3", "--episodes", "2", "--steps", "2", "--envs", "2",
         "--max-steps", "10", "--rules", "none,async,bid,rtc", "--perturbations", "clean,displace",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("(cached)") == 12 and "trained in" not in r.stdout
    assert "--suite execution" in r.stdout.strip().splitlines()[-1]
