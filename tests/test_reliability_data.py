"""Issue 25 (items 1, 4, half of 10): resume deletes only proven damage, a full disk is one line
and leaves a folder that is valid or resumes, legal long names work, killed writers' temporary
files go on the next successful run. Real processes, a real small tmpfs, real ``kill -9``."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from oneact_gym._io import atomic_write, stale_temps, temp_prefix
from oneact_gym.data.episodes import Episode, read_episode, validate_dataset, write_episode

AUGMENT = ["augment", "--task", "push", "--no-progress"]
TINY = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
PAGE = 4096


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "oneact_gym.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _err_lines(r: subprocess.CompletedProcess) -> list[str]:
    return [line for line in r.stderr.splitlines() if line.strip()]


def _one_line_error(r: subprocess.CompletedProcess) -> str:
    lines = _err_lines(r)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert ": error: " in lines[0]
    return lines[0]


def _sha(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.iterdir())
        if p.is_file()
    }


def _episodes_sha(folder: Path) -> dict[str, str]:
    return {k: v for k, v in _sha(folder).items() if k.startswith("episode_")}


@pytest.fixture(scope="module")
def four(tmp_path_factory) -> Path:
    """`augment --task push --demos 4` as the CLI writes it (state episodes)."""
    out = tmp_path_factory.mktemp("four") / "D"
    r = _cli(*AUGMENT, "--demos", "4", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def six(tmp_path_factory) -> Path:
    """The reference six-episode dataset (what any resumed run must end with)."""
    out = tmp_path_factory.mktemp("six") / "D"
    r = _cli(*AUGMENT, "--demos", "6", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture()
def tmpfs(tmp_path):
    """A real 256 KiB tmpfs (unmounted afterwards); skipped where mounting is not allowed."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(mnt: Path, pages: int) -> Path:
    fill = mnt / "fill"
    fill.write_bytes(b"\0" * (pages * PAGE))
    return fill


# ---------------------------------------------------------------------- item 1: resume
def test_resume_of_a_locked_episode_is_one_line_and_deletes_nothing(four, tmp_path):
    d = shutil.copytree(four, tmp_path / "D")
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import h5py,sys,time; f=h5py.File(sys.argv[1],'a'); print('ready',flush=True); "
            "time.sleep(60)",
            str(d / "episode_1.hdf5"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "ready"
        before = _sha(d)  # as the holder's open left it (HDF5 marks a file open for writing)
        r = _cli(*AUGMENT, "--demos", "4", "--out", str(d))
        after = _sha(d)
    finally:
        holder.kill()
        holder.wait()
    line = _one_line_error(r)
    assert "episode_1.hdf5: cannot be opened now" in line and "nothing was changed" in line
    assert after == before  # every episode and meta.json untouched
    assert set(before) == {"meta.json", *(f"episode_{i}.hdf5" for i in range(4))}


def test_resume_of_an_unreadable_episode_deletes_nothing(four, tmp_path):
    """A real EACCES: root without CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH, a file of mode 0."""
    if shutil.which("setpriv") is None:
        pytest.skip("needs setpriv (util-linux) to drop root's file-permission override")
    d = shutil.copytree(four, tmp_path / "D")
    os.chmod(d / "episode_2.hdf5", 0)
    before = _sha(d)
    drop = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    r = subprocess.run(
        [*drop, sys.executable, "-m", "oneact_gym.cli", *AUGMENT, "--demos", "4", "--out", str(d)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if "setpriv:" in r.stderr:
        pytest.skip(f"setpriv cannot drop capabilities here: {r.stderr.strip()}")
    line = _one_line_error(r)
    assert "episode_2.hdf5: cannot be opened now: permission denied" in line, line
    assert _sha(d) == before


def test_resume_refuses_a_newer_format_and_rewrites_nothing(four, tmp_path):
    d = shutil.copytree(four, tmp_path / "D")
    for i in range(4):  # what a newer oneact-gym would write: valid checksums, version 2
        ep = read_episode(d / f"episode_{i}.hdf5")
        write_episode(d, i, Episode(ep.qpos, ep.action, ep.scene, attrs={**ep.attrs, "version": 2}))
    before = _sha(d)
    r = _cli(*AUGMENT, "--demos", "4", "--out", str(d))
    line = _one_line_error(r)
    assert "episode_0.hdf5: written by a newer oneact-gym (format 2" in line and "upgrade" in line
    assert _sha(d) == before
    with h5py.File(d / "episode_3.hdf5") as f:
        assert int(f.attrs["version"]) == 2


@pytest.mark.parametrize("damage", ["checksum", "truncated"])
def test_resume_repairs_only_proven_damage_and_says_what_it_removes(damage, four, tmp_path):
    d = shutil.copytree(four, tmp_path / "D")
    before = _episodes_sha(d)
    ep1 = d / "episode_1.hdf5"
    if damage == "checksum":
        with h5py.File(ep1, "r+") as f:
            f["action"][0, 0] += 1.0
    else:
        ep1.write_bytes(ep1.read_bytes()[:3000])
    r = _cli(*AUGMENT, "--demos", "4", "--out", str(d))
    assert r.returncode == 0, r.stderr
    lines = _err_lines(r)
    assert len(lines) == 3, r.stderr  # episodes 1, 2 and 3: one line each
    why = "checksum mismatch in /action" if damage == "checksum" else "not a readable HDF5"
    assert f"removed {ep1}: damaged (" in lines[0] and why in lines[0]
    assert "follows the damaged episode_1.hdf5" in lines[1] and "episode_2.hdf5" in lines[1]
    assert "episodes in" in r.stdout  # the summary still ends the run
    assert _episodes_sha(d) == before  # made again, identically
    assert validate_dataset(d) == (4, None)


# ---------------------------------------------------------------------- item 4: a full disk
def test_augment_onto_a_full_disk_leaves_a_valid_folder_that_resumes(six, tmpfs):
    hit_meta = False
    for pages in (56, 57):  # 57: the disk fills between an episode and meta.json
        for p in tmpfs.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        fill = _fill(tmpfs, pages)
        out = tmpfs / "D"
        r = _cli(*AUGMENT, "--demos", "6", "--out", str(out))
        line = _one_line_error(r)
        assert f"No space left on device ({tmpfs} is full)" in line, line
        hit_meta |= "meta.json" in line
        n, problem = validate_dataset(out)
        assert problem is None and n >= 1, problem  # valid as it stands, no rerun needed
        assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
        fill.unlink()
        r = _cli(*AUGMENT, "--demos", "6", "--out", str(out))
        assert r.returncode == 0, r.stderr
        assert _episodes_sha(out) == _episodes_sha(six)
    assert hit_meta


@pytest.mark.parametrize("fmt", ["robomimic", "lerobot"])
def test_export_onto_a_full_disk_is_one_line_and_leaves_nothing(fmt, four, tmpfs, tmp_path):
    if fmt == "lerobot":
        pytest.importorskip("pyarrow")
        pytest.importorskip("av")
    before = _sha(four)
    fill = _fill(tmpfs, 60)
    out = tmpfs / ("x.hdf5" if fmt == "robomimic" else "L")
    r = _cli("export", str(four), str(out), "--format", fmt)
    assert r.returncode != -signal.SIGSEGV and r.returncode != 139
    line = _one_line_error(r)
    assert "No space left on device" in line and str(tmpfs) in line and str(out) in line
    assert sorted(p.name for p in tmpfs.iterdir()) == ["fill"]  # no half file, no temporary
    fill.unlink()
    r = _cli("export", str(four), str(out), "--format", fmt)
    assert r.returncode == 0, r.stderr
    if fmt == "robomimic":  # the same bytes as an export onto a roomy disk
        ref = tmp_path / "ref.hdf5"
        assert _cli("export", str(four), str(ref), "--format", fmt).returncode == 0
        assert (
            hashlib.sha256(out.read_bytes()).digest() == hashlib.sha256(ref.read_bytes()).digest()
        )
    assert _sha(four) == before


def test_train_onto_a_full_disk_is_one_line(tmp_path, tmpfs):
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    before = _sha(data)
    out = tmpfs / "M"
    args = ["--steps", "2", "--no-progress", "--no-tensorboard", *TINY]
    r = _cli("train", "--data", str(data), "--out", str(out), *args)
    line = _one_line_error(r)
    assert f"No space left on device ({tmpfs} is full)" in line, line
    assert "inline_container" not in line and ".pt" in line
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    assert _sha(data) == before


# ---------------------------------------------------------------------- item 10: names, leftovers
def test_a_legal_250_byte_name_works_and_its_temporary_name_fits(four, tmp_path):
    name = "r" * 245 + ".hdf5"
    assert len(name.encode()) == 250
    r = _cli("export", str(four), str(tmp_path / name), "--format", "robomimic")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / name).is_file()
    for long in ("é" * 125 + ".json", "x" * 255):  # multi-byte names are cut at a byte
        prefix = temp_prefix(long)
        assert len(os.fsencode(prefix)) + 8 + len(".tmp") <= 255
        atomic_write(tmp_path / long, lambda tmp: Path(tmp).write_text("ok"))
        assert (tmp_path / long).read_text() == "ok"
    assert not stale_temps(tmp_path)


def test_record_refuses_a_name_whose_event_stream_passes_the_limit(tmp_path):
    events = tmp_path / "in.events.jsonl"
    events.write_text('{"oneact_events": 1, "task": "push", "seed": 0}\n')
    out = tmp_path / ("d" * 245 + ".json")  # legal, but d...d.events.jsonl is 258 bytes
    r = _cli("record", "--task", "push", "--device", f"events:{events}", "--out", str(out))
    line = [x for x in _err_lines(r) if ": error: " in x]
    assert r.returncode == 2 and len(line) == 1, r.stderr
    assert "258-byte file name" in line[0] and "at most 247 bytes" in line[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.events.jsonl"]


def _killed_writer(target: Path) -> Path:
    """A real process inside ``atomic_write(target)``, killed with SIGKILL mid-write; returns
    the temporary file it left."""
    code = (
        "import sys,time\n"
        "from pathlib import Path\n"
        "from oneact_gym._io import atomic_write\n"
        "def w(tmp):\n"
        "    Path(tmp).write_bytes(b'half'); print(tmp, flush=True); time.sleep(60)\n"
        "atomic_write(sys.argv[1], w)\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True
    )
    tmp = Path(p.stdout.readline().strip())
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert tmp.is_file() and tmp.name.startswith(f".{target.name}.")
    return tmp


@contextlib.contextmanager
def _live_writer(target: Path):
    code = (
        "import sys,time\n"
        "from pathlib import Path\n"
        "from oneact_gym._io import atomic_write\n"
        "def w(tmp):\n"
        "    Path(tmp).write_bytes(b'busy'); print(tmp, flush=True); time.sleep(60)\n"
        "atomic_write(sys.argv[1], w)\n"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True
    )
    try:
        yield Path(p.stdout.readline().strip())
    finally:
        p.kill()
        p.wait()


def test_export_rerun_removes_a_killed_exports_temporary_file_only(four, tmp_path):
    out = tmp_path / "x.hdf5"
    left = _killed_writer(out)
    other = tmp_path / ".notes.1.tmp"  # not ours: another name's
    other.write_text("mine")
    with _live_writer(tmp_path / "y.hdf5") as live:
        r = _cli("export", str(four), str(out), "--format", "robomimic")
        assert r.returncode == 0, r.stderr
        assert not left.exists() and live.exists() and other.exists()
    assert out.is_file()


def test_train_rerun_removes_killed_temporaries_but_not_a_live_writers(tmp_path):
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    out = tmp_path / "M"
    (out / "checkpoints").mkdir(parents=True)
    (out / "best").mkdir()
    left = [_killed_writer(out / "checkpoints" / "last.pt"), _killed_writer(out / "best" / "w.pt")]
    with _live_writer(out / "notes.txt") as live:
        r = _cli(
            "train",
            "--data",
            str(data),
            "--out",
            str(out),
            "--steps",
            "2",
            "--no-progress",
            "--no-tensorboard",
            *TINY,
        )
        assert r.returncode == 0, r.stderr
        assert live.exists()  # a process still writing it
    assert not any(p.exists() for p in left)
    assert (out / "best" / "policy.json").is_file()


def test_augment_killed_mid_run_resumes_to_the_same_episodes(six, tmp_path):
    out = tmp_path / "D"
    p = subprocess.Popen(
        [sys.executable, "-m", "oneact_gym.cli", *AUGMENT, "--demos", "6", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while not (out / "episode_2.hdf5").exists() and p.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    r = _cli(*AUGMENT, "--demos", "6", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert _episodes_sha(out) == _episodes_sha(six)
    assert not [x for x in out.iterdir() if x.name.endswith(".tmp")]
    assert validate_dataset(out) == (6, None)


def test_episode_bytes_are_unchanged_by_the_in_memory_writer(tmp_path):
    """Writing through HDF5's core driver gives the bytes HDF5 writes to a file itself."""
    rng = np.random.default_rng(0)
    t = 7
    ep = Episode(
        rng.random((t, 4), dtype=np.float32),
        rng.random((t, 4), dtype=np.float32),
        rng.random((t, 6), dtype=np.float32),
        images={"wrist": rng.integers(0, 255, (t, 8, 8, 3), dtype=np.uint8)},
        attrs={"task": "push", "seed": 1, "success": True},
    )
    path = write_episode(tmp_path / "a", 0, ep)
    import oneact_gym.data.episodes as episodes

    direct = tmp_path / "direct.hdf5"

    @contextlib.contextmanager
    def on_disk(tmp):
        with h5py.File(direct, "w") as f:
            yield f
        shutil.copyfile(direct, tmp)

    mp = pytest.MonkeyPatch()
    mp.setattr(episodes, "hdf5_in_memory", on_disk)
    try:
        again = write_episode(tmp_path / "b", 0, ep)
    finally:
        mp.undo()
    assert path.read_bytes() == again.read_bytes()


def test_record_onto_a_full_disk_is_refused_before_the_session(tmp_path, tmpfs):
    events = tmp_path / "in.events.jsonl"
    events.write_text('{"oneact_events": 1, "task": "push", "seed": 0}\n')
    before = _sha(tmp_path)
    _fill(tmpfs, 64)
    out = tmpfs / "r.json"
    r = _cli("record", "--task", "push", "--device", f"events:{events}", "--out", str(out))
    line = [x for x in _err_lines(r) if ": error: " in x]
    assert r.returncode == 2 and len(line) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "No space left on device" in line[0] and str(tmpfs) in line[0]
    assert "SUCCEEDS" not in r.stdout  # no session ran
    assert sorted(p.name for p in tmpfs.iterdir()) == ["fill"]
    assert _sha(tmp_path) == before
