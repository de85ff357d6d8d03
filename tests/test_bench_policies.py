"""``oneact-gym bench --policy``: a saved policy evaluated on the grid's scenes, cached like a
grid cell, equal to ``oneact-gym eval`` and to the grid's own cells; bad input in one line."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import pytest
from oneact_gym.wrappers import TemporalEnsembleWrapper

from oneact_gym.cli import main
from oneact_gym.envs.controller import EVAL_K_POS
from oneact_gym.evaluation import evaluate_success
from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.tasks import EVAL_SEED

EPISODES = 3
COMMON = ["--tasks", "push", "--episodes", str(EPISODES), "--envs", "3", "--max-steps", "30",
          "--device", "cpu", "--no-progress"]  # fmt: skip
VARIANTS = "plain_chunking,baseline_fixed_k,reset_and_adaptive_k_beta_1"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 2-episode push dataset and a policy of ours trained 3 steps on it (through the CLI)."""
    root = tmp_path_factory.mktemp("bench_policies")
    data, pol = root / "data", root / "pol"
    assert main(["augment", "--task", "push", "--demos", "2", "--out", str(data),
                 "--no-progress"]) == 0  # fmt: skip
    assert main(["train", "--data", str(data), "--out", str(pol), "--steps", "3",
                 "--no-tensorboard", "--no-progress", "--val-fraction", "0"]) == 0  # fmt: skip
    return root, pol


def _result(path):
    result = json.loads(path.read_text())["result"]
    result.pop("wall_time_s")
    return result


def test_policy_equals_eval_and_a_direct_evaluation(tiny, capsys):
    root, pol = tiny
    out = root / "bench_only"
    argv = ["bench", "--no-grid", "--policy", f"mine={pol}", "--variants", VARIANTS,
            "--out", str(out), *COMMON]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "## Saved policies (`--policy`)" in text and "| mine | oneact-gym ACT |" in text
    assert "| push | mine baseline_fixed_k | mine plain_chunking |" in text
    cells = out / "policies" / "mine" / "push"
    eval_out = root / "eval"
    assert main(["eval", str(pol), "--task", "push", "--out", str(eval_out), "--modes",
                 "none,fixed", "--episodes", str(EPISODES), "--envs", "3", "--max-steps", "30",
                 "--device", "cpu"]) == 0  # fmt: skip
    # the same scenes and outcomes as oneact-gym eval (whose env keeps the recording gain)
    assert _result(cells / "plain_chunking.json") == _result(eval_out / "none.json")
    assert _result(cells / "baseline_fixed_k.json") == _result(eval_out / "fixed.json")
    # adaptive k reads the chunks, so the evaluation gain shows: equal to a direct evaluation
    # of the grid's env settings (published evaluation gain K_pos 20)
    envs = [gym.make("OneAct/Push-v0", obs_mode="state", k_pos=EVAL_K_POS,
                     terminate_on_success=True) for _ in range(3)]  # fmt: skip
    policy = ActionChunkPolicy.load(pol / "best", device="cpu")
    wrapper = TemporalEnsembleWrapper(policy, mode="adaptive+reset", beta=1.0)
    direct = evaluate_success(wrapper, envs, EPISODES, seed=EVAL_SEED, max_steps=30).to_dict()
    direct.pop("wall_time_s")
    assert _result(cells / "reset_and_adaptive_k_beta_1.json") == direct
    rows = list(csv.DictReader((out / "policies.csv").open()))
    assert [(r["policy"], r["variant"]) for r in rows] == [("mine", v) for v in VARIANTS.split(",")]
    # a rerun is served from the cache
    assert main(argv) == 0
    assert capsys.readouterr().out.count("(cached)") == 3


def test_grid_model_passed_as_policy_equals_its_cells(tiny, capsys):
    root, _ = tiny
    out = root / "grid"
    grid = ["bench", "--demos", "2", "--steps", "3", "--variants",
            "plain_chunking,reset_and_adaptive_k_beta_1", "--out", str(out), *COMMON]  # fmt: skip
    assert main(grid) == 0
    model = out / "models" / "push" / "d2_s0"
    assert main([*grid, "--policy", f"grid={model}"]) == 0
    capsys.readouterr()
    for variant in ("plain_chunking", "reset_and_adaptive_k_beta_1"):
        mine = json.loads((out / "policies" / "grid" / "push" / f"{variant}.json").read_text())
        cell = json.loads((out / "cells" / "push" / "d2_s0" / f"{variant}.json").read_text())
        assert mine["key"] == cell["key"]  # the same cache key: weights, scenes, env settings
        assert _result(out / "policies/grid/push" / f"{variant}.json") == _result(
            out / "cells/push/d2_s0" / f"{variant}.json"
        )
    md = (out / "results.md").read_text()
    assert md.startswith("# oneact-gym bench") and "## Saved policies (`--policy`)" in md
    assert (out / "policies.md").is_file()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--policy", "x"], "expected NAME=DIR"),
        (["--policy", "a=NOT_A_POLICY"], "no policy.json here"),
        (["--policy", "a=POL", "--tasks", "stack"], "trained on task 'push'"),
        (["--policy", "a=POL", "--policy", "a=POL"], "names must differ"),
        (["--policy", "a=POL", "--suite", "execution"], "--suite table1 only"),
        ([], "--no-grid needs at least one --policy"),
    ],
)
def test_bad_input_is_one_line(tiny, capsys, extra, message):
    root, pol = tiny
    not_policy = root / "data"  # a dataset folder, not a policy
    extra = [e.replace("NOT_A_POLICY", str(not_policy)).replace("POL", str(pol)) for e in extra]
    argv = ["bench", "--no-grid", "--out", str(root / "bad"), *COMMON, *extra]
    # (the last --tasks given wins)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert message in err.splitlines()[-1], err  # argparse prints its usage lines first
    if extra[:1] != ["--policy"] or "=" in extra[1]:
        assert len(err.splitlines()) == 1, err
    assert not (root / "bad" / "policies").exists()
