"""The command line: summaries, one-line errors, validate."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py


def _cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_help_lists_commands():
    r = _cli("--help")
    assert r.returncode == 0
    for cmd in ("augment", "validate"):
        assert cmd in r.stdout


def test_augment_summary_line(tmp_path):
    r = _cli("augment", "--task", "push", "--demos", "2", "--out", str(tmp_path), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "2 episodes in" in r.stdout and "acceptance" in r.stdout
    r = _cli("validate", str(tmp_path))
    assert r.returncode == 0 and "ok: 2 valid episodes" in r.stdout


def test_bad_demo_file_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "demo.json"
    bad.write_text(json.dumps({"format": "oneact-gym-demo", "version": 1, "task": "push"}))
    r = _cli(
        "augment",
        "--task",
        "push",
        "--demos",
        "2",
        "--out",
        str(tmp_path / "o"),
        "--demo",
        str(bad),
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "demo.json" in r.stderr
    r = _cli(
        "augment",
        "--task",
        "push",
        "--out",
        str(tmp_path / "o"),
        "--demo",
        str(tmp_path / "none.json"),
    )
    assert r.returncode == 2 and "no such file" in r.stderr
    r = _cli(
        "augment",
        "--task",
        "stack",
        "--demos",
        "1",
        "--out",
        str(tmp_path / "o2"),
        "--demo",
        "oneact_gym/demos/push.json",
    )
    assert r.returncode == 2 and "task" in r.stderr


def test_bad_arguments_exit_nonzero():
    r = _cli("augment", "--task", "fold", "--out", "x")
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = _cli("augment", "--task", "push", "--demos", "0", "--out", "x")
    assert r.returncode == 2


def test_validate_names_the_broken_file(push_dataset, tmp_path):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(push_dataset, ds)
    with h5py.File(ds / "episode_3.hdf5", "a") as f:
        del f["action"]
    r = _cli("validate", str(ds))
    assert r.returncode == 1
    assert "episode_3.hdf5" in r.stderr and "/action" in r.stderr
    (ds / "episode_2.hdf5").write_bytes(b"not hdf5")
    r = _cli("validate", str(ds))
    assert r.returncode == 1 and "episode_2.hdf5" in r.stderr
    r = _cli("validate", str(tmp_path / "nothing"))
    assert r.returncode == 1 and "meta.json" in r.stderr
