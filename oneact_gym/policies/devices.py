"""Devices and threads, one home: which device names are valid, where the policy's tensors
live, and how many CPU threads torch may use.

torch is imported inside the functions: :func:`check_device` validates a name for a config
(``run``, ``bench``) without paying for torch unless the name is a CUDA device.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from typing import TYPE_CHECKING

from oneact_gym._cpus import usable_cpus
from oneact_gym._omp import THREADS_SLEEP

if TYPE_CHECKING:
    import torch

__all__ = [
    "check_device",
    "default_train_threads",
    "requested_threads",
    "resolve_device",
    "set_torch_threads",
    "torch_threads",
]

_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


def check_device(device: str, field: str = "device") -> str:
    """Validate a torch device name before any work: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.

    Raises:
        ValueError: another name, or a CUDA device this machine does not have.
    """
    if not isinstance(device, str) or not _DEVICE.fullmatch(device):
        raise ValueError(f"{field} must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if device.startswith("cuda"):
        import torch

        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= count:
            raise ValueError(
                f"{field} {device!r}: this machine has {count} CUDA device(s); use 'cpu' or 'auto'"
            )
    return device


#: the thread count a command asked for (``--threads N``), which training also uses
_REQUESTED_THREADS: int | None = None


def set_torch_threads(threads: int | None, device: str = "auto") -> None:
    """Set torch's intra-op threads; ``None`` means 1 on a CPU-only run, else torch's default.

    An explicit ``threads`` is also what training uses (:func:`requested_threads`, read by
    ``TrainSettings(torch_threads="auto")``), so ``oneact-gym run --threads 2`` trains on two
    threads; ``None`` clears that request.

    Why 1: on a 2-core machine shared with other jobs, torch's default (one thread per core)
    made an ACT ``cpu``-preset training step ~15x slower (measured: ~4 s/step vs 0.23 s/step with
    one thread), because its worker threads spin-wait for cores that other processes hold.
    """
    import torch

    global _REQUESTED_THREADS
    _REQUESTED_THREADS = None if threads is None else max(1, int(threads))
    if threads is None:
        if device not in ("auto", "cpu") or torch.cuda.is_available():
            return
        threads = 1
    torch.set_num_threads(max(1, int(threads)))


def default_train_threads() -> int:
    """Intra-op threads a small model (state input) trains with on a CPU when no count was
    asked for: 2 where this process may use two cores or more, else 1; ``OMP_NUM_THREADS``,
    where set, is a cap (``torchrun`` sets it to 1 per rank, Ray per worker, Slurm users per
    task).

    Measured on the 2-core machine (``benchmarks/train_speed.py``, docs/act.md "Threads"): a
    second thread is 1.35-1.46x the samples/s when the machine is idle. With libgomp's default
    spin-waiting, two such trainings at once ran 4x slower each than with one thread; under
    ``OMP_WAIT_POLICY=PASSIVE``, which ``import oneact_gym`` sets unless the environment
    sets it (before torch is imported), they ran 0.8-0.85x, and the idle gain stays. A script
    that imports torch before oneact_gym keeps spinning threads (:mod:`oneact_gym._omp`): it
    gets one thread, unless it asks for more. More than
    two threads is not used: the count is part of what makes the weights (reductions sum in
    another order with another count), so it must not depend on the machine beyond two cores.
    """
    if not THREADS_SLEEP:  # torch was imported before oneact_gym: spinning threads
        return 1
    cap = os.environ.get("OMP_NUM_THREADS", "").strip()
    limit = int(cap) if cap.isdigit() and int(cap) >= 1 else 2
    return max(1, min(2, limit, usable_cpus()))


def requested_threads() -> int | None:
    """The intra-op thread count the running command asked for with :func:`set_torch_threads`
    (``--threads``), ``None`` when it asked for none."""
    return _REQUESTED_THREADS


def resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; other values as ``torch.device``."""
    import torch

    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but CUDA is not available here: use device='cpu'")
    return dev


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads (``None``: unchanged), then restore."""
    import torch

    previous = torch.get_num_threads()
    if n is None or n == previous:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
