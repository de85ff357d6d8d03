"""Small text helpers for log lines and reports."""

from __future__ import annotations

__all__ = ["duration", "plural"]


def plural(n: int, noun: str, plural_form: str | None = None) -> str:
    """``"1 episode"``, ``"2 episodes"``: ``n`` and ``noun`` in the number ``n`` asks for."""
    return f"{n} {noun if n == 1 else (plural_form or noun + 's')}"


def duration(seconds: float) -> str:
    """``"45 s"``, ``"3.8 min"``, ``"2.1 h"``: a time span [s] as a person reads it."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"
