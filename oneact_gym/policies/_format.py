"""The saved-policy format's name and version, and the check of a record's header (shared by
:mod:`~oneact_gym.policies.serialization` and the record checks, which import nothing else of
each other)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "check_record"]

FORMAT_NAME = "oneact-gym-act-policy"
FORMAT_VERSION = 1


def check_record(record: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` (with the fix) unless ``record`` is a policy record this version
    reads."""
    if record.get("format") != FORMAT_NAME:
        raise ValueError(f"not a {FORMAT_NAME} record (format={record.get('format')!r})")
    version = record.get("format_version", -1)
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f"format_version must be an integer, got {version!r:.60}")
    if version > FORMAT_VERSION or version < 1:
        raise ValueError(
            f"policy format version {version} is not supported (this oneact-gym reads "
            f"1..{FORMAT_VERSION}): upgrade oneact-gym"
        )
