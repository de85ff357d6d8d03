"""What the benchmark scripts share: appending result rows to a CSV that may not exist yet."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path


def append_rows(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    """Append ``rows`` to the CSV ``path``, writing ``header`` first when the file is new (a
    resumed script adds to what an earlier run wrote)."""
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(header)
        writer.writerows(rows)
