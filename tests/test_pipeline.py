"""The main job: stages, report files, the results.json contract, resuming, the CLI."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from oneact_gym.execution import registered_modes
from oneact_gym.experiments.run import RunConfig, parse_modes, run_pipeline, summary_line
from oneact_gym.tasks import EVAL_SEED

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


def _scripted_chunker():
    """The example's scripted push chunk policy (succeeds without training)."""
    path = Path(__file__).resolve().parents[1] / "examples" / "wrap_custom_chunk_policy.py"
    spec = importlib.util.spec_from_file_location("wrap_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ScriptedPushChunker()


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
    # this call's time per stage, in the order they ran, adding up to (almost) the wall time
    times = data["time_s"]
    assert list(times) == ["augment", "train", "evaluate", "report"]
    assert all(t >= 0 for t in times.values())
    assert 0.9 * data["wall_time_s"] <= sum(times.values()) <= data["wall_time_s"]
    assert "(augment " in (out / "results.md").read_text()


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
    import csv

    rows = list(csv.DictReader(open(out / "results.csv")))
    for r in rows:  # the smoothness of every mode, in SI units
        assert float(r["max_step_m"]) >= float(r["atv"]) > 0 and float(r["jerk_rms"]) >= 0, r
    assert "switch jump [mm]" in (out / "results.md").read_text()
    # the model card (Hugging Face format) with the data and every mode's success
    card = (out / "model" / "README.md").read_text()
    assert card.startswith("---\nlibrary_name: oneact-gym\n") and "- push\n---" in card
    assert "3 augmented demos of one demonstration (the bundled push demo), state input" in card
    assert "| none |" in card and "| adaptive+reset |" in card and "## Made with" in card
    assert (out / "README.md").read_text() == card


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
    assert r.stdout.strip().splitlines()[-2].startswith("time: augment ")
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
    assert "Traceback" not in r.stderr and "unknown execution mode(s) 'bogus'" in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 3  # argparse: usage + the one message


def test_config_validation():
    with pytest.raises(ValueError, match="task"):
        RunConfig(task="fold_laundry")
    with pytest.raises(ValueError, match="obs"):
        RunConfig(obs="depth")
    cfg = RunConfig(obs="pixels", preset="paper")  # the CPU default: tests/test_cpu_pixels.py
    assert cfg.preset == "paper" and cfg.env_kwargs()["obs_mode"] == "pixels"
    assert RunConfig().steps > 0 and RunConfig().k_pos == 20.0
    assert parse_modes("ensembling") == ("none", "fixed", "adaptive", "reset", "adaptive+reset")
    assert parse_modes("all") == registered_modes()
    assert parse_modes("none, fixed") == ("none", "fixed")


# ------------------------------------------------------------ issue 17: reuse only a matching --out
@pytest.mark.parametrize(
    "change, named",
    [({"task": "stack"}, "task='push'"), ({"obs": "pixels"}, "obs_mode='state'"),
     ({"seed": 5}, "seed=0")],
)  # fmt: skip
def test_mismatching_out_is_refused_before_any_work(tiny_run, change, named):
    from oneact_gym.data import DatasetError

    out, _ = tiny_run
    before = {p: p.read_bytes() for p in (out / "config.json", out / "results.json")}
    with pytest.raises(DatasetError, match=re.escape(named)) as err:
        run_pipeline(RunConfig(out=str(out), **{**TINY, **change}))
    line = str(err.value)
    assert "\n" not in line and "new --out" in line and "same arguments" in line
    # nothing was written: config.json still describes the data that is there
    assert {p: p.read_bytes() for p in before} == before


def test_rerun_repairs_a_truncated_episode(tiny_run, tmp_path):
    from oneact_gym.data import read_episode, validate_dataset
    from oneact_gym.experiments.stages import ensure_dataset

    out, _ = tiny_run
    data = tmp_path / "data"
    shutil.copytree(out / "data", data)
    victim = data / "episode_1.hdf5"
    good = read_episode(out / "data" / "episode_1.hdf5", load_images=False)
    victim.write_bytes(victim.read_bytes()[:300])  # what a crash or a full disk leaves
    info = ensure_dataset("push", data, 3, progress_bar=False)
    assert not info["skipped"] and validate_dataset(data) == (3, None)
    again = read_episode(victim, load_images=False)
    assert np.array_equal(again.action, good.action) and np.array_equal(again.qpos, good.qpos)


def test_log_lines_are_pluralised(tiny_run, capsys):
    out, _ = tiny_run
    cfg = {**TINY, "modes": ("none",), "episodes": 1, "n_envs": 1, "videos": 0, "verbose": True}
    payload = run_pipeline(RunConfig(out=str(out), **cfg))
    text = capsys.readouterr().out
    assert "1 mode x 1 episode (seeds 200000..200000)" in text
    assert "over 1 episode," in text and "1 episodes" not in text
    assert "(1 episode each)" in summary_line(payload)


@pytest.mark.parametrize(
    "field_, value",
    [("eval_seed", -1), ("seed", -1), ("videos", -1), ("n_demos", 0), ("episodes", 0),
     ("n_envs", 0), ("workers", 0), ("image_size", 0), ("max_steps", 0), ("steps", -1),
     ("k_pos", 0.0), ("k_pos", float("nan")), ("preset", "huge"), ("device", "tpu"),
     ("device", "cuda:x"), ("n_demos", 2.5)],
)  # fmt: skip
def test_config_fields_are_validated_by_name(field_, value):
    with pytest.raises(ValueError, match=f"^{field_} ") as err:
        RunConfig(**{field_: value})
    assert "\n" not in str(err.value)


def test_config_checks_the_demo_file_and_cuda(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        RunConfig(demo=str(tmp_path / "missing.json"))
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device 'cuda'.*use 'cpu'"):
            RunConfig(device="cuda")
    assert RunConfig(task="Pick-And-Place").task == "pick_and_place"
    assert RunConfig().eval_seed == EVAL_SEED == 200_000


# ---------------------------------------------------------------------- the one evaluation path
def test_cache_key_keeps_the_bench_cells_key():
    from oneact_gym.experiments.stages import eval_cache_key, settings_hash

    args = dict(weights="abc", mode="adaptive+reset", params={"beta": 1.0, "cutoff": 2.0},
                episodes=50, eval_seed=200_000, env_kwargs={"obs_mode": "state", "k_pos": 20.0},
                max_steps=None)  # fmt: skip
    key = eval_cache_key(**args)
    assert set(key) == {"weights", "mode", "params", "episodes", "eval_seed", "env", "max_steps"}
    # the hash the bench filed its cells under before the restructure (so they stay valid)
    assert settings_hash(key) == "996941e4fc2cc617"
    filmed = eval_cache_key(**args, videos=1)
    assert filmed["videos"] == 1 and settings_hash(filmed) != settings_hash(key)


def test_evaluate_variants_returns_results_and_caches_each(tmp_path):
    from oneact_gym.experiments.stages import EvalEnvs, evaluate_variants

    variants = {"plain": ("none", {}), "fixed+slow": ("fixed", {"k": 0.02})}
    frozen = json.dumps(variants)
    seen = []
    kw = dict(weights="w", episodes=2, eval_seed=7, max_steps=20,
              on_result=lambda n, r, c: seen.append((n, c)))  # fmt: skip
    with EvalEnvs("push", 2, {"k_pos": 20.0}) as envs:
        first = evaluate_variants(_scripted_chunker(), variants, envs, tmp_path, **kw)
        built = envs.get()
        again = evaluate_variants(_scripted_chunker(), variants, envs, tmp_path, **kw)
    assert json.dumps(variants) == frozen  # arguments are not mutated
    assert list(first) == ["plain", "fixed+slow"] and first["plain"].seeds == [7, 8]
    assert seen == [("plain", False), ("fixed+slow", False), ("plain", True),
                    ("fixed+slow", True)]  # fmt: skip
    assert {n: r.successes for n, r in again.items()} == {n: r.successes for n, r in first.items()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed_slow.json", "plain.json"]
    assert len(built) == 2
    # a fully cached call builds no env at all
    with EvalEnvs("push", 2, {"k_pos": 20.0}) as envs:
        evaluate_variants(_scripted_chunker(), variants, envs, tmp_path, **kw)
        assert envs._envs == []


# ------------------------------------------------------------ issue 17: ACT overrides, offline
def test_act_overrides_are_checked_before_work_and_reach_the_model(tmp_path):
    with pytest.raises(ValueError, match="unknown ACTConfig fields"):
        RunConfig(out=str(tmp_path / "a"), act_overrides={"hidden_dimm": 8})
    with pytest.raises(ValueError, match="dropout must be a number"):
        RunConfig(out=str(tmp_path / "a"), act_overrides={"dropout": "x"})
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    run_pipeline(
        RunConfig(out=str(out), **{**TINY, "modes": ("none",)}, act_overrides={"dropout": 0.0})
    )
    record = json.loads((out / "model" / "policy.json").read_text())
    stage = json.loads((out / "model" / "stage.json").read_text())
    assert record["config"]["dropout"] == 0.0 and stage["act_overrides"] == {"dropout": 0.0}


def test_camera_run_without_weights_fails_before_augmenting(tmp_path, monkeypatch):
    import torchvision

    from oneact_gym.policies.act import PretrainedWeightsError

    def offline(*args, **kwargs):
        raise OSError("Temporary failure in name resolution")

    monkeypatch.setattr(
        torchvision.models.ResNet18_Weights.IMAGENET1K_V1, "get_state_dict", offline, raising=False
    )
    out = tmp_path / "pix"
    cfg = RunConfig(out=str(out), **{**TINY, "obs": "pixels", "preset": "paper", "image_size": 32})
    with pytest.raises(PretrainedWeightsError, match="pretrained_backbone=false"):
        run_pipeline(cfg)
    assert not out.exists()  # nothing augmented, no config.json describing it


def test_a_stage_of_an_older_preset_is_trained_again(tmp_path, monkeypatch):
    """``ensure_policy`` reuses a saved stage, or resumes its checkpoint, only when the saved
    config is what the preset builds now: after a preset changes (the cpu-pixels backbone,
    #24) an old model is not taken for the new preset's."""
    from oneact_gym.experiments.stages import built_as, ensure_policy
    from oneact_gym.policies import ChunkDataset, config
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    ds = ChunkDataset.from_folder(write_synthetic_dataset(tmp_path / "d", n_episodes=3, length=8))
    tiny = dict(hidden_dim=16, n_heads=2, dim_feedforward=32, n_encoder_layers=1,
                n_vae_encoder_layers=1, chunk_size=4, latent_dim=4, batch_size=4)  # fmt: skip
    kw = dict(preset="cpu", seed=0, device="cpu", progress_bar=False, dataset_key="k",
              act_overrides=tiny, val_fraction=0.0)  # fmt: skip
    model_dir = tmp_path / "m"
    policy, info = ensure_policy(ds, model_dir, 3, **kw)
    assert not info["skipped"] and built_as(policy.config, "cpu", tiny)
    assert ensure_policy(ds, model_dir, 3, **kw)[1]["skipped"]  # unchanged preset: reused
    monkeypatch.setitem(config.PRESETS, "cpu", {**config.PRESETS["cpu"], "kl_weight": 5.0})
    assert not built_as(policy.config, "cpu", tiny)
    again, info = ensure_policy(ds, model_dir, 4, **kw)  # its checkpoint is the old preset's
    assert not info["skipped"] and again.config.kl_weight == 5.0
    assert again.train_result.steps_this_call == 4  # trained from step 0, not resumed
    assert ensure_policy(ds, model_dir, 4, **kw)[1]["skipped"]
