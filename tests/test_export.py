"""oneact-gym export: robomimic HDF5 read back with h5py; LeRobotDataset v3.0 read back with
pyarrow (parquet) and PyAV (mp4), on a real state dataset and a real camera dataset."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import h5py
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.data import list_episodes, read_episode
from oneact_gym.export.robomimic import GYM_ENV_TYPE, export_robomimic
from oneact_gym.export.source import ACTION_NAMES, STATE_NAMES, scene_names
from oneact_gym.tasks import TASKS


@pytest.fixture(scope="module")
def state_dataset(tmp_path_factory):
    """Three accepted push episodes, state only."""
    out = tmp_path_factory.mktemp("push_state")
    aug = DemoAugmentationEnv(gym.make("OneAct/Push-v0"), oneact_gym.bundled_demo("push"))
    assert aug.generate(3, out, seed=1, progress_bar=False).n_episodes == 3
    aug.close()
    return out


def _episodes(directory):
    return [read_episode(p) for p in list_episodes(directory)]


# ------------------------------------------------------------------------------- robomimic
def test_robomimic_layout_state(state_dataset, tmp_path):
    out = export_robomimic(state_dataset, tmp_path / "push.hdf5", valid_fraction=0.34)
    eps = _episodes(state_dataset)
    with h5py.File(out, "r") as f:
        data = f["data"]
        assert sorted(data) == [f"demo_{i}" for i in range(len(eps))]
        assert int(data.attrs["total"]) == sum(len(e) for e in eps)
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "OneAct/Push-v0" and env_args["type"] == GYM_ENV_TYPE
        assert env_args["env_kwargs"] == {"obs_mode": "state"}
        assert env_args["oneact_gym"]["scene_names"] == list(scene_names(TASKS["push"]))
        for i, ep in enumerate(eps):
            demo = data[f"demo_{i}"]
            t = len(ep)
            assert int(demo.attrs["num_samples"]) == t
            np.testing.assert_array_equal(demo["obs/state"][()], ep.qpos)
            np.testing.assert_array_equal(demo["obs/scene"][()], ep.scene)
            np.testing.assert_array_equal(demo["next_obs/state"][: t - 1], ep.qpos[1:])
            np.testing.assert_array_equal(demo["next_obs/state"][t - 1], ep.qpos[t - 1])
            np.testing.assert_array_equal(demo["actions"][()], ep.action)
            assert demo["states"].shape == (t, 4 + ep.scene.shape[1])
            assert demo["rewards"][()].tolist() == [0.0] * (t - 1) + [1.0]
            assert demo["dones"][()].tolist() == [0] * (t - 1) + [1]
        train = [n.decode() for n in f["mask/train"][()]]
        valid = [n.decode() for n in f["mask/valid"][()]]
        # every 3rd demo (round(1 / 0.34) = 3) is a validation demo
        assert valid == ["demo_2"] and train == ["demo_0", "demo_1"]


def test_robomimic_camera_images(push_dataset, tmp_path):
    out = export_robomimic(push_dataset, tmp_path / "cams.hdf5")
    ep = read_episode(list_episodes(push_dataset)[1])
    with h5py.File(out, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["env_kwargs"]["image_size"] == 32
        for cam in env_args["env_kwargs"]["cameras"]:
            np.testing.assert_array_equal(f[f"data/demo_1/obs/{cam}_image"][()], ep.images[cam])
        assert len(f["mask/train"]) + len(f["mask/valid"]) == len(f["data"])


def test_export_refuses_existing_out_and_bad_data(state_dataset, tmp_path):
    (tmp_path / "taken.hdf5").write_text("x")
    with pytest.raises(FileExistsError, match="already exists"):
        export_robomimic(state_dataset, tmp_path / "taken.hdf5")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "oneact_gym",
            "export",
            str(tmp_path / "nope"),
            str(tmp_path / "o"),
            "--format",
            "robomimic",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "does not exist" in proc.stderr


# ------------------------------------------------------------------------------- LeRobot
def _lerobot_deps():
    pa = pytest.importorskip("pyarrow", reason="needs the [export] extra (pyarrow)")
    av = pytest.importorskip(
        "av", reason='needs the [export] extra (PyAV): pip install ".[export]"'
    )
    import pyarrow.parquet as pq

    return pa, pq, av


def test_lerobot_state_export_reads_back(state_dataset, tmp_path):
    _, pq, _ = _lerobot_deps()
    out = tmp_path / "lerobot_state"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "oneact_gym",
            "export",
            str(state_dataset),
            str(out),
            "--format",
            "lerobot",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    eps = _episodes(state_dataset)
    n = sum(len(e) for e in eps)
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 25
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, n, 1)
    feats = info["features"]
    assert feats["observation.state"]["names"] == list(STATE_NAMES)
    assert feats["action"]["names"] == list(ACTION_NAMES)
    assert feats["observation.environment_state"]["names"] == list(scene_names(TASKS["push"]))
    assert info["video_path"] is None and not (out / "videos").exists()

    frames = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    np.testing.assert_array_equal(
        np.asarray(frames["observation.state"], np.float32), np.concatenate([e.qpos for e in eps])
    )
    np.testing.assert_array_equal(
        np.asarray(frames["action"], np.float32), np.concatenate([e.action for e in eps])
    )
    np.testing.assert_array_equal(
        np.asarray(frames["observation.environment_state"], np.float32),
        np.concatenate([e.scene for e in eps]),
    )
    assert frames["index"] == list(range(n))
    assert frames["frame_index"][: len(eps[0])] == list(range(len(eps[0])))
    np.testing.assert_allclose(frames["timestamp"][1], 1 / 25, rtol=1e-6)

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    starts = np.cumsum([0] + [len(e) for e in eps])
    for i, row in enumerate(episodes):
        assert row["episode_index"] == i and row["length"] == len(eps[i])
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (starts[i], starts[i + 1])
        assert row["tasks"] == [TASKS["push"].description]
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
    assert tasks["__index_level_0__"] == [TASKS["push"].description] and tasks["task_index"] == [0]

    stats = json.loads((out / "meta/stats.json").read_text())
    actions = np.concatenate([e.action for e in eps]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0), rtol=1e-9)
    np.testing.assert_allclose(stats["action"]["q50"], np.median(actions, 0), rtol=1e-9)
    assert stats["action"]["count"] == [n]


def test_lerobot_camera_export_video_matches(push_dataset, tmp_path):
    _, pq, av = _lerobot_deps()
    from oneact_gym.export.lerobot import export_lerobot

    out = export_lerobot(push_dataset, tmp_path / "lerobot_cams")
    eps = _episodes(push_dataset)
    info = json.loads((out / "meta/info.json").read_text())
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    cams = sorted(eps[0].images)
    assert cams
    for cam in cams:
        key = f"observation.images.{cam}"
        assert info["features"][key]["shape"] == [32, 32, 3]
        assert info["features"][key]["info"]["video.fps"] == 25
        with av.open(str(out / f"videos/{key}/chunk-000/file-000.mp4")) as container:
            decoded = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
        expected = np.concatenate([e.images[cam] for e in eps])
        assert decoded.shape == expected.shape  # every frame, no frame dropped or repeated
        err = np.abs(decoded.astype(np.int16) - expected.astype(np.int16))
        # lossy H.264 at crf 10 with 4:2:0 chroma on 32 px images: close, not exact
        assert err.mean() < 4.0, err.mean()
        # each episode's time range in the video starts at its first frame
        starts = np.cumsum([0] + [len(e) for e in eps])
        for i, row in enumerate(episodes):
            assert round(row[f"videos/{key}/from_timestamp"] * 25) == starts[i]
            assert round(row[f"videos/{key}/to_timestamp"] * 25) == starts[i + 1]
        stats = json.loads((out / "meta/stats.json").read_text())[key]
        assert np.asarray(stats["mean"]).shape == (3, 1, 1)
        np.testing.assert_allclose(
            np.asarray(stats["mean"]).ravel(), expected.reshape(-1, 3).mean(0) / 255, rtol=1e-9
        )
