"""Crash-safe file writing shared by datasets, checkpoints and saved policies.

* :func:`atomic_write` writes a file under a temporary name in its folder and renames it into
  place; the temporary name is ``.NAME.PID.XXXXXXXX.tmp``, shortened so that it fits the
  file-name limit (:data:`NAME_MAX`) whenever ``NAME`` itself does.
* :func:`remove_stale_temps` removes the temporary files a killed writer left behind: only names
  of that pattern, only in one folder, only when the process that made them is gone.
* A full disk (``ENOSPC`` / ``EDQUOT``, or torch's ``inline_container`` write failure that hides
  it) becomes one ``OSError`` naming the file and the full file system
  (:func:`disk_full_as_oserror`, :func:`check_free_space`).
* :func:`hdf5_in_memory` builds an HDF5 file in memory and writes it with Python's I/O: the
  HDF5 library can crash (segfault) once a write of its own fails on a full disk.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "NAME_MAX",
    "atomic_write",
    "atomic_write_text",
    "check_free_space",
    "disk_full_as_oserror",
    "disk_full_error",
    "hdf5_in_memory",
    "is_disk_full",
    "remove_stale_temps",
    "stale_temps",
    "temp_prefix",
]

#: the longest file name (bytes) of the usual Linux/macOS file systems
NAME_MAX = 255
_RANDOM = 8  # characters of tempfile's random part
_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
#: below this many free bytes, a write failure that hides its cause counts as a full disk
_ALMOST_FULL = 1 << 20
#: tempfile's random part: 8 of its characters
_RANDOM_RE = re.compile(r"[a-z0-9_]{8}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_prefix(name: str) -> str:
    """``.NAME.PID.``: the prefix of this process's temporary files for ``name``.

    ``NAME`` is cut (at a byte) so that prefix, the 8 random characters and ``.tmp`` fit
    :data:`NAME_MAX` bytes: a legal output name always has a legal temporary name.
    """
    pid = str(os.getpid())
    room = NAME_MAX - (len(pid) + _RANDOM + len("...") + len(".tmp"))
    raw = os.fsencode(name)
    if len(raw) > room:
        name = os.fsdecode(raw[:room])
    return f".{name}.{pid}."


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)``, fsync, and rename the result onto ``path``.

    The temporary file lives in the destination folder (so ``os.replace`` is an atomic rename on
    POSIX), is named by :func:`temp_prefix`, and gets the usual permissions (``0o666`` minus the
    umask) rather than mkstemp's owner-only ``0o600``. A reader, or a resumed run, only ever sees
    a complete file; on any error the temporary file is removed and ``path`` is untouched. A full
    disk is raised as :func:`disk_full_error` (one line naming ``path``).
    """
    path = Path(path)
    with disk_full_as_oserror(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), suffix=".tmp", dir=path.parent)
        os.close(fd)
    try:
        with disk_full_as_oserror(path):
            os.chmod(tmp, 0o666 & ~_umask())
            write(tmp)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically, with :func:`atomic_write`'s guarantees."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


# ---------------------------------------------------------------------- a full disk
def _mount_point(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    while not os.path.ismount(p) and p != p.parent:
        p = p.parent
    return p


def _free_bytes(path: Path) -> int | None:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        st = os.statvfs(p)
    except OSError:
        return None
    blocks = st.f_bfree if os.geteuid() == 0 else st.f_bavail
    return int(blocks * st.f_frsize)


def disk_full_error(path: str | os.PathLike) -> OSError:
    """The ``OSError`` (``ENOSPC``) of a write of ``path`` that found its disk full."""
    path = Path(path)
    return OSError(
        errno.ENOSPC, f"No space left on device ({_mount_point(path)} is full)", str(path)
    )


def is_disk_full(exc: BaseException, path: str | os.PathLike | None = None) -> bool:
    """Whether ``exc`` is a write failing on a full disk: ``ENOSPC`` / ``EDQUOT``, HDF5's text
    of them, or torch's ``inline_container`` write failure while ``path``'s disk is (almost)
    full (torch drops the ``OSError`` it met)."""
    if isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS:
        return True
    if not isinstance(exc, (OSError, RuntimeError)):
        return False
    text = str(exc)
    codes = [f"errno = {code}" for code in _FULL_ERRNOS]
    if any(c in text for c in codes) or os.strerror(errno.ENOSPC) in text:
        return True
    if isinstance(exc, RuntimeError) and "inline_container" in text and path is not None:
        free = _free_bytes(Path(path))
        return free is not None and free < _ALMOST_FULL
    return False


@contextlib.contextmanager
def disk_full_as_oserror(path: str | os.PathLike) -> Iterator[None]:
    """Re-raise a full-disk failure inside the block as :func:`disk_full_error` ``(path)``.

    Torch's ``inline_container`` write failures on a disk with room left become an ``OSError``
    (``EIO``) naming ``path`` too, so that no write failure is a 50-line traceback.
    """
    try:
        yield
    except (OSError, RuntimeError) as exc:
        if is_disk_full(exc, path):
            raise disk_full_error(path) from exc
        if isinstance(exc, RuntimeError) and "inline_container" in str(exc):
            first = str(exc).strip().splitlines()[0][:160]
            raise OSError(
                errno.EIO,
                f"could not write the whole file (torch: {first}); check the disk",
                str(path),
            ) from exc
        raise


def check_free_space(path: str | os.PathLike, needed: int) -> None:
    """Raise ``OSError`` (``ENOSPC``, naming ``path`` and the file system) unless ``path``'s
    disk has ``needed`` bytes free; unknown free space passes."""
    path = Path(path)
    free = _free_bytes(path)
    if free is not None and free < needed:
        mb = 1 << 20
        raise OSError(
            errno.ENOSPC,
            f"No space left on device ({_mount_point(path)} has {free / mb:.1f} MB free, "
            f"writing this needs about {needed / mb:.1f} MB)",
            str(path),
        )


@contextlib.contextmanager
def hdf5_in_memory(tmp: str | os.PathLike) -> Iterator[Any]:
    """``with hdf5_in_memory(tmp) as f: ...``: an ``h5py.File`` built in memory (HDF5's core
    driver), written to ``tmp`` with Python's file I/O when the block ends without error.

    The HDF5 library can crash (a segmentation fault, then or at exit) once one of its own writes
    fails, as on a full disk; here HDF5 never writes to disk, and a full disk is a plain
    ``OSError`` from ``write``. The bytes are those HDF5 writes to a file directly.
    """
    import h5py

    f = h5py.File(f"{tmp}.mem", "w", driver="core", backing_store=False)
    try:
        yield f
        f.flush()
        image = f.id.get_file_image()
    finally:
        f.close()
    with open(tmp, "wb") as fh:
        fh.write(image)


# ---------------------------------------------------------------------- leftovers
def _temp_pid(name: str) -> tuple[str, int | None] | None:
    """``(NAME, PID)`` of a temporary name ``.NAME.PID.XXXXXXXX.tmp`` (or ``.NAME.PID.tmp``);
    ``(NAME, None)`` for the older ``.NAME.XXXXXXXX.tmp``; ``None`` for anything else."""
    if not (name.startswith(".") and name.endswith(".tmp")):
        return None
    parts = name[1:-4].split(".")
    if len(parts) < 2 or not parts[0]:
        return None
    random = _RANDOM_RE.fullmatch(parts[-1]) is not None
    if len(parts) >= 3 and random and parts[-2].isdigit():
        return ".".join(parts[:-2]), int(parts[-2])
    if parts[-1].isdigit():
        return ".".join(parts[:-1]), int(parts[-1])
    if random:
        return ".".join(parts[:-1]), None
    return None


def _writer_alive(pid: int, mtime: float) -> bool:
    """Whether process ``pid`` runs and is older than a file it wrote at ``mtime``."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except PermissionError:
        return True  # another user's live process
    except (OSError, OverflowError, ValueError):
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        btime = next(
            int(line.split()[1])
            for line in Path("/proc/stat").read_text().splitlines()
            if line.startswith("btime ")
        )
    except (OSError, IndexError, ValueError, StopIteration):
        return True  # no /proc: believe the pid
    if stat[0] == "Z":
        return False  # killed, not yet reaped
    started = btime + int(stat[19]) / os.sysconf("SC_CLK_TCK")
    return started <= mtime + 2.0  # a later start: the pid was reused


def _same_name(stem: str, target: str) -> bool:
    if stem == target:
        return True
    # a long target's temporary names carry a cut copy of it
    return target.startswith(stem) and len(os.fsencode(stem)) >= NAME_MAX - 40


def stale_temps(folder: str | os.PathLike, names: tuple[str, ...] | None = None) -> list[Path]:
    """Our temporary files (and folders) in ``folder`` whose writer is gone, sorted.

    Only names of :func:`temp_prefix`'s pattern, for the output ``names`` when given (else for
    any); one whose process still runs is kept (a concurrent writer's), one of the older pattern
    without a process id counts as stale.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        parsed = _temp_pid(p.name)
        if parsed is None:
            continue
        stem, pid = parsed
        if names is not None and not any(_same_name(stem, n) for n in names):
            continue
        try:
            mtime = p.lstat().st_mtime
        except FileNotFoundError:
            continue
        if pid is None or not _writer_alive(pid, mtime):
            found.append(p)
    return sorted(found)


def remove_stale_temps(
    folder: str | os.PathLike, names: tuple[str, ...] | None = None
) -> list[Path]:
    """Remove :func:`stale_temps` ``(folder, names)``; returns what was removed."""
    removed = []
    for p in stale_temps(folder, names):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed
