"""A private virtual X display for the real-window tests (Panda's PyBullet GUI, Fetch's MuJoCo
viewer); they skip with the reason where Xvfb or xdotool cannot be had."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest


def xvfb_display() -> tuple[subprocess.Popen, str]:
    """Start Xvfb on a free display: ``(process, ":N")``; skips the test when it cannot."""
    if not (shutil.which("Xvfb") and shutil.which("xdotool")):
        pytest.skip("needs Xvfb and xdotool (apt-get install -y xvfb xdotool; .ci/run does)")
    read, write = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    if not number:
        proc.kill()
        pytest.skip("Xvfb did not start")
    return proc, f":{number}"
