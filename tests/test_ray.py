"""The Ray backend on a real local Ray instance (2 CPUs, loopback, no dashboard, started once).

Augmentation with Ray replay actors writes the same episode files as one local process; a
bench grid computed as Ray model tasks gives the same results.csv (and the same weights) as
the local bench; evaluation variants sharded over Ray tasks equal the local evaluation; a
driver killed mid-grid (SIGKILL) resumes to the full grid.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from oneact_gym.cli import main

try:
    import ray
except ImportError:  # the tests of the missing-Ray message still run
    ray = None

needs_ray = pytest.mark.skipif(
    ray is None, reason='Ray is not installed (pip install "oneact-gym[ray]")'
)

#: a grid small enough for CI: 3 demos, 10 training steps, 2 episodes of at most 40 steps
GRID = [
    "--tasks", "push", "--demos", "3", "--episodes", "2", "--steps", "10", "--envs", "2",
    "--max-steps", "40", "--no-progress", "--quiet",
    "--variants", "plain_chunking,baseline_fixed_k,reset_and_adaptive_k_beta_1",
]  # fmt: skip


@pytest.fixture(scope="module")
def ray_address():
    """A local 2-CPU Ray instance for the whole module; its GCS address."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def local_bench(tmp_path_factory) -> Path:
    """The small grid (seeds 0, 1) run by the local backend."""
    out = tmp_path_factory.mktemp("bench_local")
    assert main(["bench", *GRID, "--seeds", "0,1", "--out", str(out)]) == 0
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@needs_ray
def test_augment_ray_is_byte_identical_to_one_worker(tmp_path, ray_address):
    from oneact_gym.data.episodes import list_episodes, read_episode

    one, distributed = tmp_path / "one", tmp_path / "ray"
    args = ["augment", "--task", "push", "--demos", "4", "--seed", "3", "--no-progress"]
    assert main([*args, "--out", str(one), "--workers", "1"]) == 0
    assert main([*args, "--out", str(distributed), "--backend", "ray", "--workers", "2"]) == 0
    files = list_episodes(one)
    assert [p.name for p in files] == [p.name for p in list_episodes(distributed)]
    assert len(files) == 4
    for path in files:
        a, b = read_episode(path), read_episode(distributed / path.name)
        for field in ("qpos", "action", "scene"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert a.attrs["attempt"] == b.attrs["attempt"]
        assert path.read_bytes() == (distributed / path.name).read_bytes()
    meta_one = json.loads((one / "meta.json").read_text())
    meta_ray = json.loads((distributed / "meta.json").read_text())
    assert {k: v for k, v in meta_one.items() if k != "created"} == {
        k: v for k, v in meta_ray.items() if k != "created"
    }


@needs_ray
def test_bench_ray_equals_local(tmp_path, ray_address, local_bench):
    out = tmp_path / "bench_ray"
    assert main(["bench", *GRID, "--seeds", "0,1", "--out", str(out), "--backend", "ray"]) == 0
    assert (out / "results.csv").read_text() == (local_bench / "results.csv").read_text()
    for seed in (0, 1):
        tag = f"models/push/d3_s{seed}/policy.json"
        ours = json.loads((out / tag).read_text())["weights_sha256"]
        assert ours == json.loads((local_bench / tag).read_text())["weights_sha256"]
        for cell in (local_bench / "cells" / "push" / f"d3_s{seed}").glob("*.json"):
            a = json.loads(cell.read_text())["result"]
            b = json.loads((out / "cells" / "push" / f"d3_s{seed}" / cell.name).read_text())
            assert a["successes"] == b["result"]["successes"]
            assert a["episode_lengths"] == b["result"]["episode_lengths"]
    # the resets and k positions depend on every predicted chunk: a real check of the weights
    assert any(r["mean_resets"] not in ("", "0.000") for r in _rows(out / "results.csv"))


SUITE = [
    "--suite", "execution", "--tasks", "push", "--demos", "3", "--seeds", "0", "--episodes",
    "2", "--steps", "10", "--envs", "2", "--max-steps", "30", "--no-progress",
    "--rules", "none,async", "--perturbations", "clean,wallclock",
]  # fmt: skip


@needs_ray
def test_execution_suite_on_ray_equals_local(tmp_path, ray_address, capsys):
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert main(["bench", *SUITE, "--out", str(local), "--quiet"]) == 0
    assert main(["bench", *SUITE, "--out", str(remote), "--backend", "ray"]) == 0
    said = capsys.readouterr().out
    assert "[execution] ray: 1 model task(s) submitted" in said
    # every cell came from the Ray task: the driver's own pass found each one cached
    cells = [ln for ln in said.splitlines() if ln.startswith("[execution] push d3_s0 ")]
    assert len(cells) == 2 + 2 * 4 and all(ln.endswith("(cached)") for ln in cells), cells
    csv_local = (local / "execution_results.csv").read_text()
    assert (remote / "execution_results.csv").read_text() == csv_local
    assert {r["perturbation"] for r in _rows(local / "execution_results.csv")} == {
        "clean", "wallclock"}  # fmt: skip
    for tag in ("models/push/d3_s0", "models/push/d3_s0/early"):
        sha = [json.loads((o / tag / "policy.json").read_text())["weights_sha256"]
               for o in (local, remote)]  # fmt: skip
        assert sha[0] == sha[1], tag
    # cells missing, models done: the task gets the driver's models and only evaluates
    for cell in (remote / "execution" / "push" / "d3_s0").glob("wallclock_*/*.json"):
        cell.unlink()
    def logs():  # TensorBoard files: a training on Ray sends new ones back
        return sorted(p.relative_to(remote) for p in (remote / "runs").rglob("*") if p.is_file())

    before = logs()
    assert before  # the first Ray run trained, and its event files came back
    assert main(["bench", *SUITE, "--out", str(remote), "--backend", "ray"]) == 0
    assert "[execution] ray: 1 model task(s) submitted" in capsys.readouterr().out
    assert logs() == before
    assert (remote / "execution_results.csv").read_text() == csv_local


@needs_ray
def test_evaluation_sharded_over_ray_equals_local(tmp_path, ray_address, local_bench):
    from oneact_gym.experiments.bench.grid import BUDGETS
    from oneact_gym.experiments.stages import EvalEnvs, evaluate_variants, weights_key
    from oneact_gym.parallel.backend import use_backend
    from oneact_gym.policies import ActionChunkPolicy

    model = local_bench / "models" / "push" / "d3_s1"
    policy = ActionChunkPolicy.load(model, device="cpu")
    table = BUDGETS["smoke"].variant_table()
    variants = {v: table[v] for v in ("baseline_fixed_k", "reset_and_adaptive_k_beta_1")}
    env_kwargs = BUDGETS["smoke"].env_kwargs()
    kw = {"weights": weights_key(model), "episodes": 3, "max_steps": 30}
    with EvalEnvs("push", 2, env_kwargs) as envs:
        local = evaluate_variants(policy, variants, envs, tmp_path / "local", **kw)
    with use_backend("ray") as backend, EvalEnvs("push", 2, env_kwargs) as envs:
        assert backend is not None
        sharded = evaluate_variants(policy, variants, envs, tmp_path / "ray", **kw)
        assert not envs._envs  # every variant ran on Ray: the driver built no env
    assert list(sharded) == list(local)
    for name in local:
        a, b = local[name].to_dict(), sharded[name].to_dict()
        a.pop("wall_time_s"), b.pop("wall_time_s")
        assert a == b, name


@needs_ray
@pytest.mark.slow  # ~45 s: a second driver process and three models
def test_killed_driver_resumes_to_the_full_grid(tmp_path, ray_address, local_bench):
    out = tmp_path / "bench_killed"
    cmd = [sys.executable, "-m", "oneact_gym", "bench", *GRID, "--seeds", "0,1,2"]
    cmd = [c for c in cmd if c != "--quiet"]
    cmd += ["--out", str(out), "--backend", "ray", "--ray-address", ray_address]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    try:
        for line in proc.stdout:
            if "[bench] ray: push d3_s" in line and " done (1/3)" in line:
                os.kill(proc.pid, signal.SIGKILL)  # mid-grid: one of three models written
                break
            assert time.monotonic() < deadline, "the driver never finished a model"
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "results.csv").exists()

    models = [p.name for p in (out / "models" / "push").iterdir() if (p / "stage.json").exists()]
    assert 1 <= len(models) < 3
    assert main(["bench", *GRID, "--seeds", "0,1,2", "--out", str(out), "--backend", "ray"]) == 0
    per_seed = _rows(out / "results_per_seed.csv")
    assert sorted({r["seed"] for r in per_seed}) == ["0", "1", "2"]
    local = {(r["variant"], r["seed"]): r for r in _rows(local_bench / "results_per_seed.csv")}
    for row in per_seed:
        if row["seed"] in ("0", "1"):
            assert row == local[(row["variant"], row["seed"])]


def test_missing_ray_is_one_line_with_the_install_hint(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    args = ["augment", "--task", "push", "--demos", "1", "--out", str(tmp_path / "d")]
    assert main([*args, "--backend", "ray", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert 'pip install "oneact-gym[ray]"' in err


def test_ray_address_needs_the_ray_backend(tmp_path, capsys):
    args = ["augment", "--task", "push", "--demos", "1", "--out", str(tmp_path / "d")]
    assert main([*args, "--ray-address", "auto"]) == 2
    assert "--ray-address auto: needs --backend ray" in capsys.readouterr().err
