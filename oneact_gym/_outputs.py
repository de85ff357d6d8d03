"""What a command may write: never one of its inputs, and one writer per output folder.

Two guards every writing command (``record``, ``demo``, ``augment``, ``train``, ``run``,
``bench``, ``export``, ``eval``) uses before it changes anything on disk:

* :func:`refuse_overlap` -- an output path that *is* one of the inputs (the same file through a
  symlink or a hard link too: compared by device and inode) or a folder that *holds* one of them
  is refused on one line naming both.
* :func:`output_lock` -- an advisory ``fcntl.flock`` on ``.oneact-gym.lock`` in the output
  folder (beside it for an output file, or a folder that must not exist yet). The file holds
  ``{"pid", "host", "command", "started"}`` of the holder, so a second writer is refused on one
  line naming it. The kernel drops a flock when its process dies (``kill -9`` included), so a
  lock left by a killed run is taken over by the next one without a word. The lock is
  re-entrant per process (``run`` -> augment -> train nest their locks), is not inherited by
  forked workers, and its file is removed when the last holder lets go.

A reader of a folder that a writer may be rewriting (``eval`` of a ``train --out``) reads a
copy made by :func:`snapshot_folder`, checked to come from one save of the folder.

Nothing here imports torch or h5py.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import fcntl
import functools
import hashlib
import inspect
import json
import os
import shlex
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "LOCK_NAME",
    "OutputInUseError",
    "OutputIsInputError",
    "lock_file_for",
    "output_lock",
    "snapshot_folder",
    "refuse_overlap",
    "writes_output",
]

#: the lock file of an output folder
LOCK_NAME = ".oneact-gym.lock"
_NAME_MAX = 255

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")
PathLike = str | os.PathLike


class OutputIsInputError(ValueError):
    """An output path is, or holds, one of the command's inputs (the message names both)."""


class OutputInUseError(RuntimeError):
    """Another process holds the output's lock (the message names it: pid, command, since)."""


# ---------------------------------------------------------------------- inputs vs outputs
def _same(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file or folder (symlinks resolved, hard links too)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return os.path.realpath(a) == os.path.realpath(b)


def _holds(folder: Path, inner: Path) -> bool:
    """Whether ``inner`` lies somewhere under ``folder`` (every ancestor compared by inode)."""
    probe = Path(os.path.realpath(inner)).parent
    while True:
        if _same(probe, folder):
            return True
        if probe == probe.parent:
            return False
        probe = probe.parent


def refuse_overlap(
    outputs: Iterable[tuple[str, PathLike | None]],
    inputs: Iterable[tuple[str, PathLike | None]],
    *,
    holds: bool = True,
) -> None:
    """Refuse before any work when an output path is, or is a folder that holds, an input.

    Args:
        outputs: ``(flag, path)`` of every path the command writes (``None`` entries skipped).
        inputs: ``(flag, path)`` of every file or folder it reads (``None`` entries skipped).
        holds: also refuse an output folder that holds an input (``False`` where reading
            something the folder itself made earlier is meant, as ``bench --policy`` of a grid
            model).

    Raises:
        OutputIsInputError: one line naming the output, the input and the fix.
    """
    ins = [(flag, Path(p)) for flag, p in inputs if p is not None]
    for oflag, opath in outputs:
        if opath is None:
            continue
        out = Path(opath)
        fix = oflag.split()[0]
        for iflag, inp in ins:
            if not inp.exists():
                continue
            given = f"{iflag}{'' if iflag.endswith((':', '=')) else ' '}{inp}"
            if _same(out, inp):
                raise OutputIsInputError(
                    f"{oflag} {out} is the input {given}: writing it would replace the input; "
                    f"choose another {fix}"
                )
            if holds and out.is_dir() and _holds(out, inp):
                raise OutputIsInputError(
                    f"{oflag} {out} holds the input {given}: writing that folder could "
                    f"overwrite it; choose another {fix} or move the input out of it"
                )


# ---------------------------------------------------------------------- the lock
def lock_file_for(path: PathLike, *, folder: bool = True) -> Path:
    """The lock file of an output: ``path/.oneact-gym.lock`` for a folder; for a file (or a
    folder that must not exist yet) ``.<name>.oneact-gym.lock`` beside it (a hashed name when
    that would pass the file-name limit)."""
    p = Path(os.path.abspath(path))
    if folder:
        return p / LOCK_NAME
    name = f".{p.name}{LOCK_NAME}"
    if len(os.fsencode(name)) > _NAME_MAX:
        name = f".{hashlib.sha256(os.fsencode(p.name)).hexdigest()[:16]}{LOCK_NAME}"
    return p.parent / name


class _Held:
    """A lock this process holds: its open file, its depth, the folders it created."""

    def __init__(self, fd: int, path: Path, created: list[Path]) -> None:
        self.fd, self.path, self.created, self.depth = fd, path, created, 1


_HELD: dict[str, _Held] = {}
_GUARD = threading.RLock()


def _forget_in_child() -> None:
    """After ``fork``: the child closes its copies of the lock files (the parent keeps the
    locks; a flock ends only when every copy is closed, so a worker that outlives a killed
    parent must not keep it)."""
    for held in _HELD.values():
        with contextlib.suppress(OSError):
            os.close(held.fd)
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


def _command_line() -> str:
    argv = [os.path.basename(sys.argv[0]) or "python", *sys.argv[1:]] if sys.argv else ["python"]
    if argv[0] == "__main__.py":  # python -m oneact_gym
        argv[0] = "oneact-gym"
    elif argv[0] == "-c":
        return "python -c ..."  # the program text is no name
    text = shlex.join(argv)
    return text if len(text) <= 200 else text[:197] + "..."


def _holder_text(lock: Path) -> str:
    """``pid 123 on host (oneact-gym augment ..., since 2024-05-01 12:00:03)``, as far as the
    lock file says."""
    try:
        info = json.loads(lock.read_text(encoding="utf-8"))
        if not isinstance(info, dict):
            raise ValueError
    except (OSError, ValueError):
        return "another process (it has not written its name yet)"
    return (
        f"pid {info.get('pid', '?')} on {info.get('host', '?')} "
        f"({info.get('command', '?')}, since {info.get('started', '?')})"
    )


def _mkdirs(folder: Path) -> list[Path]:
    """``mkdir -p folder``; returns the folders it created, deepest first."""
    made: list[Path] = []
    probe = folder
    while not probe.exists() and probe != probe.parent:
        made.append(probe)
        probe = probe.parent
    folder.mkdir(parents=True, exist_ok=True)
    return made


def _acquire(lock: Path, what: Path) -> int:
    """Open and flock ``lock``; retry when the file was removed or replaced meanwhile."""
    for _ in range(50):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise OutputInUseError(
                f"{what} is being written by {_holder_text(lock)}: wait for it to finish, "
                f"or choose another output (lock: {lock})",
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # the holder removed it as we opened it: take the new one
    raise OutputInUseError(f"{what}: its lock {lock} keeps changing; rerun")


@contextlib.contextmanager
def output_lock(
    path: PathLike, command: str = "", *, folder: bool = True, create: bool | None = None
) -> Iterator[Path]:
    """Hold the output ``path``'s lock for the block (see the module docstring).

    Args:
        path: the output folder (created if missing; removed again at the end when it is
            still empty), or with ``folder=False`` an output file or a folder to be made.
        command: what writes (defaults to this process's command line), for the holder's line.
        folder: whether the lock lives in ``path`` (``True``) or beside it.
        create: make the lock's folder when missing (removed again at the end while empty);
            default: for a folder output only. Without it a missing folder takes no lock (the
            command's own check reports the missing folder).

    Yields:
        The lock file.

    Raises:
        OutputInUseError: another live process holds it; one line naming pid, command, start.
    """
    lock = lock_file_for(path, folder=folder)
    create = folder if create is None else create
    if (lock.parent.exists() or not create) and not lock.parent.is_dir():
        yield lock  # a file where the folder should be, or none: the command's check says so
        return
    key = os.path.realpath(lock)
    with _GUARD:
        held = _HELD.get(key)
        if held is not None:
            held.depth += 1
        else:
            created = _mkdirs(lock.parent)
            try:
                fd = _acquire(lock, Path(path))
            except BaseException:
                _rmdirs(created)
                raise
            held = _HELD[key] = _Held(fd, lock, created)
            info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "command": command or _command_line(),
                "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            }
            with contextlib.suppress(OSError):  # the name is advisory (a full disk keeps it)
                os.ftruncate(fd, 0)
                os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    try:
        yield lock
    finally:
        with _GUARD:
            held.depth -= 1
            if held.depth == 0:
                _HELD.pop(key, None)
                with contextlib.suppress(OSError):
                    os.unlink(held.path)  # still ours: removed before the flock ends
                os.close(held.fd)
                _rmdirs(held.created)


def _rmdirs(made: list[Path]) -> None:
    """Remove the folders the lock created, deepest first, while they are empty."""
    for d in made:
        try:
            d.rmdir()
        except OSError:
            return


def writes_output(param: str, *, folder: bool = True, main_only: bool = False) -> Callable[[F], F]:
    """Decorator: the call holds :func:`output_lock` on its argument ``param``.

    ``param`` is a parameter name, optionally with one attribute (``"config.out"``); a ``None``
    value takes no lock. ``main_only``: under ``torchrun`` only rank 0 locks (the other ranks
    write nothing).
    """
    name, _, attr = param.partition(".")

    def wrap(fn: F) -> F:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def locked(*args: Any, **kwargs: Any) -> Any:
            value = _argument(sig, args, kwargs, name)
            if value is not None and attr:
                value = getattr(value, attr, None)
            if value is None or (main_only and _rank() != 0):
                return fn(*args, **kwargs)
            with output_lock(value, folder=folder):
                return fn(*args, **kwargs)

        return locked  # type: ignore[return-value]

    return wrap


def _argument(sig: inspect.Signature, args: tuple, kwargs: dict, name: str) -> Any:
    """The value a call passes for ``name`` (also through ``**kwargs``); ``None`` if none."""
    bound = sig.bind(*args, **kwargs)
    bound.apply_defaults()
    if name in bound.arguments:
        return bound.arguments[name]
    for p in sig.parameters.values():
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            return bound.arguments.get(p.name, {}).get(name)
    return None


def _rank() -> int:
    """This process's ``torchrun`` rank (0 outside torchrun)."""
    text = os.environ.get("RANK", "")
    return int(text) if text.strip().isdigit() else 0


# ---------------------------------------------------------------------- readers
def snapshot_folder(
    src: PathLike,
    dest: PathLike,
    complete: Callable[[Path], bool],
    *,
    tries: int = 100,
    wait_s: float = 0.02,
) -> Path:
    """Copy the files of ``src`` into ``dest`` until ``complete(dest)`` says the copies belong
    together, and return ``dest``.

    A writer that replaces the files of ``src`` one after the other (each atomically) can make
    a reader see one file's new version beside another's old one; a copy is checked as a whole
    (``complete``: e.g. the record's hash of the weights matches the weights copied), so what
    is read from ``dest`` comes from one save, however often the writer saves.

    Raises:
        OutputInUseError: no copy of ``tries`` was complete (``src`` is being rewritten
            without pause, or was left half written: the message says which to check).
    """
    src, dest = Path(src), Path(dest)
    for attempt in range(tries):
        try:
            names = sorted(src.iterdir())  # the names first, then each file's bytes
        except FileNotFoundError:  # the folder itself is being swapped: next try
            names = []
        vanished = False  # a listed file gone before it was read: the folder was swapped
        for f in names:
            if f.name.startswith("."):
                continue
            try:
                data = f.read_bytes()
            except IsADirectoryError:
                continue  # not one of the files the loader reads
            except FileNotFoundError:
                vanished = True
                continue
            (dest / f.name).write_bytes(data)
        try:  # a listing taken while the old folder was being removed misses names
            same = [f.name for f in names] == sorted(f.name for f in src.iterdir())
        except FileNotFoundError:
            same = False
        if names and same and not vanished and complete(dest):
            return dest
        time.sleep(wait_s * min(attempt + 1, 10))
    raise OutputInUseError(
        f"{src}: its files never matched each other in {tries} reads: a process is rewriting "
        "it (wait for it to finish) or it was written partly (save it again)"
    )
