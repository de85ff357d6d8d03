"""OpenMP's wait policy, set before torch loads libgomp.

``import oneact_gym`` sets ``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets it: waiting
OpenMP threads then sleep instead of spinning, so two trainings on two threads each on a shared
2-core machine run at 0.8x of one alone rather than 0.25x (docs/results.md, "Threads"). libgomp
reads the variable once, when torch is first imported; a script that imports torch before
oneact_gym keeps spinning threads, and :data:`THREADS_SLEEP` says so (training then defaults
to one thread, :func:`oneact_gym.policies.devices.default_train_threads`).
"""

from __future__ import annotations

import os
import sys

_TORCH_FIRST = "torch" in sys.modules
_BEFORE = os.environ.get("OMP_WAIT_POLICY")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_AT_TORCH_LOAD = _BEFORE if _TORCH_FIRST else os.environ["OMP_WAIT_POLICY"]
#: whether waiting OpenMP threads of this process sleep: the policy libgomp saw when torch
#: loaded was PASSIVE (set here before torch, or by the environment)
THREADS_SLEEP: bool = (_AT_TORCH_LOAD or "").strip().upper() == "PASSIVE"
