"""Replace a whole folder at once: a complete temporary folder is swapped with the old one.

On Linux ``renameat2(RENAME_EXCHANGE)`` swaps the two names atomically, so a reader that opens
the path finds the old folder or the new one, never a missing or half-written one. Where the
system or file system has no exchange, the old folder is renamed aside and the new one renamed
into place (the path is missing for that instant, never mixed).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import shutil
from pathlib import Path

__all__ = ["exchange", "fsync_dir", "replace_folder"]

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.EXDEV, errno.ENOTSUP, errno.EOPNOTSUPP}


def _renameat2() -> object | None:
    if not os.uname().sysname == "Linux":
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.renameat2
    except (OSError, AttributeError):  # no libc, or a glibc older than 2.28
        return None


def exchange(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Swap the names ``a`` and ``b`` (both must exist) atomically; ``False`` where this system
    or file system cannot, ``OSError`` on any other failure."""
    fn = _renameat2()
    if fn is None:
        return False
    res = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if res == 0:
        return True
    err = ctypes.get_errno()
    if err in _UNSUPPORTED:
        return False
    raise OSError(err, os.strerror(err), os.fspath(b))


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a folder's entries (a rename in it) to disk, where the system allows it."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a folder
    finally:
        os.close(fd)


def replace_folder(new: str | os.PathLike, dest: str | os.PathLike) -> None:
    """Put the complete folder ``new`` at ``dest`` (absent, or a folder to replace as a whole)
    and remove the old one. ``new`` and ``dest`` must be in the same parent folder."""
    new, dest = Path(new), Path(dest)
    for _ in range(3):
        if not dest.exists():
            try:
                os.rename(new, dest)
                break
            except OSError as exc:  # another writer put a folder there meanwhile
                if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
        if exchange(new, dest):
            shutil.rmtree(new)  # the old folder, now under the temporary name
            break
        if dest.exists():
            aside = new.with_name(new.name + ".old")
            os.rename(dest, aside)
            try:
                os.rename(new, dest)
            except OSError:
                os.rename(aside, dest)
                raise
            shutil.rmtree(aside)
            break
    else:
        raise FileExistsError(errno.EEXIST, "another writer keeps replacing it", os.fspath(dest))
    fsync_dir(dest.parent)
