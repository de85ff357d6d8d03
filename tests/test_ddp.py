"""DDP training with 2 CPU processes (gloo) under a real ``torchrun``.

The 2-process run trains on the same global batches as one process (each rank its half), so
its loss curve follows the single-process one: dropout and the CVAE noise draw other numbers
for a half batch, which is the only difference. Tolerance: every 10-step mean of the L1 loss
within 10 % (relative) of the single-process one (measured on this 2-core VM: within 4 %).
Rank 0 alone writes checkpoints, the best policy and TensorBoard; a resumed 2-process run ends
with the weights of an uninterrupted one, bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

STEPS = 30
#: what each run does: train (or resume) to STEPS, record the per-step L1 (rank 0, averaged
#: over ranks), save the final policy (rank 0)
SCRIPT = """
import json, os, sys
from oneact_gym.policies import ActionChunkPolicy
data, out, steps, resume = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "resume"
losses = []
if resume:
    policy = ActionChunkPolicy.from_checkpoint(out, device="cpu")
else:
    policy = ActionChunkPolicy.from_dataset(data, preset="cpu", seed=0, device="cpu",
                                            batch_size=16)
policy.learn(data, total_steps=steps, out_dir=out, resume=resume, progress_bar=False,
             verbose=False, tensorboard_log=os.path.join(out, "runs"), val_every=10,
             checkpoint_every=10, seed=0, callback=lambda info: losses.append(
                 info["losses"]["l1"]))
if int(os.environ.get("RANK", "0")) == 0:
    with open(os.path.join(out, f"curve_{steps}.json"), "w") as f:
        json.dump(losses, f)
    policy.save(os.path.join(out, "final"))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _launch(args: list[str], nproc: int) -> None:
    """``python ARGS`` (one process) or ``torchrun --nproc_per_node NPROC ARGS`` (loopback)."""
    cmd = [sys.executable]
    if nproc > 1:
        cmd += ["-m", "torch.distributed.run", "--nproc_per_node", str(nproc),
                "--master_addr", "127.0.0.1", "--master_port", str(_free_port())]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def _train(script: Path, data: Path, out: Path, steps: int, nproc: int) -> None:
    _launch([str(script), str(data), str(out), str(steps), "new"], nproc)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """One dataset; a single-process run and a 2-process run of STEPS steps."""
    from oneact_gym.cli import main

    root = tmp_path_factory.mktemp("ddp")
    data = root / "data"
    assert main(["augment", "--task", "push", "--demos", "8", "--out", str(data),
                 "--no-progress"]) == 0  # fmt: skip
    script = root / "train_script.py"
    script.write_text(SCRIPT)
    _train(script, data, root / "single", STEPS, 1)
    _train(script, data, root / "ddp", STEPS, 2)
    return {"root": root, "data": data, "script": script}


def test_two_processes_follow_the_single_process_loss_curve(runs):
    single = np.array(json.loads((runs["root"] / "single" / f"curve_{STEPS}.json").read_text()))
    ddp = np.array(json.loads((runs["root"] / "ddp" / f"curve_{STEPS}.json").read_text()))
    assert single.shape == ddp.shape == (STEPS,)
    assert not np.array_equal(single, ddp)  # the ranks really trained on half batches
    windows_single = single.reshape(-1, 10).mean(axis=1)
    windows_ddp = ddp.reshape(-1, 10).mean(axis=1)
    np.testing.assert_allclose(windows_ddp, windows_single, rtol=0.10)
    assert windows_ddp[-1] < windows_ddp[0]  # and it learned


def test_rank_zero_alone_writes_one_set_of_outputs(runs):
    out = runs["root"] / "ddp"
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    events = [f for f in files if f.startswith("runs/")]
    assert len(events) == 1 and events[0].startswith("runs/act_1/events.out.tfevents")
    assert [f for f in files if not f.startswith("runs/")] == [
        "best/README.md",  # the model card of each saved policy
        "best/policy.json",
        "best/weights.pt",
        "checkpoints/last.pt",
        "checkpoints/prev.pt",
        f"curve_{STEPS}.json",
        "final/README.md",
        "final/policy.json",
        "final/weights.pt",
    ]


def test_torchrun_train_cli_resumes_to_the_uninterrupted_weights(runs):
    """``torchrun -m oneact_gym train``: 10 steps, then ``--resume`` to 30, ends with the weights
    of the uninterrupted 2-process run (same settings as the script's)."""
    out = runs["root"] / "ddp_cli"
    train = ["-m", "oneact_gym", "train", "--data", str(runs["data"]), "--out", str(out),
             "--val-every", "10", "--checkpoint-every", "10", "--no-progress"]  # fmt: skip
    _launch([*train, "--steps", str(STEPS // 3), "--batch-size", "16", "--seed", "0"], 2)
    assert (out / "checkpoints" / "last.pt").is_file()
    _launch([*train, "--steps", str(STEPS), "--resume"], 2)
    uninterrupted = runs["root"] / "ddp" / "final" / "weights.pt"
    assert _sha(out / "final" / "weights.pt") == _sha(uninterrupted)
    assert json.loads((out / "final" / "policy.json").read_text())["trained_steps"] == STEPS


def test_batch_not_divisible_by_the_world_size_is_one_line(monkeypatch):
    from oneact_gym.policies.distributed import from_env

    monkeypatch.setenv("WORLD_SIZE", "3")
    monkeypatch.setenv("RANK", "1")
    ddp = from_env()
    assert ddp is not None and ddp.rank == 1 and not ddp.is_main

    class _Policy:
        class config:  # noqa: N801 - what start() reads of a policy
            batch_size = 16

    with pytest.raises(ValueError, match="not a multiple of the 3 torchrun processes"):
        ddp.start(_Policy())
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert from_env() is None
