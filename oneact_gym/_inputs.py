"""Reading the text files a user hands in (demo JSON, events files, hardware TOML,
``policy.json``, ``meta.json``): every error names the file and says what to do.

``Path.read_text`` reports a non-UTF-8 file as ``'utf-8' codec can't decode byte 0xff in
position 34`` (no file named) and a folder as ``Is a directory`` with no word on which of the
paths involved should have been a file. :func:`read_text` turns those into one line that starts
with the path.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["MAX_INPUT_BYTES", "InputFileError", "read_text"]

#: The largest text input read [bytes]; a bigger one (or ``/dev/zero``) is refused, not read.
MAX_INPUT_BYTES = 256 * 1024 * 1024


class InputFileError(ValueError):
    """A file given as input is a folder, not a regular file, too large, or not UTF-8 text
    (the message starts with its path)."""


def read_text(path: str | os.PathLike, what: str = "file", max_bytes: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of ``path`` (``what`` names it in messages: "events file").

    Raises:
        FileNotFoundError: ``path`` does not exist (``"PATH: no such WHAT"``).
        InputFileError: it is a folder, a device or pipe, larger than ``max_bytes``, or not
            UTF-8 text.
        PermissionError: it cannot be read (the error names the path).
    """
    p = Path(path)
    a_what = f"{'an' if what[:1].lower() in 'aeiou' else 'a'} {what}"
    try:
        info = p.stat()
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such {what}") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputFileError(f"{p}: is a folder where {a_what} should be")
    if not stat.S_ISREG(info.st_mode):
        raise InputFileError(f"{p}: not a regular file (a device or a pipe); give {a_what}")
    if info.st_size > max_bytes:
        raise InputFileError(
            f"{p}: {info.st_size} bytes, larger than any {what} ({max_bytes} bytes at most)"
        )
    with open(p, "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise InputFileError(f"{p}: larger than any {what} ({max_bytes} bytes at most)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(
            f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start}); is it {a_what}? "
            "save it as UTF-8"
        ) from None
    # the newline translation of Path.read_text (universal newlines), so parsers see the same
    return text.replace("\r\n", "\n").replace("\r", "\n")
