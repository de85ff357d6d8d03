"""Progress: a tqdm bar in a terminal, plain lines every few percent in a log (issue 27, 6)."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys

import pytest

from oneact_gym._progress import LineProgress, progress, use_bar
from oneact_gym.policies.synthetic import write_synthetic_dataset

TINY = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_line_every_five_percent_and_the_last_one():
    out = io.StringIO()
    bar = LineProgress(total=200, desc="train ACT", unit="step", file=out, min_interval_s=0)
    for i in range(200):
        bar.set_postfix(l1=f"{1 / (i + 1):.4f}")
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert len(lines) == 20, lines
    assert lines[0].startswith("train ACT: 10/200 step (5 %), l1=0.1000; ")
    assert "ETA" in lines[0] and "elapsed" in lines[0]
    assert lines[-1].startswith("train ACT: 200/200 step (100 %), l1=0.0050; ")
    assert "ETA" not in lines[-1]


def test_lines_are_at_least_the_interval_apart_and_close_reports_an_unfinished_count():
    out = io.StringIO()
    bar = LineProgress(total=1000, desc="eval", unit="ep", file=out, min_interval_s=3600)
    for _ in range(500):
        bar.update(1)
    assert out.getvalue() == ""  # every 5 % crossed, but within the interval
    bar.close()
    assert out.getvalue().splitlines() == [out.getvalue().strip()]
    assert out.getvalue().startswith("eval: 500/1000 ep (50 %); ")
    bar.close()  # once only
    assert len(out.getvalue().splitlines()) == 1


def test_iteration_resume_and_no_total():
    out = io.StringIO()
    seen = list(LineProgress(range(7), desc="loading", unit="ep", file=out, min_interval_s=0))
    assert seen == list(range(7))
    assert out.getvalue().splitlines()[-1].startswith("loading: 7/7 ep (100 %)")
    out = io.StringIO()
    bar = LineProgress(total=100, initial=90, desc="train", file=out, min_interval_s=0)
    bar.update(10)
    assert out.getvalue().startswith("train: 100/100 it (100 %)")
    out = io.StringIO()
    bar = LineProgress(desc="x", file=out)
    bar.update(3)
    bar.close()
    assert out.getvalue().startswith("x: 3 it; ")


def test_bar_in_a_terminal_lines_elsewhere(monkeypatch):
    monkeypatch.delenv("ONEACT_PROGRESS", raising=False)
    assert use_bar(_Tty()) and not use_bar(io.StringIO())
    assert not isinstance(progress(total=3, file=_Tty()), LineProgress)
    assert isinstance(progress(total=3, file=io.StringIO()), LineProgress)
    monkeypatch.setenv("ONEACT_PROGRESS", "lines")
    assert not use_bar(_Tty())
    monkeypatch.setenv("ONEACT_PROGRESS", "bar")
    assert use_bar(io.StringIO())


def _train(tmp_path, stderr) -> subprocess.Popen:
    data = write_synthetic_dataset(tmp_path / "data", n_episodes=4, length=12)
    argv = ["train", "--data", str(data), "--out", str(tmp_path / "m"), "--steps", "60"]
    env = {k: v for k, v in os.environ.items() if k != "ONEACT_PROGRESS"}
    return subprocess.Popen(
        [sys.executable, "-m", "oneact_gym", *argv, "--no-tensorboard", *TINY],
        stdout=subprocess.DEVNULL, stderr=stderr, env=env,
    )  # fmt: skip


def test_train_redirected_to_a_file_writes_plain_lines(tmp_path):
    log = tmp_path / "train.log"
    with open(log, "w") as fh:
        assert _train(tmp_path, fh).wait(timeout=300) == 0
    text = log.read_text()
    assert "\r" not in text, text[:500]
    steps = [line for line in text.splitlines() if line.startswith("train ACT: ")]
    assert 1 <= len(steps) <= 21, text
    assert steps[-1].startswith("train ACT: 60/60 step (100 %), l1="), text


@pytest.mark.skipif(not hasattr(pty, "openpty"), reason="no pseudo-terminals here")
def test_train_in_a_terminal_keeps_the_bar(tmp_path):
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()  # an 80-column terminal (tqdm draws nothing in 0 columns)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = _train(tmp_path, slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the terminal's other end closed
            break
        if not chunk:
            break
        chunks.append(chunk)
    assert proc.wait(timeout=300) == 0
    os.close(master)
    text = b"".join(chunks).decode(errors="replace")
    assert "\r" in text and ("step/s" in text or "s/step" in text), text[-500:]
    assert "train ACT: 60/60 step (100 %)" not in text
