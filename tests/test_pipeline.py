"""The main job: stages, report files, the results.json contract, resuming, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from oneact_gym.pipeline import RunConfig, parse_modes, run_pipeline, summary_line

TINY = dict(
    task="push",
    n_demos=3,
    steps=3,
    modes=("none", "adaptive+reset"),
    episodes=2,
    n_envs=2,
    videos=1,
    max_steps=15,
    progress_bar=False,
)
TINY_CLI = [
    "--task", "push", "--demos", "3", "--steps", "3", "--modes", "none,adaptive+reset",
    "--episodes", "2", "--envs", "2", "--videos", "1", "--max-steps", "15", "--no-progress",
]  # fmt: skip


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    payload = run_pipeline(RunConfig(out=str(out), **TINY))
    return out, payload


def test_results_json_contract(tiny_run):
    out, payload = tiny_run
    data = json.loads((out / "results.json").read_text())
    assert data["task"] == "push" and data["n_demos"] == 3
    assert set(data["modes"]) == {"none", "adaptive+reset"}
    for r in data["modes"].values():
        assert 0.0 <= r["success_rate"] <= 1.0
        assert r["n_episodes"] == 2
        lo, hi = r["ci95"]
        assert 0.0 <= lo <= r["success_rate"] <= hi <= 1.0
    assert data["wall_time_s"] > 0
    assert payload["modes"] == data["modes"]


def test_report_folder(tiny_run):
    out, _ = tiny_run
    for name in (
        "config.json",
        "dataset_meta.json",
        "results.csv",
        "results.md",
        "success_by_mode.png",
        "model/policy.json",
        "model/weights.pt",
        "eval/none.json",
        "eval/adaptive_reset.json",
        "videos/none_0.mp4",
    ):
        assert (out / name).is_file(), name
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert "act_1" in runs and "eval_none_1" in runs
    assert (out / "results.csv").read_text().splitlines()[0].startswith("mode,success_rate")


def test_resume_skips_every_stage(tiny_run, capsys):
    out, first = tiny_run
    weights = out / "model" / "weights.pt"
    mtime = weights.stat().st_mtime_ns
    cfg = RunConfig(out=str(out), **{**TINY, "progress_bar": True})
    again = run_pipeline(cfg)
    text = capsys.readouterr().out
    assert text.count("skipped") == 2 and text.count("(cached)") == 2
    assert weights.stat().st_mtime_ns == mtime
    assert again["modes"] == first["modes"]
    assert "wall time" in summary_line(again)


def test_cli_run_resumes_and_prints_summary(tiny_run):
    out, first = tiny_run
    r = subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", "run", *TINY_CLI, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith("oneact-gym run push: 3 demos")
    assert json.loads((out / "results.json").read_text())["modes"] == first["modes"]
    # --no-progress hides the bars only: a log file still shows each stage
    assert "[2/4] train" in r.stdout and r.stdout.count("(cached)") == 2
    quiet = subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", "run", *TINY_CLI, "--quiet", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert quiet.returncode == 0, quiet.stderr
    lines = quiet.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oneact-gym run push: 3 demos")


def test_cli_bad_mode_is_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", "run", "--modes", "bogus", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "modes must be among" in r.stderr


def test_config_validation():
    with pytest.raises(ValueError, match="task"):
        RunConfig(task="fold_laundry")
    with pytest.raises(ValueError, match="obs"):
        RunConfig(obs="depth")
    cfg = RunConfig(obs="pixels")
    assert cfg.preset == "paper" and cfg.env_kwargs()["obs_mode"] == "pixels"
    assert RunConfig().steps > 0 and RunConfig().k_pos == 20.0
    assert parse_modes("all") == ("none", "fixed", "adaptive", "reset", "adaptive+reset")
    assert parse_modes("none, fixed") == ("none", "fixed")
