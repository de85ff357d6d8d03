"""Training checkpoints: ``<out_dir>/checkpoints/last.pt`` and the one before it, ``prev.pt``.

A checkpoint holds everything a run needs to continue as if never stopped: model, optimiser,
scheduler, step, split, best validation score, the batch sampler's generator and the global
torch RNG (dropout, CVAE noise), plus the policy record and the dataset's fingerprint.

Writing: the new checkpoint goes to a temporary file; then the current ``last.pt`` is kept as
``prev.pt`` (a hard link, renamed into place), and the temporary file is fsync'ed and renamed
onto ``last.pt`` (:func:`oneact_gym._io.atomic_write`). At every moment ``last.pt`` is a
complete checkpoint, old or new, so a kill at any instant loses only the steps since.

Reading (:func:`load_checkpoint`): ``last.pt``, or -- when it is truncated, garbage or empty --
``prev.pt`` with a warning; when neither is usable, an error that names both files and the fix.
A config field added to :class:`~oneact_gym.policies.config.ACTConfig` after a checkpoint was
written reads as that field's default, so the run still resumes (it trained without the field).
"""

from __future__ import annotations

import os
import shutil
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from oneact_gym._io import atomic_write
from oneact_gym.policies.config import ACTConfig
from oneact_gym.policies.serialization import save_tensors

__all__ = [
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "CheckpointError",
    "checkpoint_path",
    "load_checkpoint",
    "previous_checkpoint_path",
    "restore_rng_state",
    "resume_differences",
    "rng_state",
    "save_checkpoint",
]

CHECKPOINT_VERSION = 1
_REQUIRED = (
    "config",
    "record",
    "model",
    "optimizer",
    "scheduler",
    "step",
    "rng",
    "best_val",
    "best_step",
    "train_ids",
    "val_ids",
    "dataset_fingerprint",
)


class CheckpointError(ValueError):
    """No usable training checkpoint (the message names the files and the fix)."""


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        state: the saved dict (see the module docstring).
        path: the file it was read from.
        fell_back: ``True`` when ``last.pt`` was unusable and this is ``prev.pt``.
    """

    state: dict[str, Any]
    path: Path
    fell_back: bool = False

    @property
    def step(self) -> int:
        """The gradient steps done when it was written."""
        return int(self.state["step"])

    @property
    def record(self) -> dict[str, Any]:
        """The policy record (``ActionChunkPolicy.describe()``) at that step."""
        return self.state["record"]


def checkpoint_path(out_dir: str | os.PathLike) -> Path:
    """``<out_dir>/checkpoints/last.pt``."""
    return Path(out_dir) / "checkpoints" / "last.pt"


def previous_checkpoint_path(out_dir: str | os.PathLike) -> Path:
    """``<out_dir>/checkpoints/prev.pt``: the checkpoint before ``last.pt``."""
    return Path(out_dir) / "checkpoints" / "prev.pt"


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    """The batch sampler's generator state and the global torch (and CUDA) RNG states."""
    state = {"sampler": generator.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(generator: torch.Generator, state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    generator.set_state(state["sampler"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    out_dir: str | os.PathLike, state: dict[str, Any], keep_previous: bool = True
) -> Path:
    """Write ``state`` as ``<out_dir>/checkpoints/last.pt``, atomically.

    Args:
        out_dir: the training output folder.
        state: the checkpoint dict (``version`` is set here).
        keep_previous: keep the current ``last.pt`` as ``prev.pt``. ``False`` overwrites
            ``last.pt`` and leaves ``prev.pt`` alone (after a fallback to
            ``prev.pt``, the unusable ``last.pt`` must not replace the good one).
    """
    last = checkpoint_path(out_dir)
    full = {"version": CHECKPOINT_VERSION, **state}

    def write(tmp: str) -> None:
        save_tensors(full, tmp)
        # the new file is complete before the old one moves: last.pt never goes missing
        if keep_previous and last.is_file():
            _keep_as(last, previous_checkpoint_path(out_dir))

    return atomic_write(last, write)


def _keep_as(src: Path, dst: Path) -> None:
    """Make ``dst`` a complete copy of ``src`` (a hard link where the filesystem has them),
    replacing ``dst`` atomically; ``src`` stays in place."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        try:
            os.link(src, tmp)
        except OSError:  # no hard links here (FAT, some network shares): copy
            shutil.copyfile(src, tmp)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()


def _read(path: Path) -> tuple[dict[str, Any] | None, str]:
    """``(state, "")`` or ``(None, why it is unusable)``."""
    if not path.is_file():
        return None, "missing"
    if path.stat().st_size == 0:
        return None, "empty file"
    if not zipfile.is_zipfile(path):
        # torch.save writes a zip archive; anything else is garbage or cut short, and torch's
        # own message for it ("Weights only load failed ... weights_only=False") misleads
        return None, "unreadable: not a torch.save archive (cut short or overwritten)"
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a damaged archive, a foreign pickle: all unusable
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return None, f"unreadable: {type(exc).__name__}: {reason[:120]}"
    if not isinstance(state, dict):
        return None, f"not a checkpoint (a {type(state).__name__})"
    if int(state.get("version", -1)) != CHECKPOINT_VERSION:
        return None, f"checkpoint version {state.get('version')!r} unsupported"
    missing = [k for k in _REQUIRED if k not in state]
    if missing:
        return None, f"incomplete checkpoint (no {missing})"
    if isinstance(state["config"], dict):
        state["config"] = {**ACTConfig().to_dict(), **state["config"]}
    return state, ""


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """The newest usable checkpoint of a training folder (or of one ``.pt`` file).

    Args:
        path: the training ``out_dir`` (reads ``checkpoints/last.pt``, else ``prev.pt``) or a
            checkpoint file.

    Raises:
        FileNotFoundError: no checkpoint at all.
        CheckpointError: checkpoints exist but none can be used.
    """
    path = Path(path)
    prev: Path | None
    if path.suffix == ".pt" and not path.is_dir():
        last = path
        prev = path.with_name("prev.pt") if path.name == "last.pt" else None
    else:
        last, prev = checkpoint_path(path), previous_checkpoint_path(path)
    if not last.exists() and (prev is None or not prev.exists()):
        raise FileNotFoundError(
            f"{last}: no training checkpoint to resume: start a new run without resume "
            "(--resume), or point at the --out folder of an earlier run"
        )
    state, why = _read(last)
    if state is not None:
        return Checkpoint(state, last)
    prev_state, prev_why = _read(prev) if prev is not None else (None, "missing")
    if prev_state is not None:
        warnings.warn(
            f"{last}: {why}; resuming from the previous checkpoint {prev} "
            f"(step {int(prev_state['step'])})",
            RuntimeWarning,
            stacklevel=2,
        )
        return Checkpoint(prev_state, prev, fell_back=True)
    raise CheckpointError(
        f"{last}: {why}, and {prev or 'no previous checkpoint'}: {prev_why}; no usable "
        f"checkpoint: restore a copy of the folder, or start a new run in another --out "
        f"(or delete {last.parent}) without resume"
    )


def resume_differences(
    ckpt: Checkpoint,
    *,
    config: Mapping[str, Any] | None = None,
    seed: int | None = None,
    val_fraction: float | None = None,
) -> dict[str, tuple[Any, Any]]:
    """``setting -> (given, the checkpoint's)`` for each given setting a resumed run could not
    honour because the checkpoint's differs; empty when resuming changes nothing asked for.

    Args:
        ckpt: the checkpoint to continue.
        config: :class:`~oneact_gym.policies.config.ACTConfig` fields (all or some, as
            ``to_dict()`` writes them); each is compared with the checkpoint's config.
        seed: the training seed.
        val_fraction: compared by the validation split it draws with the checkpoint's seed
            (0.1 and 0.15 of 10 episodes are the same split).
    """
    from oneact_gym.policies.dataset import split_episode_ids

    out: dict[str, tuple[Any, Any]] = {}
    saved = ckpt.state["config"]
    for key, value in (config or {}).items():
        if key in saved and saved[key] != value:
            out[key] = (value, saved[key])
    saved_seed = int(ckpt.state.get("seed", ckpt.record.get("seed", 0)))
    if seed is not None and int(seed) != saved_seed:
        out["seed"] = (int(seed), saved_seed)
    if val_fraction is not None:
        train_ids, val_ids = ckpt.state["train_ids"], ckpt.state["val_ids"]
        n = len(train_ids) + len(val_ids)
        _, want = split_episode_ids(n, float(val_fraction), saved_seed)
        if not torch.equal(want.cpu(), torch.as_tensor(val_ids).cpu()):
            out["val_fraction"] = (
                f"{val_fraction} ({len(want)} of {n} episodes)",
                f"{len(val_ids)} of {n} episodes",
            )
    return out
