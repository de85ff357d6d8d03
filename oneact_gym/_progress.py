"""Progress bars in a terminal, plain lines in a log.

Every bar of the toolkit (augmentation, training, evaluation, dataset loading, Ray bench) comes
from :func:`progress`. Where stderr is a terminal it is a tqdm bar. Where it is not (CI, Slurm,
``nohup``, ``> log 2>&1``) a bar's carriage-return redraws would land in the log as thousands of
segments, so it writes a plain line instead each time another 5 % is done (and at least 5 s
after the previous line), and once at the end::

    train ACT: 400/2000 step (20 %), l1=0.1432 kl=0.021; 7.1 step/s, elapsed 56 s, ETA 3.8 min

``ONEACT_PROGRESS=bar`` or ``=lines`` overrides the choice (``lines`` in a terminal, say).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any

from oneact_gym._text import duration

#: a plain line each time this fraction of the total more is done
LINE_EVERY_FRACTION = 0.05
#: ... and at least this long after the previous line [s] (the last line always)
LINE_MIN_INTERVAL_S = 5.0


class LineProgress:
    """A progress report as plain lines, with the part of tqdm's API the toolkit uses
    (``update``, ``set_postfix``, ``write``, ``close``, iteration, a context manager)."""

    def __init__(
        self,
        iterable: Iterable[Any] | None = None,
        *,
        total: int | None = None,
        desc: str = "",
        unit: str = "it",
        initial: int = 0,
        file: IO[str] | None = None,
        every: float = LINE_EVERY_FRACTION,
        min_interval_s: float = LINE_MIN_INTERVAL_S,
    ) -> None:
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n = self._start = int(initial)
        self.file = file if file is not None else sys.stderr
        self.every, self.min_interval_s = float(every), float(min_interval_s)
        self._postfix = ""
        self._t0 = self._last_t = time.monotonic()
        self._last_n = self.n
        self._closed = False

    # -- tqdm's API
    def update(self, n: int = 1) -> None:
        """Count ``n`` more units; write a line if another ``every`` of the total is done."""
        self.n += int(n)
        now = time.monotonic()
        step = max(1, int(self.every * self.total)) if self.total else None
        crossed = step is not None and self.n // step > self._last_n // step
        finished = self.total is not None and self.n >= self.total
        if finished or (crossed and now - self._last_t >= self.min_interval_s):
            self._line(now)
        elif step is None and now - self._last_t >= max(self.min_interval_s, 30.0):
            self._line(now)

    def set_postfix(self, **values: Any) -> None:
        """Values shown at the end of the next line (``l1=0.1432``)."""
        self._postfix = " ".join(f"{k}={v}" for k, v in values.items())

    def write(self, line: str) -> None:
        """Print a message line (to stdout, as ``tqdm.write``)."""
        print(line, flush=True)

    def close(self) -> None:
        """Write the last line if the count moved since the previous one."""
        if not self._closed and self.n != self._last_n:
            self._line(time.monotonic())
        self._closed = True

    def __iter__(self) -> Iterator[Any]:
        assert self.iterable is not None, "LineProgress: no iterable to iterate"
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the line
    def format_line(self, now: float) -> str:
        """The plain line for the count at time ``now`` (``time.monotonic()``)."""
        elapsed = now - self._t0
        done = self.n - self._start
        rate = done / elapsed if elapsed > 0 else 0.0
        parts = [f"{self.desc}: " if self.desc else ""]
        if self.total:
            parts.append(f"{self.n}/{self.total} {self.unit} ({100 * self.n / self.total:.0f} %)")
        else:
            parts.append(f"{self.n} {self.unit}")
        if self._postfix:
            parts.append(f", {self._postfix}")
        parts.append(f"; {rate:.3g} {self.unit}/s, elapsed {duration(elapsed)}")
        if self.total and rate > 0 and self.n < self.total:
            parts.append(f", ETA {duration((self.total - self.n) / rate)}")
        return "".join(parts)

    def _line(self, now: float) -> None:
        print(self.format_line(now), file=self.file, flush=True)
        self._last_t, self._last_n = now, self.n


def use_bar(file: IO[str] | None = None) -> bool:
    """Whether progress shows as a tqdm bar (a terminal) rather than plain lines."""
    choice = os.environ.get("ONEACT_PROGRESS", "").strip().lower()
    if choice in ("bar", "lines"):
        return choice == "bar"
    stream = file if file is not None else sys.stderr
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress(
    iterable: Iterable[Any] | None = None,
    *,
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    initial: int = 0,
    leave: bool = True,
    file: IO[str] | None = None,
) -> Any:
    """A tqdm bar in a terminal, a :class:`LineProgress` otherwise (see the module docstring).

    Args:
        iterable: what to iterate over (optional, as tqdm's).
        total: the count at 100 % (``None``: ``len(iterable)`` where it has one).
        desc: the label.
        unit: what is counted ("step", "ep", "demo").
        initial: the count to start from (a resumed training).
        leave: keep the bar on screen when done (a terminal only).
        file: the stream (default: stderr).
    """
    if use_bar(file):
        from tqdm.auto import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, leave=leave,
                    file=file)  # fmt: skip
    return LineProgress(iterable, total=total, desc=desc, unit=unit, initial=initial, file=file)
