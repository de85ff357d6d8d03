"""Policies out of Python (issue 27, 3): an exported .onnx file run by onnxruntime gives the
torch policy's chunks, goes inside the wrapper and evaluate_success, and through the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnxruntime", reason='ONNX policies need the [onnx] extra')
pytest.importorskip("onnxscript", reason='ONNX export needs the [onnx] extra')

from oneact_gym.policies import ActionChunkPolicy  # noqa: E402
from oneact_gym.policies.onnx_policy import OnnxChunkPolicy, export_onnx  # noqa: E402
from oneact_gym.policies.synthetic import write_synthetic_dataset  # noqa: E402

TINY = dict(hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=8)
OG = [sys.executable, "-m", "oneact_gym"]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A state policy and a two-camera policy, each with its .onnx export."""
    tmp = tmp_path_factory.mktemp("onnx")
    out = {}
    for kind, cams in (("state", ()), ("cameras", ("wrist", "iso"))):
        data = write_synthetic_dataset(tmp / kind, n_episodes=4, length=12, cameras=cams,
                                       image_size=32)  # fmt: skip
        preset = "cpu-pixels" if cams else "cpu"
        policy = ActionChunkPolicy.from_dataset(data, preset=preset, device="cpu", **TINY)
        policy.learn(data, total_steps=3, progress_bar=False, tensorboard_log=None)
        saved = policy.save(tmp / f"{kind}_policy")
        out[kind] = (policy, export_onnx(policy, tmp / f"{kind}.onnx"), saved)
    return out


def _observations(policy, n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    obs = {"state": rng.normal(0, 0.1, (n, 4)).astype(np.float32)}
    if policy.config.use_scene:
        obs["scene"] = rng.normal(0, 0.1, (n, policy.processor.dims["scene"])).astype(np.float32)
    if policy.config.cameras:
        h, w = policy.config.image_size
        obs["pixels"] = {
            c: rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8) for c in policy.config.cameras
        }
    return obs


@pytest.mark.parametrize("kind", ["state", "cameras"])
def test_same_chunks_as_torch_on_1000_observations(exported, kind):
    policy, path, _ = exported[kind]
    onnx = OnnxChunkPolicy(path)
    obs = _observations(policy, 1000)
    ours, theirs = policy.predict_chunk(obs), onnx.predict_chunk(obs)
    assert theirs.shape == ours.shape == (1000, 8, 4) and theirs.dtype == np.float32
    assert np.max(np.abs(theirs - ours)) < 1e-5
    single = {k: (v[3] if not isinstance(v, dict) else {c: x[3] for c, x in v.items()})
              for k, v in obs.items()}  # fmt: skip
    np.testing.assert_allclose(onnx.predict_chunk(single), ours[3:4], atol=1e-5)
    for key, value in policy.action_stats.items():
        np.testing.assert_allclose(onnx.action_stats[key], value, rtol=1e-6)
    assert onnx.task == policy.task and onnx.chunk_size == 8
    assert onnx.cameras == tuple(policy.config.cameras)


def test_inside_the_wrapper_and_evaluate_success_as_torch(exported):
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    from oneact_gym.evaluation import evaluate_success

    policy, path, _ = exported["state"]
    onnx = OnnxChunkPolicy(path)
    results = [
        evaluate_success(TemporalEnsembleWrapper(p, mode="adaptive+reset"), "OneAct/Push-v0",
                         n_episodes=2, seed=200_000, max_steps=20)  # fmt: skip
        for p in (policy, onnx)
    ]
    a, b = results
    assert (a.successes, a.episode_lengths, a.resets_per_episode) == (
        b.successes, b.episode_lengths, b.resets_per_episode
    )


def test_cli_export_then_eval(exported, tmp_path):
    _, _, saved = exported["state"]
    out = tmp_path / "p.onnx"
    r = subprocess.run([*OG, "export", str(saved), str(out), "--format", "onnx"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().startswith(f"wrote {out} (ONNX opset 18, inputs state + scene")
    assert r.stderr.strip() == "" or "Adroit" in r.stderr  # no exporter chatter
    r = subprocess.run([*OG, "eval", str(out), "--episodes", "1", "--modes", "none",
                        "--max-steps", "5", "--out", str(tmp_path / "ev")],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "ONNX (onnxruntime) from" in r.stdout and "none:" in r.stdout
    # refusals, one line each: an existing OUT, a name without .onnx, a file not of ours
    for argv, text in (
        (["export", str(saved), str(out), "--format", "onnx"], "already exists"),
        (["export", str(saved), str(tmp_path / "p.bin"), "--format", "onnx"], "ends in .onnx"),
    ):
        r = subprocess.run([*OG, *argv], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert text in r.stderr
    (tmp_path / "bad.onnx").write_bytes(b"not a model")
    r = subprocess.run([*OG, "eval", str(tmp_path / "bad.onnx"), "--out", str(tmp_path / "e2")],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "not a readable ONNX model" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_an_onnx_file_without_our_metadata_is_refused(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])], "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
    )  # fmt: skip
    path = tmp_path / "foreign.onnx"
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    onnx.save(model, path)
    with pytest.raises(ValueError, match="without oneact-gym's metadata"):
        OnnxChunkPolicy(path)


def test_the_deploy_example_runs_an_onnx_policy(exported, tmp_path):
    _, path, _ = exported["state"]
    example = Path(__file__).parents[1] / "examples" / "deploy_franka_sim.py"
    r = subprocess.run(
        [sys.executable, str(example), "--policy", str(path), "--episodes", "1"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"ONNX policy {path} (state) on FrankaEnv (simulated backend" in r.stdout
