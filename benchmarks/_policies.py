"""What the benchmark scripts share: ``--policy NAME=DIR[:CKPT]`` specs, checked and loaded."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def parse_spec(spec: str) -> tuple[str, Path, Path | None]:
    """``(name, folder, checkpoint or None)`` of ``NAME=DIR`` or ``NAME=DIR:CKPT``; raises
    ``ValueError`` with the reason where the spec or its files are wrong."""
    name, sep, where = spec.partition("=")
    folder, _, ckpt = where.partition(":")
    if not sep or not name or not folder:
        raise ValueError("expected NAME=DIR or NAME=DIR:CHECKPOINT")
    if not (Path(folder) / "policy.json").is_file():
        raise ValueError(f"{folder} is no policy folder (no policy.json)")
    if ckpt and not Path(ckpt).is_file():
        raise ValueError(f"{ckpt}: no such checkpoint file")
    return name, Path(folder), Path(ckpt) if ckpt else None


def policy_specs(
    parser: argparse.ArgumentParser, specs: Sequence[str]
) -> list[tuple[str, Path, Path | None]]:
    """Every ``--policy`` spec parsed before any work starts; a wrong one or a repeated NAME
    ends the script with one usage line (exit 2)."""
    out = []
    for spec in specs:
        try:
            out.append(parse_spec(spec))
        except ValueError as e:
            parser.error(f"--policy {spec!r}: {e}")
    names = [name for name, _, _ in out]
    if len(set(names)) < len(names):
        parser.error(f"--policy: each NAME once, got {names}")
    return out


def load_policy(folder: Path, ckpt: Path | None) -> tuple[Any, str]:
    """``(policy, weights label)``: the folder's policy, with the checkpoint's model weights
    where one is given."""
    import torch

    from oneact_gym.policies import ActionChunkPolicy

    policy = ActionChunkPolicy.load(folder, device="cpu")
    step = "best val/l1"
    if ckpt is not None:
        saved = torch.load(ckpt, map_location="cpu", weights_only=False)
        policy.model.load_state_dict(saved["model"])
        step = f"step {int(saved['step'])}"
    policy.model.eval()
    return policy, step
