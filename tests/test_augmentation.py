"""DemoAugmentationEnv: the plan, generate, determinism across workers, crash-safe resume,
the task-env protocol, worker start-up failures, checksummed episodes."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym
from oneact_gym.augment import ReplayPool, ReplayWorkerError, attempt_seed, check_dataset_matches
from oneact_gym.data import (
    CHECKSUM_ATTR,
    DatasetError,
    read_episode,
    read_meta,
    validate_dataset,
)
from oneact_gym.envs.protocol import TaskEnvError

_README = Path(__file__).parents[1] / "README.md"


def _aug(task="push", env_id="OneAct/Push-v0", **kw):
    return DemoAugmentationEnv(gym.make(env_id, **kw), oneact_gym.bundled_demo(task))


def test_plan_starts_at_the_hand_and_is_exposed_as_expert():
    aug = _aug()
    obs, info = aug.reset(seed=3)
    plan = info["plan"]
    assert plan.shape == (50, 4)
    np.testing.assert_allclose(plan[0, :3], obs["state"][:3], atol=2e-3)
    np.testing.assert_array_equal(info["expert_action"], plan[0])
    _, _, _, _, info = aug.step(plan[0])
    np.testing.assert_array_equal(info["expert_action"], plan[1])
    # the plan's end holds the last point (end_wait_portion of the replay)
    np.testing.assert_array_equal(plan[-1], plan[-5])
    aug.close()


@pytest.mark.parametrize(
    ("task", "env_id"),
    [
        ("push", "OneAct/Push-v0"),
        ("pick_and_place", "OneAct/PickAndPlace-v0"),
        ("stack", "OneAct/Stack-v0"),
    ],
)
def test_replay_solves_most_scenes(task, env_id):
    aug = _aug(task, env_id)
    ok = [aug.replay(seed)[0] for seed in range(6)]
    assert sum(ok) >= 4, ok
    aug.close()


def test_generate_writes_valid_act_style_episodes(push_dataset):
    n, problem = validate_dataset(push_dataset)
    assert (n, problem) == (6, None)
    meta = read_meta(push_dataset)
    assert meta["task"] == "push" and meta["cameras"] == ["wrist", "iso"]
    assert meta["n_episodes"] == 6 and meta["attempts"] >= 6
    ep = read_episode(push_dataset / "episode_0.hdf5")
    assert ep.qpos.shape == (50, 4) and ep.action.shape == (50, 4) and ep.scene.shape == (50, 6)
    assert ep.images["wrist"].shape == (50, 32, 32, 3)
    assert ep.attrs["success"] and ep.attrs["final_error_m"] < 0.02
    assert ep.attrs["demo_hash"] == oneact_gym.bundled_demo("push").hash()


def test_accepted_set_does_not_depend_on_workers(tmp_path):
    aug = _aug(obs_mode="state")
    r1 = aug.generate(4, tmp_path / "w1", seed=5, workers=1, progress_bar=False)
    r2 = aug.generate(4, tmp_path / "w2", seed=5, workers=2, progress_bar=False)
    assert r1.n_episodes == r2.n_episodes == 4
    for i in range(4):
        a = read_episode(tmp_path / "w1" / f"episode_{i}.hdf5")
        b = read_episode(tmp_path / "w2" / f"episode_{i}.hdf5")
        assert a.attrs["seed"] == b.attrs["seed"]
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.qpos, b.qpos)
    aug.close()


def test_rerun_tops_up_and_rejects_other_settings(tmp_path):
    aug = _aug(obs_mode="state")
    aug.generate(2, tmp_path, seed=1, progress_bar=False)
    report = aug.generate(3, tmp_path, seed=1, progress_bar=False)
    assert report.resumed_from == 2 and report.n_episodes == 3
    assert validate_dataset(tmp_path) == (3, None)
    with pytest.raises(DatasetError, match="seed"):
        aug.generate(4, tmp_path, seed=2, progress_bar=False)
    aug.close()


def test_demo_task_must_match_env():
    with pytest.raises(ValueError, match="task"):
        DemoAugmentationEnv(gym.make("OneAct/Stack-v0"), oneact_gym.bundled_demo("push"))


def test_killed_run_resumes_to_exactly_n(tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "oneact_gym.cli", "augment", "--task", "push", "--demos", "5"]
    cmd += ["--out", str(out), "--obs", "both", "--image-size", "32", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (out / "episode_1.hdf5").exists():
        assert proc.poll() is None, "augment finished before it could be killed"
        assert time.time() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before, problem = validate_dataset(out)
    assert problem is None or "n_episodes" in problem or n_before >= 2
    assert 2 <= n_before < 5
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert validate_dataset(out) == (5, None)
    assert not list(out.glob(".episode_*"))
    # identical to an uninterrupted run
    ref = tmp_path / "ref"
    aug = _aug(obs_mode="both", image_size=32)
    aug.generate(5, ref, seed=0, progress_bar=False)
    for i in range(5):
        a, b = read_episode(out / f"episode_{i}.hdf5"), read_episode(ref / f"episode_{i}.hdf5")
        assert a.attrs["attempt"] == b.attrs["attempt"]
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.images["iso"], b.images["iso"])
    aug.close()


# ---------------------------------------------------------------------- the task-env protocol
def test_a_non_task_env_is_refused_with_one_line_per_missing_piece():
    with pytest.raises(TaskEnvError) as info:
        DemoAugmentationEnv(gym.make("CartPole-v1"), oneact_gym.bundled_demo("push"))
    lines = str(info.value).splitlines()
    for piece in ("task_spec", "control_period_s", "body_positions", "goal_distances"):
        assert sum(piece in line for line in lines) == 1, (piece, lines)


def test_the_wrapped_env_is_not_changed_and_a_replay_runs_its_whole_plan():
    demo = oneact_gym.bundled_demo("push")
    env = gym.make("OneAct/Push-v0", terminate_on_success=True)
    aug = DemoAugmentationEnv(env, demo)
    assert env.unwrapped.terminate_on_success is True
    seed = attempt_seed(0, 0)
    _, info = aug.reset(seed=seed)
    terminated = [aug.step(a)[2] for a in info["plan"]]
    assert any(terminated[:-1])  # success before the plan's end: the env said terminated
    ok, _, episode = aug.replay(seed)
    assert ok and len(episode) == aug.replay_steps
    assert env.unwrapped.terminate_on_success is True
    off = DemoAugmentationEnv(gym.make("OneAct/Push-v0", terminate_on_success=False), demo)
    _, _, ref = off.replay(seed)
    np.testing.assert_array_equal(episode.qpos, ref.qpos)
    np.testing.assert_array_equal(episode.action, ref.action)
    aug.close()
    off.close()


def test_workers_need_an_env_that_gym_make_can_rebuild(tmp_path):
    from oneact_gym.envs.panda import OneActTaskEnv

    demo = oneact_gym.bundled_demo("push")
    aug = DemoAugmentationEnv(OneActTaskEnv(task="push"), demo)
    with pytest.raises(ValueError, match=r"gym\.make"):
        aug.generate(2, tmp_path / "a", workers=2, progress_bar=False)
    aug.close()

    class Plain(gym.Wrapper):  # records no constructor arguments
        pass

    aug = DemoAugmentationEnv(Plain(gym.make("OneAct/Push-v0")), demo)
    with pytest.raises(ValueError, match="RecordConstructorArgs"):
        aug.generate(2, tmp_path / "b", workers=2, progress_bar=False)
    aug.close()
    assert not any(tmp_path.iterdir())  # refused before any file was written


# ---------------------------------------------------------------------- worker processes
def test_a_worker_that_cannot_start_is_reported_and_not_restarted():
    from gymnasium.envs.registration import EnvSpec

    bad = EnvSpec(
        id="OneActBad-v0", entry_point="oneact_gym.envs.panda:OneActTaskEnv", kwargs={"task": "x"}
    )
    with ReplayPool(bad, 2) as pool, pytest.raises(ReplayWorkerError, match="unknown task 'x'"):
        list(pool.imap([(0, 1), (1, 2)]))
    dies = EnvSpec(id="OneActDies-v0", entry_point="os:_exit", kwargs={"status": 3})
    t0 = time.perf_counter()
    with ReplayPool(dies, 2) as pool, pytest.raises(ReplayWorkerError) as info:
        list(pool.imap([(0, 1), (1, 2)]))
    assert time.perf_counter() - t0 < 60
    message = str(info.value)
    assert "exited (code 3) while starting" in message and "\n" not in message
    assert 'if __name__ == "__main__":' in message


def test_an_unguarded_script_with_workers_fails_fast_naming_the_fix(tmp_path):
    # the README's Quick tour as users first saved it: no `if __name__ == "__main__":`
    script = textwrap.dedent(
        """
        import gymnasium as gym
        import oneact_gym
        from oneact_gym.wrappers import DemoAugmentationEnv

        env = gym.make("OneAct/Push-v0", obs_mode="both", image_size=32)
        aug = DemoAugmentationEnv(env, oneact_gym.bundled_demo("push"))
        report = aug.generate(3, "data/push", seed=0, workers=2, progress_bar=False)
        print(report.summary())
        """
    )
    (tmp_path / "tour.py").write_text(script)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "tour.py"], cwd=tmp_path, capture_output=True, text=True, timeout=180
    )
    assert done.returncode != 0
    assert time.perf_counter() - t0 < 120  # it used to respawn crashing workers forever
    errors = [line for line in done.stderr.splitlines() if "ReplayWorkerError:" in line]
    assert len(errors) == 1, done.stderr
    assert 'if __name__ == "__main__":' in errors[0] and "workers=1" in errors[0]
    assert not list(tmp_path.glob("data/push/episode_*.hdf5"))


def _quick_tour() -> str:
    # (a <!-- docs: ... --> marker may sit above the block: docs/scripts/code_blocks.py)
    pattern = r"## Quick tour\n\n(?:<!--[^\n]*-->\n)?```python\n(.*?)```"
    match = re.search(pattern, _README.read_text(), re.S)
    assert match, "README.md has no Quick tour python block"
    return match.group(1)


def test_readme_quick_tour_runs_as_a_script_with_two_workers(tmp_path):
    code = _quick_tour()
    assert 'if __name__ == "__main__":' in code and "workers=2" in code
    # the same script, smaller: 3 episodes of 32 px instead of 50 of 96 px
    small = code.replace("generate(50,", "generate(3,").replace("image_size=96", "image_size=32")
    assert small != code
    (tmp_path / "tour.py").write_text(small)
    done = subprocess.run(
        [sys.executable, "tour.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "3 episodes in data/push" in done.stdout
    assert validate_dataset(tmp_path / "data" / "push") == (3, None)


@pytest.mark.slow
def test_readme_quick_tour_runs_verbatim(tmp_path):
    """The Quick tour exactly as printed: 50 episodes at 96 px, 2 workers (~1-2 min)."""
    (tmp_path / "tour.py").write_text(_quick_tour())
    done = subprocess.run(
        [sys.executable, "tour.py"], cwd=tmp_path, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr
    assert validate_dataset(tmp_path / "data" / "push") == (50, None)


# ---------------------------------------------------------------------- damaged folders
def test_rerun_repairs_a_truncated_episode_in_one_go(tmp_path):
    aug = _aug(obs_mode="state")
    aug.generate(3, tmp_path, seed=2, progress_bar=False)
    before = [read_episode(tmp_path / f"episode_{i}.hdf5") for i in range(3)]
    broken = tmp_path / "episode_1.hdf5"
    broken.write_bytes(broken.read_bytes()[: broken.stat().st_size // 2])  # a full disk
    n, problem = validate_dataset(tmp_path)
    assert n == 1 and str(broken) in problem
    report = aug.generate(3, tmp_path, seed=2, progress_bar=False)
    assert (report.resumed_from, report.n_episodes) == (1, 3)
    assert validate_dataset(tmp_path) == (3, None)
    for i, ref in enumerate(before):
        ep = read_episode(tmp_path / f"episode_{i}.hdf5")
        np.testing.assert_array_equal(ep.action, ref.action)
        np.testing.assert_array_equal(ep.qpos, ref.qpos)
        assert ep.attrs == ref.attrs
    aug.close()


def _zero(path: Path, offset: int, n: int = 512) -> None:
    data = bytearray(path.read_bytes())
    data[offset : offset + n] = bytes(n)
    path.write_bytes(bytes(data))


def test_zeroed_bytes_inside_an_episode_are_reported_and_repaired(tmp_path):
    aug = _aug(obs_mode="state")
    aug.generate(2, tmp_path, seed=1, progress_bar=False)
    path = tmp_path / "episode_1.hdf5"
    ref = read_episode(path)
    with h5py.File(path, "r") as f:
        offset = f["action"].id.get_offset()
    _zero(path, offset)
    n, problem = validate_dataset(tmp_path)
    assert n == 1 and problem.startswith(f"{path}: checksum mismatch in /action")
    with pytest.raises(DatasetError, match="checksum mismatch"):
        read_episode(path)
    aug.generate(2, tmp_path, seed=1, progress_bar=False)  # one rerun redoes the episode
    assert validate_dataset(tmp_path) == (2, None)
    np.testing.assert_array_equal(read_episode(path).action, ref.action)
    aug.close()


def test_every_dataset_of_a_camera_episode_is_checked(tmp_path, push_dataset):
    src = push_dataset / "episode_0.hdf5"
    with h5py.File(src, "r") as f:
        names: list[str] = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        offsets = {}
        for n in names:
            d = f[n].id
            offsets[n] = d.get_offset() if f[n].chunks is None else d.get_chunk_info(0).byte_offset
    assert {"observations/images/wrist", "observations/images/iso", "action"} <= set(offsets)
    for name, offset in offsets.items():
        path = tmp_path / f"{name.replace('/', '_')}.hdf5"
        path.write_bytes(src.read_bytes())
        _zero(path, offset)
        with pytest.raises(DatasetError, match=re.escape(str(path))):
            read_episode(path)


def test_damaged_metadata_is_a_dataset_error_not_a_traceback(tmp_path, push_dataset):
    src = push_dataset / "episode_1.hdf5"
    ref = read_episode(src)
    with h5py.File(src, "r") as f:
        first_data = f["observations/qpos"].id.get_offset()
    for offset in range(0, first_data, 256):  # superblock, root group, its heap and B-tree
        path = tmp_path / f"at_{offset}.hdf5"
        path.write_bytes(src.read_bytes())
        _zero(path, offset)
        try:
            ep = read_episode(path)
        except DatasetError:
            continue
        np.testing.assert_array_equal(ep.action, ref.action)  # untouched bytes, same episode
        assert ep.attrs == ref.attrs


def test_episodes_written_before_checksums_still_load(tmp_path):
    aug = _aug(obs_mode="state")
    aug.generate(1, tmp_path, seed=0, progress_bar=False)
    path = tmp_path / "episode_0.hdf5"
    with h5py.File(path, "a") as f:
        assert CHECKSUM_ATTR in f.attrs
        del f.attrs[CHECKSUM_ATTR]
    assert CHECKSUM_ATTR not in read_episode(path).attrs
    assert validate_dataset(tmp_path) == (1, None)
    aug.close()


def test_check_dataset_matches_names_the_difference_and_changes_nothing(tmp_path):
    aug = _aug(obs_mode="state")
    out = tmp_path / "ds"
    aug.generate(1, out, seed=0, progress_bar=False)
    meta = aug.dataset_meta(0)
    listing = sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir())
    check_dataset_matches(out, meta)
    check_dataset_matches(tmp_path / "new", meta)  # a missing folder matches anything
    with pytest.raises(DatasetError, match="obs_mode='state', this run has 'both'"):
        check_dataset_matches(out, {**meta, "obs_mode": "both"})
    with pytest.raises(DatasetError, match="seed"):
        check_dataset_matches(out, aug.dataset_meta(5))
    assert sorted((p.name, p.stat().st_mtime_ns) for p in out.iterdir()) == listing
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(DatasetError, match="is a file"):
        check_dataset_matches(tmp_path / "file", meta)
    aug.close()
