"""Issue 25, items 5, 7 and 8: tampered or foreign policy folders through every reader, a policy
folder saved as one change, ``train --resume`` of the command that started the run, and
``eval`` of a policy on another task. Each test is the issue's reproduction at small size."""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing as mp
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from oneact_gym.cli import main
from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.policies.synthetic import write_synthetic_dataset

TINY = dict(hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=8)
TINY_SET = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
REPO = Path(__file__).resolve().parents[1]


def _sha(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _one_line(capsys, argv) -> str:
    """Run ``oneact-gym argv`` in-process: exit 2, one stderr line, no traceback."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and "weights_only" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """An untrained push policy (synthetic state data) saved as a folder, and its dataset."""
    root = tmp_path_factory.mktemp("rel_policies")
    data = write_synthetic_dataset(root / "data", n_episodes=4, length=12)
    policy = ActionChunkPolicy.from_dataset(data, device="cpu", **TINY)
    return policy.save(root / "policy"), data


def _tensor_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _safetensors_bytes(state: dict[str, torch.Tensor]) -> bytes:
    """A LeRobot-style ``model.safetensors`` (8-byte header size, JSON header, raw data)."""
    header, blobs, offset = {}, [], 0
    for name, t in state.items():
        raw = t.contiguous().numpy().tobytes()
        header[name] = {
            "dtype": "F32",
            "shape": list(t.shape),
            "data_offsets": [offset, offset + len(raw)],
        }
        blobs.append(raw)
        offset += len(raw)
    head = json.dumps(header).encode()
    return struct.pack("<Q", len(head)) + head + b"".join(blobs)


class _RunsCode:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _edit(key_path: str, value=None, delete: bool = False):
    def edit(record: dict) -> None:
        *parents, last = key_path.split(".")
        node = record
        for k in parents:
            node = node[k]
        if delete:
            del node[last]
        else:
            node[last] = value

    return edit


#: (case, edit of policy.json or None, a function state -> new weights bytes or None, text
#: the one line must hold)
CASES = [
    ("no io", _edit("io", delete=True), None, "policy.json: io must be"),
    ("no stats", _edit("stats", delete=True), None, "policy.json: stats must be"),
    ("no config", _edit("config", delete=True), None, "policy.json: config must be"),
    ("io a string", _edit("io", "x"), None, "policy.json: io must be"),
    ("state_dim a string", _edit("io.state_dim", "4"), None, "io.state_dim must be an integer"),
    ("stats a list", _edit("stats", [1]), None, "policy.json: stats must be"),
    ("std negative", _edit("stats.action.std", [-1, 1, 1, 1]), None, "stats.action.std"),
    ("cameras a number", _edit("config.cameras", 5), None, "config.cameras must be"),
    ("format_version null", _edit("format_version", None), None, "format_version"),
    ("hidden_dim 1e9", _edit("config.hidden_dim", 10**9), None, "hidden_dim=1000000000"),
    ("hidden_dim other", _edit("config.hidden_dim", 64), None, "weights.pt: tensor"),
    (
        "weights of another size",
        _edit("weights_sha256", delete=True),
        lambda s: _tensor_bytes({**s, next(iter(s)): torch.zeros(3, 3)}),
        "has shape (3, 3)",
    ),
    (
        "weights random bytes",
        _edit("weights_sha256", delete=True),
        lambda s: os.urandom(4096),
        "weights.pt: not a torch.save archive",
    ),
    (
        "weights from a LeRobot folder",
        _edit("weights_sha256", delete=True),
        _safetensors_bytes,
        "weights.pt: not a torch.save archive",
    ),
    (
        "weights replaced, hash kept",
        None,
        lambda s: _tensor_bytes({k: v + 1 for k, v in s.items()}),
        "hash differs",
    ),
]


def _tampered(saved_dir: Path, tmp_path: Path, edit, weights) -> Path:
    folder = tmp_path / "tampered"
    shutil.copytree(saved_dir, folder)
    if edit is not None:
        record = json.loads((folder / "policy.json").read_text())
        edit(record)
        (folder / "policy.json").write_text(json.dumps(record))
    if weights is not None:
        state = torch.load(saved_dir / "weights.pt", weights_only=True)
        (folder / "weights.pt").write_bytes(weights(state))
    return folder


@pytest.mark.parametrize(("case", "edit", "weights", "text"), CASES, ids=[c[0] for c in CASES])
def test_tampered_policy_folder_is_one_line_in_every_reader(
    saved, tmp_path, capsys, monkeypatch, case, edit, weights, text
):
    folder = _tampered(saved[0], tmp_path, edit, weights)
    before = _sha(folder)
    built = []
    monkeypatch.setattr(ActionChunkPolicy, "_build_model", lambda *a, **k: built.append(a))
    with pytest.raises(ValueError) as info:  # the API reader
        ActionChunkPolicy.load(folder, device="cpu")
    assert text in str(info.value) and str(folder) in str(info.value)
    assert "\n" not in str(info.value) and not built  # refused before any network is built
    monkeypatch.undo()
    out = tmp_path / "eval_out"
    line = _one_line(capsys, ["eval", str(folder), "--out", str(out), "--episodes", "1"])
    assert line.startswith("oneact-gym eval: error: ") and text in line
    assert not out.exists()
    bench = ["bench", "--no-grid", "--out", str(tmp_path / "bench"), "--tasks", "push"]
    line = _one_line(capsys, [*bench, "--episodes", "1", "--policy", f"a={folder}"])
    assert line.startswith("oneact-gym bench: error: --policy a: ") and text in line
    assert not (tmp_path / "bench" / "policies").exists()
    assert _sha(folder) == before


def test_a_pickle_that_runs_code_is_refused_not_run(saved, tmp_path, capsys):
    marker = tmp_path / "RAN"
    folder = _tampered(
        saved[0],
        tmp_path,
        _edit("weights_sha256", delete=True),
        lambda s: _tensor_bytes({"x": _RunsCode(str(marker))}),
    )
    before = _sha(folder)
    line = _one_line(capsys, ["eval", str(folder), "--out", str(tmp_path / "o")])
    assert "weights.pt: refused, not loaded" in line and "posix.system" in line
    assert not marker.exists() and _sha(folder) == before


def test_the_hardware_example_loader_reports_a_tampered_folder_on_one_line(saved, tmp_path):
    folder = _tampered(saved[0], tmp_path, _edit("config.hidden_dim", 10**9), None)
    r = subprocess.run(
        [sys.executable, str(REPO / "examples" / "deploy_franka_sim.py"), "--policy", str(folder),
         "--episodes", "1"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    ours = [ln for ln in r.stderr.splitlines() if "deploy_franka_sim.py: error:" in ln]
    assert len(ours) == 1 and "hidden_dim=1000000000" in ours[0] and str(folder) in ours[0]


# ---------------------------------------------------------------------- a folder as one change
def test_a_save_gives_todays_bytes_and_keeps_a_folder_with_other_files(saved, tmp_path):
    policy = ActionChunkPolicy.load(saved[0], device="cpu")
    fresh = policy.save(tmp_path / "fresh")  # swapped in as a whole
    again = policy.save(tmp_path / "fresh")  # over an existing policy folder
    mixed = tmp_path / "model"
    mixed.mkdir()
    (mixed / "stage.json").write_text("{}")  # a pipeline's model folder: kept as it is
    policy.save(mixed)
    assert _sha(fresh) == _sha(saved[0]) == _sha(again)
    assert _sha(mixed) == {**_sha(saved[0]), "stage.json": hashlib.sha256(b"{}").hexdigest()}
    assert sorted(os.listdir(tmp_path)) == ["fresh", "model"]  # no temporary folder left


def _keep_saving(folder: str, data: str, stop, ready) -> None:
    """Save two different policies into ``folder`` in turn until ``stop`` is set."""
    torch.set_num_threads(1)
    a = ActionChunkPolicy.from_dataset(data, device="cpu", seed=0, **TINY)
    b = ActionChunkPolicy.from_dataset(data, device="cpu", seed=1, **TINY)
    a.save(folder)
    ready.set()
    while not stop.is_set():
        b.save(folder)
        a.save(folder)


def test_a_reader_sees_only_complete_policies_while_another_process_saves(saved, tmp_path):
    folder = tmp_path / "live"
    ctx = mp.get_context("spawn")
    stop, ready = ctx.Event(), ctx.Event()
    writer = ctx.Process(target=_keep_saving, args=(str(folder), str(saved[1]), stop, ready))
    writer.start()
    try:
        assert ready.wait(120)
        seen, t_end = set(), time.monotonic() + 8
        while time.monotonic() < t_end:
            p = ActionChunkPolicy.load(folder, device="cpu")  # never a mixed or missing pair
            seen.add(hash(p.model.state_dict()["vae_cls"].numpy().tobytes()))
    finally:
        stop.set()
        writer.join(60)
    assert writer.exitcode == 0
    assert len(seen) == 2  # both policies were read, each one whole


def test_a_save_onto_a_full_disk_keeps_the_old_policy(saved, tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)],
                       capture_output=True, text=True)  # fmt: skip
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        small = ActionChunkPolicy.from_dataset(
            saved[1], device="cpu", hidden_dim=16, n_heads=2, dim_feedforward=16, chunk_size=4
        )
        small.save(disk / "policy")
        before = _sha(disk / "policy")
        big = ActionChunkPolicy.load(saved[0], device="cpu")  # ~230 kB: both do not fit
        with pytest.raises(OSError) as info:
            big.save(disk / "policy")
        assert "No space left" in str(info.value)
        assert _sha(disk / "policy") == before and os.listdir(disk) == ["policy"]
        ActionChunkPolicy.load(disk / "policy", device="cpu")
    finally:
        subprocess.run(["umount", str(disk)], check=False)


# ---------------------------------------------------------------------- train --resume
def test_resume_of_the_killed_command_continues_it(saved, tmp_path):
    out = tmp_path / "model"
    cmd = [sys.executable, "-m", "oneact_gym.cli", "train", "--data", str(saved[1]), "--out",
           str(out), "--seed", "0", "--steps", "300", "--checkpoint-every", "1", *TINY_SET,
           "--no-progress", "--no-tensorboard"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    last = out / "checkpoints" / "last.pt"
    try:
        t_end = time.monotonic() + 240
        while not last.is_file() and time.monotonic() < t_end and proc.poll() is None:
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(60)
    step = torch.load(last, weights_only=True)["step"]
    assert proc.returncode == -signal.SIGKILL and step < 300  # killed mid-run
    r = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "trained 300 steps" in r.stdout
    assert torch.load(last, weights_only=True)["seed"] == 0


def test_resume_accepts_the_same_values_and_names_each_that_differs(saved, tmp_path, capsys):
    out = tmp_path / "model"
    base = ["train", "--data", str(saved[1]), "--out", str(out), *TINY_SET, "--no-progress",
            "--no-tensorboard"]  # fmt: skip
    assert main([*base, "--seed", "3", "--steps", "2"]) == 0
    from oneact_gym.policies.config import PRESETS

    cpu = PRESETS["cpu"]
    same = ["--seed", "3", "--preset", "cpu", "--lr", str(cpu["lr"]), "--val-fraction", "0.2",
            "--batch-size", str(cpu["batch_size"]), "--cameras"]  # fmt: skip
    assert main([*base, *same, "--steps", "3", "--resume"]) == 0
    assert torch.load(out / "checkpoints" / "last.pt", weights_only=True)["seed"] == 3
    capsys.readouterr()
    line = _one_line(capsys, [*base, "--seed", "0", "--lr", "1e-3", "--steps", "4", "--resume"])
    assert "--seed (seed: given 0, checkpoint 3)" in line
    assert f"--lr (lr: given 0.001, checkpoint {cpu['lr']})" in line
    assert str(out / "checkpoints" / "last.pt") in line


def test_resume_without_steps_reaches_the_first_runs_default(saved, tmp_path, capsys, monkeypatch):
    import oneact_gym.cli.train as train_cli

    monkeypatch.setitem(train_cli.PRESET_DEFAULT_STEPS, "cpu", 3)
    out = tmp_path / "model"
    base = ["train", "--data", str(saved[1]), "--out", str(out), *TINY_SET, "--no-progress",
            "--no-tensorboard", "--seed", "0"]  # fmt: skip
    torch.manual_seed(0)
    ActionChunkPolicy.from_dataset(saved[1], device="cpu", **TINY).learn(
        saved[1], 2, out_dir=out, progress_bar=False, tensorboard_log=None, seed=0
    )  # a run of that command stopped at step 2 of 3
    capsys.readouterr()
    assert main([*base, "--resume"]) == 0
    assert "trained 3 steps" in capsys.readouterr().out
    line = _one_line(capsys, [*base, "--preset", "paper", "--resume"])
    assert "--preset (" in line


# ---------------------------------------------------------------------- eval of another task
def test_eval_refuses_a_push_policy_on_pick_and_place(saved, tmp_path, capsys):
    before = _sha(saved[0])
    out = tmp_path / "eval"
    argv = ["eval", str(saved[0]), "--task", "pick_and_place", "--out", str(out)]
    line = _one_line(capsys, [*argv, "--episodes", "1"])
    assert line == (
        f"oneact-gym eval: error: {saved[0]}: trained on task 'push', not 'pick_and_place': "
        "evaluate it with --task push"
    )
    assert not out.exists() and _sha(saved[0]) == before
    argv = ["eval", str(saved[0]), "--task", "push", "--out", str(out), "--episodes", "1"]
    assert main([*argv, "--envs", "1", "--modes", "none", "--max-steps", "3"]) == 0
