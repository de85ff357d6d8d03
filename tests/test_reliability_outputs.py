"""No command writes over one of its inputs; one writer per output folder (issue 25, items 2-3).

Refusals run the real CLI in-process (one line, exit 2, inputs unchanged by sha256);
concurrency uses real processes: a second writer while the first holds the folder, a holder
killed with ``kill -9`` (its lock is taken over), forked workers that outlive their parent, and
``eval`` loading a policy folder while another process rewrites it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from oneact_gym._outputs import (
    LOCK_NAME,
    OutputInUseError,
    OutputIsInputError,
    lock_file_for,
    output_lock,
    refuse_overlap,
    snapshot_folder,
    writes_output,
)
from oneact_gym.cli import main
from oneact_gym.policies.synthetic import write_synthetic_dataset

TINY_SET = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
PUSH_DEMO = Path(__file__).parents[1] / "oneact_gym" / "demo" / "bundled" / "push.json"


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _tree_sha(root: Path) -> dict[str, str]:
    """Every file under ``root`` -> its sha256 (a folder's content, for before/after checks)."""
    root = Path(root)
    if root.is_file():
        return {root.name: _sha(root)}
    return {str(p.relative_to(root)): _sha(p) for p in sorted(root.rglob("*")) if p.is_file()}


def _one_line_error(capsys, argv) -> str:
    """Run ``oneact-gym argv`` in-process; assert exit 2 with one stderr line; return it."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"oneact-gym {argv[0]}: error: "), lines[0]
    return lines[0]


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "oneact_gym", *args], capture_output=True, text=True, timeout=timeout
    )


def _popen(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "oneact_gym", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(path: Path, proc: subprocess.Popen | None = None, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode} first: {proc.communicate()}")
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


_HOLDER = textwrap.dedent(
    """
    import sys, time
    from oneact_gym._outputs import output_lock
    folder = sys.argv[2] == "folder"
    with output_lock(sys.argv[1], "holder " + sys.argv[1], folder=folder):
        print("locked", flush=True)
        time.sleep(600)
    """
)


def _hold(path: Path, folder: bool = True) -> subprocess.Popen:
    """A real process holding ``path``'s lock until killed."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(path), "folder" if folder else "file"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _kill9(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


@pytest.fixture()
def tiny_data(tmp_path):
    return write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)


@pytest.fixture()
def tiny_policy(tiny_data, tmp_path):
    from oneact_gym.policies import ActionChunkPolicy

    policy = ActionChunkPolicy.from_dataset(
        tiny_data, preset="cpu", hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=8
    )
    return policy.save(tmp_path / "policy")


# ---------------------------------------------------------------------- item 2: output = input
def test_demo_show_png_onto_its_demo_is_refused(tmp_path, capsys):
    demo = tmp_path / "c.json"
    shutil.copy(PUSH_DEMO, demo)
    before = _sha(demo)
    line = _one_line_error(capsys, ["demo", "show", str(demo), "--png", str(demo)])
    assert f"--png {demo} is the input DEMO {demo}" in line and "choose another --png" in line
    # through a symlink and a hard link too (same inode)
    (tmp_path / "link.json").symlink_to(demo)
    os.link(demo, tmp_path / "hard.json")
    for other in ("link.json", "hard.json"):
        line = _one_line_error(capsys, ["demo", "trim", str(demo), "--out", str(tmp_path / other)])
        assert "is the input DEMO" in line
    link = str(tmp_path / "link.json")
    line = _one_line_error(capsys, ["demo", "trim", link, "--out", str(demo)])
    assert "is the input DEMO" in line
    assert _sha(demo) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "hard.json", "link.json"]


def _events_file(path: Path) -> Path:
    import gymnasium as gym

    from oneact_gym.envs import ENV_IDS
    from oneact_gym.teleop.events import EventLog
    from oneact_gym.teleop.scripted import keyboard_events

    env = gym.make(ENV_IDS["push"], terminate_on_success=False)
    env.reset(seed=3)
    pos = env.unwrapped.body_positions()
    env.close()
    log = EventLog(task="push", seed=3, device="scripted keyboard")
    log.extend(keyboard_events("push", pos["ee"], pos))
    return log.write(path)


@pytest.mark.parametrize("task", ["push", "pick_and_place"])
def test_record_does_not_rewrite_its_own_events_file(task, tmp_path, capsys):
    """The docs' re-record pattern pointed at its own stream: --out X.json writes
    X.events.jsonl beside it, the very file being played (and relabelled with another task)."""
    events = _events_file(tmp_path / "X.events.jsonl")
    before = _sha(events)
    argv = ["record", "--task", task, "--device", f"events:{events}"]
    line = _one_line_error(capsys, [*argv, "--out", str(tmp_path / "X.json")])
    assert f"--out (its events file) {events} is the input --device events:{events}" in line
    line = _one_line_error(capsys, [*argv, "--out", str(events)])  # the stream itself as --out
    assert "is the input --device events:" in line
    assert _sha(events) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.events.jsonl"]


def test_outputs_that_are_or_hold_an_input_are_refused(tiny_data, tiny_policy, tmp_path, capsys):
    """augment, train, run, export, eval, bench: an output equal to an input, or a folder
    holding one, is refused before any work; nothing changes on disk."""
    demo_dir = tmp_path / "D"
    demo_dir.mkdir()
    shutil.copy(PUSH_DEMO, demo_dir / "demo.json")
    before = {p: _tree_sha(p) for p in (tiny_data, tiny_policy, demo_dir)}
    cases = [
        (["augment", "--task", "push", "--demo", str(demo_dir / "demo.json")], demo_dir, "holds"),
        (["run", "--demo", str(demo_dir / "demo.json")], demo_dir, "holds"),
        (["train", "--data", str(tiny_data)], tiny_data, "is"),
        (["train", "--data", str(tiny_data)], tmp_path, "holds"),
        (["eval", str(tiny_policy)], tiny_policy, "is"),
        (["bench", "--budget", "smoke", "--no-grid", "--policy", f"p={tiny_policy}"], tiny_policy,
         "is"),
    ]  # fmt: skip
    for argv, out, verb in cases:
        line = _one_line_error(capsys, [*argv, "--out", str(out)])
        assert f"--out {out} {verb} the input" in line, line
    line = _one_line_error(
        capsys, ["train", "--data", str(tiny_data), "--out", str(tmp_path / "m"),
                 "--tensorboard-log", str(tmp_path)],
    )  # fmt: skip
    assert f"--tensorboard-log {tmp_path} holds the input --data {tiny_data}" in line
    for fmt in ("robomimic", "lerobot"):
        line = _one_line_error(capsys, ["export", str(tiny_data), str(tiny_data), "--format", fmt])
        assert f"OUT {tiny_data} is the input DATA {tiny_data}" in line
    assert {p: _tree_sha(p) for p in before} == before
    assert not (tmp_path / "m").exists()


def test_refuse_overlap_compares_inodes_not_names(tmp_path):
    a = tmp_path / "a.json"
    a.write_text("{}")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "ln").symlink_to(tmp_path)
    with pytest.raises(OutputIsInputError, match="holds the input"):
        refuse_overlap([("--out", tmp_path / "sub" / "ln")], [("--demo", a)])
    refuse_overlap([("--out", tmp_path / "sub")], [("--demo", a), ("--x", None)])  # no overlap
    refuse_overlap([("--out", tmp_path / "new")], [("--demo", tmp_path / "missing")])


# ---------------------------------------------------------------------- item 3: one writer
def test_lock_names_the_holder_and_a_killed_holders_lock_is_taken_over(tmp_path):
    out = tmp_path / "out"
    holder = _hold(out)
    try:
        info = json.loads((out / LOCK_NAME).read_text())
        assert info["pid"] == holder.pid and info["command"] == f"holder {out}"
        assert {"host", "started"} <= set(info)
        with pytest.raises(OutputInUseError) as err:
            with output_lock(out):
                pass
        msg = str(err.value)
        assert f"pid {holder.pid}" in msg and f"holder {out}" in msg and "since" in msg
        assert "\n" not in msg
    finally:
        _kill9(holder)
    assert (out / LOCK_NAME).exists()  # left by the killed process ...
    with output_lock(out, "second"):  # ... and taken over without a word
        assert json.loads((out / LOCK_NAME).read_text())["pid"] == os.getpid()
        with output_lock(out):  # re-entrant in one process (run -> augment -> train)
            pass
        assert (out / LOCK_NAME).exists()
    assert not (out / LOCK_NAME).exists()  # the last holder removes it


def test_lock_of_a_new_folder_is_cleaned_up_and_of_a_file_lies_beside_it(tmp_path):
    with output_lock(tmp_path / "a" / "b"):
        assert (tmp_path / "a" / "b" / LOCK_NAME).exists()
    assert not (tmp_path / "a").exists()  # made for the lock only, so removed again
    long = "x" * 250 + ".json"
    lock = lock_file_for(tmp_path / long, folder=False)
    assert lock.parent == tmp_path and len(lock.name) <= 255
    with output_lock(tmp_path / long, folder=False):
        assert lock.exists()
    with output_lock(tmp_path / "missing" / "f.hdf5", folder=False):  # no folder: no lock
        pass
    assert not (tmp_path / "missing").exists()


_FORKER = textwrap.dedent(
    """
    import multiprocessing as mp, os, sys, time
    from oneact_gym._outputs import output_lock
    def child():  # runs after the fork hooks: its pid on stdout says they are done
        print(os.getpid(), flush=True)
        time.sleep(600)
    with output_lock(sys.argv[1]):
        p = mp.get_context("fork").Process(target=child, daemon=False)
        p.start()
        time.sleep(600)
    """
)


def test_a_forked_worker_does_not_keep_a_killed_parents_lock(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", _FORKER, str(out)], stdout=subprocess.PIPE)
    child = int(proc.stdout.readline())
    try:
        with pytest.raises(OutputInUseError):
            with output_lock(out):
                pass
        _kill9(proc)
        with output_lock(out):  # the orphaned child is still alive but holds nothing
            os.kill(child, 0)
    finally:
        os.kill(child, signal.SIGKILL)


def test_torchrun_ranks_other_than_0_take_no_lock(tmp_path, monkeypatch):
    @writes_output("out", main_only=True)
    def write(out):
        return "wrote"

    holder = _hold(tmp_path)
    try:
        monkeypatch.setenv("RANK", "1")
        assert write(tmp_path) == "wrote"
        monkeypatch.setenv("RANK", "0")
        with pytest.raises(OutputInUseError):
            write(tmp_path)
    finally:
        _kill9(holder)


def test_a_full_disk_does_not_break_the_lock(tmp_path):
    mnt = tmp_path / "full"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)]).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        filler = mnt / "filler"
        with open(filler, "wb") as fh, pytest.raises(OSError):
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
        holder = _hold(mnt / "out")
        try:
            with pytest.raises(OutputInUseError, match=f"pid {holder.pid}|another process"):
                with output_lock(mnt / "out"):
                    pass
        finally:
            _kill9(holder)
        with output_lock(mnt / "out"):
            pass
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_a_second_writer_of_each_command_is_refused_naming_the_holder(
    tiny_data, tiny_policy, tmp_path
):
    """run, bench, train, eval, export, record, augment, each against a real process that holds
    the output: exit 2, one line naming the holder's pid and command; nothing written. After a
    ``kill -9`` of the holder the same command goes through."""
    demo = tmp_path / "demo.json"
    shutil.copy(PUSH_DEMO, demo)
    events = _events_file(tmp_path / "in.events.jsonl")
    cases = [
        (["run", "--demos", "2", "--steps", "2"], tmp_path / "run", True),
        (["bench", "--budget", "smoke", "--no-grid", "--policy", f"p={tiny_policy}"],
         tmp_path / "bench", True),
        (["train", "--data", str(tiny_data), "--steps", "2", *TINY_SET], tmp_path / "m", True),
        (["eval", str(tiny_policy), "--episodes", "1"], tmp_path / "ev", True),
        (["augment", "--task", "push", "--demos", "2"], tmp_path / "aug", True),
        (["record", "--device", f"events:{events}"], tmp_path / "rec.json", False),
    ]  # fmt: skip
    for argv, out, folder in cases:
        holder = _hold(out, folder=folder)
        try:
            r = _cli(*argv, "--out", str(out))
        finally:
            _kill9(holder)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, (argv, r.stderr)
        assert f"is being written by pid {holder.pid}" in lines[0], lines[0]
        assert f"holder {out}" in lines[0] and "since" in lines[0]
        left = [p.name for p in (out.iterdir() if folder else tmp_path.glob("rec*"))]
        assert left == [LOCK_NAME] if folder else left == [], (argv, left)
    for fmt, out in (("robomimic", tmp_path / "x.hdf5"), ("lerobot", tmp_path / "lr")):
        holder = _hold(out, folder=False)
        try:
            r = _cli("export", str(tiny_data), str(out), "--format", fmt)
        finally:
            _kill9(holder)
        assert r.returncode == 2 and f"pid {holder.pid}" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    # the killed holders' locks are taken over
    r = _cli("export", str(tiny_data), str(tmp_path / "x.hdf5"), "--format", "robomimic")
    assert r.returncode == 0, r.stderr
    r = _cli("record", "--device", f"events:{events}", "--out", str(tmp_path / "rec.json"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "rec.json").is_file() and (tmp_path / "rec.events.jsonl").is_file()
    for name in ("x.hdf5", "rec.json"):  # taken over, then removed by the new holder
        assert not lock_file_for(tmp_path / name, folder=False).exists()


def test_demo_trim_and_show_refuse_a_second_writer_of_their_file(tmp_path):
    """demo trim --out and demo show --png take the output file's lock like record does."""
    demo = tmp_path / "demo.json"
    shutil.copy(PUSH_DEMO, demo)
    for argv, out in (
        (["demo", "trim", str(demo), "--out"], tmp_path / "t.json"),
        (["demo", "show", str(demo), "--png"], tmp_path / "d.png"),
    ):
        holder = _hold(out, folder=False)
        try:
            r = _cli(*argv, str(out))
        finally:
            _kill9(holder)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert f"is being written by pid {holder.pid}" in lines[0], lines[0]
        assert not out.exists()
        r = _cli(*argv, str(out))  # the killed holder's lock is taken over
        assert r.returncode == 0, r.stderr
        assert out.is_file() and not lock_file_for(out, folder=False).exists()


def test_two_augments_on_one_folder(tmp_path):
    """The second is refused at once (it used to delete the first one's temp file); the first
    goes on, and stopped later leaves a valid dataset."""
    out = tmp_path / "D"
    base = ["augment", "--task", "push", "--out", str(out), "--no-progress"]
    first = _popen(*base, "--demos", "400")
    _wait_for(out / LOCK_NAME, first)
    second = _cli(*base, "--demos", "6")
    # stopped only once it has kept an episode (on a busy machine the refusal can come first)
    deadline = time.monotonic() + 120
    while not list(out.glob("episode_*.hdf5")):
        assert first.poll() is None and time.monotonic() < deadline, first.returncode
        time.sleep(0.05)
    assert first.poll() is None  # still writing
    first.send_signal(signal.SIGTERM)
    _, err = first.communicate(timeout=120)
    assert first.returncode == 143, err
    lines = second.stderr.strip().splitlines()
    assert second.returncode == 2 and len(lines) == 1, second.stderr
    assert f"is being written by pid {first.pid}" in lines[0] and "augment" in lines[0]
    assert _cli("validate", str(out)).returncode == 0
    assert list(out.glob("episode_*.hdf5")) and not (out / LOCK_NAME).exists()


def test_two_trains_on_one_out_do_not_mix(tiny_data, tmp_path):
    """Seeds 0 and 1 on one --out: the second is refused; the folder is seed 0's alone."""
    out = tmp_path / "m"
    base = ["train", "--data", str(tiny_data), "--out", str(out), "--no-progress", *TINY_SET]
    first = _popen(*base, "--steps", "300", "--seed", "0", "--no-tensorboard")
    _wait_for(out / LOCK_NAME, first)
    second = _cli(*base, "--steps", "4", "--seed", "1")
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2 and len(second.stderr.strip().splitlines()) == 1, second.stderr
    assert f"pid {first.pid}" in second.stderr
    for sub in ("best", "final"):
        assert json.loads((out / sub / "policy.json").read_text())["seed"] == 0
    assert not (out / "runs").exists()  # the refused run (with TensorBoard) wrote nothing


_REWRITER = textwrap.dedent(
    """
    import sys, time, torch
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.serialization import write_policy_folder
    a = ActionChunkPolicy.load(sys.argv[1])
    record, state = a.describe(), a.model.state_dict()
    other = {k: v + 1.0 if v.is_floating_point() else v for k, v in state.items()}
    print("go", flush=True)
    end = time.monotonic() + float(sys.argv[3])
    i = 0
    while time.monotonic() < end:
        write_policy_folder(sys.argv[2], record, state if i % 2 else other)
        i += 1
    """
)


def test_eval_loads_only_complete_policies_while_a_writer_rewrites_them(tiny_policy, tmp_path):
    """A real process saves two different policies into one folder as fast as it can; every
    load eval makes gives one of them whole, with the cache key of the weights it holds."""
    import torch

    from oneact_gym.cli.evaluate import load_chunk_policy

    target = tmp_path / "busy"
    shutil.copytree(tiny_policy, target)
    writer = subprocess.Popen(
        [sys.executable, "-c", _REWRITER, str(tiny_policy), str(target), "20"],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert writer.stdout.readline().strip() == "go"
    loads = 0
    try:
        while writer.poll() is None and loads < 60:
            policy, _, key, _ = load_chunk_policy(str(target), "cpu")
            buf = io.BytesIO()
            torch.save({k: v.detach().cpu() for k, v in policy.model.state_dict().items()}, buf)
            assert hashlib.sha256(buf.getvalue()).hexdigest()[:16] == key
            loads += 1
    finally:
        writer.kill()
        writer.wait()
    assert loads >= 10


def test_eval_of_a_folder_train_is_writing(tiny_data, tmp_path):
    """``oneact-gym eval OUT`` while ``train --out OUT`` rewrites best/ at every validation:
    eval exits 0 with the results of one complete policy."""
    out = tmp_path / "m"
    r = _cli("train", "--data", str(tiny_data), "--out", str(out), "--steps", "2",
             "--val-fraction", "0.25", "--no-progress", "--no-tensorboard", *TINY_SET)  # fmt: skip
    assert r.returncode == 0, r.stderr
    shutil.rmtree(out / "checkpoints")  # a new run over the finished one's best/
    train = _popen("train", "--data", str(tiny_data), "--out", str(out), "--steps", "2000",
                   "--val-every", "1", "--val-fraction", "0.25", "--no-progress",
                   "--no-tensorboard", *TINY_SET)  # fmt: skip
    try:
        _wait_for(out / LOCK_NAME, train)
        ev = _cli("eval", str(out), "--out", str(tmp_path / "ev"), "--episodes", "1",
                  "--envs", "1", "--modes", "none", "--max-steps", "5")  # fmt: skip
        assert train.poll() is None  # best/ was being rewritten all along
    finally:
        train.send_signal(signal.SIGTERM)  # SIGINT may be ignored (nohup)
        train.communicate(timeout=120)
    assert ev.returncode == 0, ev.stderr
    assert "Traceback" not in ev.stderr and list((tmp_path / "ev").glob("none*.json"))


def test_snapshot_retries_until_the_copies_belong_together(tmp_path):
    src, dest = tmp_path / "src", tmp_path / "dest"
    src.mkdir()
    dest.mkdir()
    (src / "a").write_text("1")
    seen = []

    def complete(folder):
        seen.append((folder / "a").read_text())
        if len(seen) == 1:
            (src / "a").write_text("2")  # a writer saved meanwhile: this copy is stale
            return False
        return True

    assert snapshot_folder(src, dest, complete) == dest and seen == ["1", "2"]
    with pytest.raises(OutputInUseError, match="never matched"):
        snapshot_folder(src, dest, lambda d: False, tries=3, wait_s=0.0)


def test_snapshot_retries_a_listing_that_missed_files(tmp_path, monkeypatch):
    """A listing taken while a writer's swap removes the old folder can miss names, and the
    files it lists then all match (a ``complete`` check that cannot see a file that was never
    copied): the copy is retried until a second listing agrees. Before, the copy without
    ``policy.json`` was returned, and the loader failed on it ("no policy.json here")."""
    from pathlib import Path

    src, dest = tmp_path / "src", tmp_path / "dest"
    src.mkdir()
    dest.mkdir()
    for name in ("policy.json", "weights.pt"):
        (src / name).write_text(name)
    real = Path.iterdir
    calls = []

    def racing(self):
        listed = list(real(self))
        if self == src:
            calls.append(1)
            if len(calls) == 1:  # the first listing: policy.json already removed
                return iter([p for p in listed if p.name != "policy.json"])
        return iter(listed)

    monkeypatch.setattr(Path, "iterdir", racing)
    assert snapshot_folder(src, dest, lambda d: True, wait_s=0.0) == dest
    assert (dest / "policy.json").read_text() == "policy.json" and len(calls) >= 3
