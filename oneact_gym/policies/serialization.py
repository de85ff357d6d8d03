"""The saved-policy format: a folder with ``policy.json`` (the record) and ``weights.pt``.

The record (format name and version, config, inputs, task, seed, trained steps, statistics,
versions, the SHA-256 of the weights) is plain JSON; the weights are the network's state dict,
read back with ``weights_only=True``. Both files are written atomically, the weights first, so
a folder whose ``policy.json`` matches its weights' hash is complete. Nothing here builds a
policy: :meth:`ActionChunkPolicy.load <oneact_gym.policies.ActionChunkPolicy.load>` reads a
folder with :func:`read_policy_folder` and passes the record to its constructor.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from oneact_gym._inputs import read_text
from oneact_gym._io import atomic_write, atomic_write_text

__all__ = [
    "CONFIG_FILE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "WEIGHTS_FILE",
    "check_record",
    "read_policy_folder",
    "resolve_saved",
    "save_tensors",
    "sha256_file",
    "write_policy_folder",
]

FORMAT_NAME = "oneact-gym-act-policy"
FORMAT_VERSION = 1
CONFIG_FILE = "policy.json"
WEIGHTS_FILE = "weights.pt"


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_record(record: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` (with the fix) unless ``record`` is a policy record this version
    reads."""
    if record.get("format") != FORMAT_NAME:
        raise ValueError(f"not a {FORMAT_NAME} record (format={record.get('format')!r})")
    version = int(record.get("format_version", -1))
    if version > FORMAT_VERSION or version < 1:
        raise ValueError(
            f"policy format version {version} is not supported (this oneact-gym reads "
            f"1..{FORMAT_VERSION}): upgrade oneact-gym"
        )


def save_tensors(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` through a file object, so the bytes depend on ``obj`` alone.

    Given a path, torch names the zip archive's folder after the file -- here a random
    temporary name -- so two saves of the same tensors hashed differently and every retrain got
    new evaluation cache keys. Through a file object the folder is always ``archive``.
    """
    with open(path, "wb") as fh:
        torch.save(obj, fh)


def write_policy_folder(
    path: str | os.PathLike, record: Mapping[str, Any], state_dict: Mapping[str, torch.Tensor]
) -> Path:
    """Write ``weights.pt`` (``state_dict`` on the CPU), then ``policy.json`` (``record`` plus
    the weights' hash), each atomically. Returns the folder."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in state_dict.items()}
    atomic_write(path / WEIGHTS_FILE, lambda tmp: save_tensors(state, tmp))
    full = {**record, "weights_sha256": sha256_file(path / WEIGHTS_FILE)}
    atomic_write_text(path / CONFIG_FILE, json.dumps(full, indent=2) + "\n")
    return path


def resolve_saved(path: str | os.PathLike) -> Path:
    """The folder holding ``policy.json``: ``path`` itself, or ``path/best`` for a training
    output folder (what ``oneact-gym train --out`` wrote)."""
    path = Path(path)
    for cand in (path, path / "best"):
        if (cand / CONFIG_FILE).is_file():
            return cand
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such policy folder")
    raise FileNotFoundError(
        f"{path}: no {CONFIG_FILE} here nor in {path / 'best'} (is it a saved policy or "
        "the --out folder of a finished 'oneact-gym train'?)"
    )


def read_policy_folder(path: str | os.PathLike) -> tuple[dict[str, Any], Path]:
    """``(record, weights_file)`` of a saved policy folder (or a training ``--out`` folder's
    ``best``), after checking that the weights exist and match the record's hash.

    Raises:
        FileNotFoundError: no policy here, or the weights are missing.
        ValueError: ``policy.json`` is not JSON, or the weights do not match it.
    """
    folder = resolve_saved(path)
    try:
        record = json.loads(read_text(folder / CONFIG_FILE, "saved policy's policy.json"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{folder / CONFIG_FILE}: not valid JSON ({exc})") from exc
    weights = folder / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"{weights}: missing (the policy folder is incomplete)")
    expected = record.get("weights_sha256")
    if expected and sha256_file(weights) != expected:
        raise ValueError(
            f"{weights} does not match {folder / CONFIG_FILE} (hash differs): the folder "
            "was written partly; save the policy again"
        )
    return record, weights
