"""The saved-policy format: a folder with ``policy.json`` (the record) and ``weights.pt``.

The record (format name and version, config, inputs, task, seed, trained steps, statistics,
versions, the SHA-256 of the weights) is plain JSON; the weights are the network's state dict,
read back with ``weights_only=True``. The pair is written into a temporary folder beside the
destination and swapped in with one rename (an atomic exchange where the system has one), so a
reader sees the old pair or the new one, never a mix (:func:`write_policy_folder`). Reading
(:func:`read_policy`) checks every key of the record, refuses anything but tensors in the
weights and compares their shapes with the network the record describes before anything is
built. Nothing here builds a policy: :meth:`ActionChunkPolicy.load
<oneact_gym.policies.ActionChunkPolicy.load>` passes what :func:`read_policy` read to its
constructor.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import re
import shutil
import tempfile
import time
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import torch

from oneact_gym._dirswap import fsync_dir, replace_folder
from oneact_gym._inputs import read_text
from oneact_gym._io import atomic_write, atomic_write_text, disk_full_as_oserror
from oneact_gym.policies._format import FORMAT_NAME, FORMAT_VERSION, check_record
from oneact_gym.policies.model_card import MODEL_CARD_FILE, render_model_card

__all__ = [
    "CONFIG_FILE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "WEIGHTS_FILE",
    "SavedPolicy",
    "check_record",
    "load_weights",
    "read_policy",
    "read_policy_folder",
    "resolve_saved",
    "save_tensors",
    "sha256_file",
    "write_policy_folder",
]

CONFIG_FILE = "policy.json"
WEIGHTS_FILE = "weights.pt"


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    """Write ``weights.pt`` (``state_dict`` on the CPU) and ``policy.json`` (``record`` plus
    the weights' hash) as one change. Returns the folder.

    Both files go into a temporary folder beside ``path``, which then replaces ``path`` as a
    whole (:func:`oneact_gym._dirswap.replace_folder`): a reader sees the old pair or the new
    one. A ``path`` that holds other files too (a pipeline's model folder with its
    ``stage.json`` and ``train/``), or is a link, keeps them: there each file is replaced
    atomically, the weights first, and :func:`read_policy` tells a mixed pair by its hash.
    """
    path = Path(path)
    state = {k: v.detach().cpu() for k, v in state_dict.items()}
    if not _replaceable(path):
        path.mkdir(parents=True, exist_ok=True)
        atomic_write(path / WEIGHTS_FILE, lambda tmp: save_tensors(state, tmp))
        full = {**record, "weights_sha256": sha256_file(path / WEIGHTS_FILE)}
        atomic_write_text(path / CONFIG_FILE, json.dumps(full, indent=2) + "\n")
        if not (path / MODEL_CARD_FILE).exists():  # a command's fuller card is kept
            atomic_write_text(path / MODEL_CARD_FILE, render_model_card(full))
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".policy.", suffix=".tmp", dir=path.parent))
    try:
        with disk_full_as_oserror(path / WEIGHTS_FILE):  # the file named, not its temporary
            _write_file(tmp / WEIGHTS_FILE, lambda fh: torch.save(state, fh))
        full = {**record, "weights_sha256": sha256_file(tmp / WEIGHTS_FILE)}
        text = json.dumps(full, indent=2) + "\n"
        with disk_full_as_oserror(path / CONFIG_FILE):
            _write_file(tmp / CONFIG_FILE, lambda fh: fh.write(text.encode("utf-8")))
        card = render_model_card(full).encode("utf-8")  # README.md: the model card
        with disk_full_as_oserror(path / MODEL_CARD_FILE):
            _write_file(tmp / MODEL_CARD_FILE, lambda fh: fh.write(card))
        mode = path.stat().st_mode & 0o7777 if path.is_dir() else 0o777 & ~_umask()
        os.chmod(tmp, mode)
        fsync_dir(tmp)
        replace_folder(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_file(path: Path, write: Any) -> None:
    """``write(fh)`` into a new file (mode 0o666 less the umask, as ``atomic_write``), fsync'ed."""
    with open(path, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())


def _replaceable(path: Path) -> bool:
    """``path`` is absent, or a real folder holding only a policy's files (and temporary files
    of them): it may be replaced as a whole."""
    if path.is_symlink():
        return False
    if not path.exists():
        return True
    if not path.is_dir():
        return False  # mkdir below names it
    own = (CONFIG_FILE, WEIGHTS_FILE, MODEL_CARD_FILE)
    temp = tuple(f".{n}." for n in own)
    return all(
        e.name in own or (e.name.startswith(temp) and e.name.endswith(".tmp"))
        for e in os.scandir(path)
    )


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


_MISMATCH = (
    "does not match {config} (hash differs): the folder was written partly or a file in it "
    "was replaced; save the policy again"
)


def read_policy_folder(path: str | os.PathLike) -> tuple[dict[str, Any], Path]:
    """``(record, weights_file)`` of a saved policy folder (or a training ``--out`` folder's
    ``best``), after checking every key of the record and that the weights exist and match
    its hash (:func:`read_policy` also reads and checks the weights).

    Raises:
        FileNotFoundError: no policy here, or the weights are missing.
        ValueError: ``policy.json`` is not a valid record, or the weights do not match it.
    """
    from oneact_gym.policies._policy_check import check_policy_record

    folder = resolve_saved(path)
    text = read_text(folder / CONFIG_FILE, "saved policy's policy.json")
    record = _parse_record(text.encode("utf-8"), folder / CONFIG_FILE)
    check_policy_record(record, str(folder / CONFIG_FILE))
    weights = folder / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"{weights}: missing (the policy folder is incomplete)")
    expected = record.get("weights_sha256")
    if expected and sha256_file(weights) != expected:
        raise ValueError(f"{weights} " + _MISMATCH.format(config=folder / CONFIG_FILE))
    return record, weights


@dataclass(frozen=True)
class SavedPolicy:
    """A policy folder as read by :func:`read_policy`: the checked record, its config, the
    weights (CPU tensors whose names and shapes match the config) and the folder."""

    record: dict[str, Any]
    config: Any
    state: dict[str, torch.Tensor]
    folder: Path


class _Changed(Exception):
    """The folder changed while it was read (a file gone, a hash off): read it again."""

    def __init__(self, error: Exception) -> None:
        super().__init__(str(error))
        self.error = error


def _parse_record(raw: bytes, file: Path) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(
            f"{file}: not UTF-8 text (a binary file?); save the policy again"
        ) from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{file}: not valid JSON ({exc})") from None


def load_weights(fh: BinaryIO, where: str) -> Any:
    """``torch.load(fh, weights_only=True)`` on the CPU; a foreign, damaged or code-carrying
    file is one ``ValueError`` line naming ``where`` (never torch's advice to load it
    unrestricted)."""
    fix = "save the policy again from its training run"
    if not zipfile.is_zipfile(fh):
        raise ValueError(
            f"{where}: not a torch.save archive (cut short, random bytes, or another program's "
            f"file such as a LeRobot model.safetensors); {fix}"
        )
    fh.seek(0)
    try:
        return torch.load(fh, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"(?i)unsupported (?:global: )?GLOBAL [\w.]+", str(exc))
        what = f" ({found.group(0)[:100]})" if found else ""
        raise ValueError(
            f"{where}: refused, not loaded: it holds Python objects other than tensors{what}, "
            f"which could run code; {fix}"
        ) from None
    except Exception as exc:  # a damaged archive: torch raises RuntimeError and others
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:100]
        if "weights_only" in first:  # torch's advice to load it unrestricted: never passed on
            first = "not a state dict of tensors"
        raise ValueError(f"{where}: unreadable ({type(exc).__name__}: {first}); {fix}") from None


def _open(name: str, dir_fd: int | None, folder: Path) -> BinaryIO:
    if dir_fd is None:
        return open(folder / name, "rb")
    return os.fdopen(os.open(name, os.O_RDONLY, dir_fd=dir_fd), "rb")


def _read_once(folder: Path, dir_fd: int | None) -> SavedPolicy:
    """One read of both files through one handle of the folder (``dir_fd``), so a folder
    swapped in meanwhile cannot pair this ``policy.json`` with the next ``weights.pt``."""
    from oneact_gym.policies._policy_check import check_policy_record, check_state_dict

    config_file, weights = folder / CONFIG_FILE, folder / WEIGHTS_FILE
    try:
        with _open(CONFIG_FILE, dir_fd, folder) as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise _Changed(FileNotFoundError(f"{config_file}: missing")) from None
    record = _parse_record(raw, config_file)
    config = check_policy_record(record, str(config_file))
    try:
        fh = _open(WEIGHTS_FILE, dir_fd, folder)
    except FileNotFoundError:
        error = FileNotFoundError(f"{weights}: missing (the policy folder is incomplete)")
        raise _Changed(error) from None
    with fh:
        expected = record.get("weights_sha256")
        if expected:
            h = hashlib.sha256()
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
            if h.hexdigest() != expected:
                raise _Changed(ValueError(f"{weights} " + _MISMATCH.format(config=config_file)))
            fh.seek(0)
        state = load_weights(fh, str(weights))
    check_state_dict(state, record, config, str(weights))
    return SavedPolicy(record, config, dict(state), folder)


def read_policy(path: str | os.PathLike) -> SavedPolicy:
    """Read and check a saved policy folder (or a training ``--out`` folder's ``best``).

    Every key of ``policy.json`` is checked (type, range, agreement); the weights must match
    its hash, hold nothing but tensors (a pickle that would run code is refused, not run) and
    have the names and shapes of the network the record describes -- all before a network is
    built, so a tampered size allocates nothing. A folder replaced while it is read is read
    again.

    Raises:
        FileNotFoundError: no policy here, or a file of it is missing.
        ValueError: anything else wrong, one line naming the file, the key and the fix.
    """
    folder = resolve_saved(path)
    use_fd = os.open in os.supports_dir_fd and hasattr(os, "O_DIRECTORY")
    for attempt in range(3):
        dir_fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY) if use_fd else None
        try:
            return _read_once(folder, dir_fd)
        except _Changed as exc:
            if attempt == 2:
                raise exc.error from None
            time.sleep(0.05 * (attempt + 1))
        finally:
            if dir_fd is not None:
                os.close(dir_fd)
    raise AssertionError("unreachable")
