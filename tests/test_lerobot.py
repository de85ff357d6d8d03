"""LeRobot itself on our exports and our wrapper around LeRobot policies (the [lerobot] venv).

Exported state and camera datasets load in LeRobot's ``LeRobotDataset`` and match our episodes
frame for frame (images up to the video codec); a small ACT without a pretrained backbone,
trained a few steps by ``lerobot-train`` on an export, runs through ``LeRobotChunkPolicy`` in
``TemporalEnsembleWrapper`` and ``evaluate_success`` and the ``eval`` command.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("lerobot", reason="needs the [lerobot] extra (its own venv: .venv-lerobot)")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from oneact_gym.wrappers import DemoAugmentationEnv, TemporalEnsembleWrapper  # noqa: E402

import oneact_gym  # noqa: E402
from oneact_gym.data import list_episodes, read_episode  # noqa: E402
from oneact_gym.evaluation import evaluate_success  # noqa: E402
from oneact_gym.export.lerobot import export_lerobot  # noqa: E402
from oneact_gym.policies.lerobot_adapter import LeRobotChunkPolicy  # noqa: E402
from oneact_gym.tasks import TASKS  # noqa: E402


def _load(root: Path) -> LeRobotDataset:
    # torchcodec needs a system FFmpeg; PyAV (bundled in its wheel) decodes everywhere
    return LeRobotDataset("local/oneact_export", root=root, video_backend="pyav")


@pytest.fixture(scope="module")
def state_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("lr_state")
    aug = DemoAugmentationEnv(gym.make("OneAct/Push-v0"), oneact_gym.bundled_demo("push"))
    assert aug.generate(3, out, seed=2, progress_bar=False).n_episodes == 3
    aug.close()
    return out


def test_state_export_loads_in_lerobot_frame_for_frame(state_dataset, tmp_path):
    eps = [read_episode(p) for p in list_episodes(state_dataset)]
    ds = _load(export_lerobot(state_dataset, tmp_path / "lr"))
    assert (ds.num_episodes, len(ds), ds.fps) == (3, sum(len(e) for e in eps), 25)
    assert ds.meta.camera_keys == []
    i = 0
    for e, ep in enumerate(eps):
        for t in range(len(ep)):
            item = ds[i]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == t
            np.testing.assert_array_equal(item["observation.state"].numpy(), ep.qpos[t])
            np.testing.assert_array_equal(
                item["observation.environment_state"].numpy(), ep.scene[t]
            )
            np.testing.assert_array_equal(item["action"].numpy(), ep.action[t])
            assert item["task"] == TASKS["push"].description
            i += 1


def test_camera_export_loads_in_lerobot_images_up_to_codec(push_dataset, tmp_path):
    eps = [read_episode(p) for p in list_episodes(push_dataset)[:1]]  # the first episode
    ds = _load(export_lerobot(push_dataset, tmp_path / "lr"))
    cams = sorted(eps[0].images)
    assert sorted(ds.meta.camera_keys) == sorted(f"observation.images.{c}" for c in cams)
    i = 0
    for ep in eps:
        for t in range(len(ep)):
            item = ds[i]
            np.testing.assert_array_equal(item["action"].numpy(), ep.action[t])
            for cam in cams:
                img = item[f"observation.images.{cam}"].numpy()  # (3, H, W) in [0, 1]
                assert img.shape == (3, 32, 32)
                err = np.abs(img.transpose(1, 2, 0) * 255.0 - ep.images[cam][t]).mean()
                assert err < 6.0, (i, cam, err)  # lossy H.264, 4:2:0: close, not exact
            i += 1


@pytest.fixture(scope="module")
def trained_act(tmp_path_factory, push_dataset):
    """A tiny LeRobot ACT on a camera export: 4 ``lerobot-train`` steps, no pretrained weights."""
    base = tmp_path_factory.mktemp("lr_act")
    root = export_lerobot(push_dataset, base / "data")
    exe = shutil.which("lerobot-train", path=str(Path(sys.executable).parent))
    assert exe, "lerobot-train is not installed next to this Python"
    args = [
        exe,
        "--dataset.repo_id=local/oneact_export",
        f"--dataset.root={root}",
        "--dataset.video_backend=pyav",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--policy.chunk_size=10",
        "--policy.n_action_steps=10",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--batch_size=4",
        "--steps=4",
        "--save_freq=4",
        "--log_freq=2",
        "--eval_freq=0",
        "--num_workers=0",
        "--wandb.enable=false",
        "--seed=0",
        f"--output_dir={base / 'train'}",
    ]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return base / "train"


def test_lerobot_act_runs_in_our_wrapper(trained_act, push_dataset):
    policy = LeRobotChunkPolicy(trained_act)  # resolves checkpoints/last/pretrained_model
    assert policy.path.name == "pretrained_model"
    assert sorted(policy.cameras) == ["iso", "wrist"] and policy.uses_scene
    assert policy.env_kwargs() == {"obs_mode": "both", "image_size": 32}
    actions = np.concatenate([read_episode(p).action for p in list_episodes(push_dataset)])
    np.testing.assert_allclose(policy.action_stats["mean"], actions.mean(0), rtol=1e-5)

    env = gym.make("OneAct/Push-v0", obs_mode="both", image_size=32)
    obs, _ = env.reset(seed=5)
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (10, 4) and chunk.dtype == np.float32 and np.all(np.isfinite(chunk))
    # the same chunk as LeRobot's own pipeline: preprocess -> select_action -> postprocess
    import torch

    policy.policy.reset()
    with torch.inference_mode():
        first = policy.postprocessor(
            policy.policy.select_action(
                policy.preprocessor(
                    policy.to_batch(
                        {
                            "state": obs["state"][None],
                            "scene": obs["scene"][None],
                            "pixels": {c: v[None] for c, v in obs["pixels"].items()},
                        }
                    )
                )
            )
        )
    np.testing.assert_allclose(first.numpy()[0], chunk[0], rtol=1e-5, atol=1e-6)
    env.close()

    for mode in ("none", "adaptive+reset"):
        result = evaluate_success(
            TemporalEnsembleWrapper(policy, mode=mode),
            "OneAct/Push-v0",
            2,
            n_envs=2,
            seed=200_000,
            max_steps=12,
            env_kwargs=policy.env_kwargs(),
        )
        assert result.n_episodes == 2 and result.mean_episode_length == 12


def test_eval_command_takes_a_lerobot_policy(trained_act, tmp_path):
    args = [
        sys.executable,
        "-m",
        "oneact_gym",
        "eval",
        str(trained_act),
        "--task",
        "push",
        "--out",
        str(tmp_path / "eval"),
        "--episodes",
        "2",
        "--envs",
        "2",
        "--max-steps",
        "8",
        "--modes",
        "none,fixed",
    ]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "LeRobot act" in proc.stdout and "over 2 episodes" in proc.stdout
    assert (tmp_path / "eval" / "none.json").is_file() and (
        tmp_path / "eval" / "fixed.json"
    ).is_file()
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.stdout.count("(cached)") == 2


def test_bench_takes_a_lerobot_policy(trained_act, tmp_path, capsys):
    from oneact_gym.cli import main

    base = ["bench", "--no-grid", "--policy", f"lr={trained_act}", "--episodes", "2", "--envs",
            "2", "--max-steps", "8", "--device", "cpu", "--no-progress", "--variants",
            "plain_chunking,baseline_fixed_k", "--out", str(tmp_path / "bench")]  # fmt: skip
    assert main([*base, "--tasks", "push"]) == 0
    assert "| lr | LeRobot act |" in capsys.readouterr().out
    cells = tmp_path / "bench" / "policies" / "lr" / "push"
    assert {p.name for p in cells.iterdir()} == {"plain_chunking.json", "baseline_fixed_k.json"}
    # a push policy reads push's scene vector (2 bodies): stack's (4 bodies) is refused
    assert main([*base, "--tasks", "stack"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not trained on 'stack'" in err and len(err.splitlines()) == 1, err
