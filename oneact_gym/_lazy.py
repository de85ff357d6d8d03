"""Lazy package exports (PEP 562): a package names its public objects without importing them.

``import oneact_gym`` must not import torch, PyBullet or the hardware stack; each package maps
its public names to the modules that define them and imports a module on first use. A name
that moved to another package keeps working for one release through ``moved``, with a
``DeprecationWarning`` naming its new home.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str,
    where: Mapping[str, str],
    names: Sequence[str],
    moved: Mapping[str, str] | None = None,
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package``.

    Args:
        package: the package's ``__name__``.
        where: public name -> the module (absolute name) that defines it; imported on first
            access and then cached in the package's namespace.
        names: the package's ``__all__``.
        moved: deprecated name -> the module that defines it now; each access warns
            (``DeprecationWarning``) with the new import path and is not cached, so every
            old-style use is reported.
    """
    moved = dict(moved or {})

    def __getattr__(name: str) -> Any:
        if name in where:
            value = getattr(importlib.import_module(where[name]), name)
            setattr(sys.modules[package], name, value)
            return value
        if name in moved:
            warnings.warn(
                f"{package}.{name} moved: import it from {moved[name]} "
                "(the old path goes away in the next release)",
                DeprecationWarning,
                stacklevel=2,
            )
            return getattr(importlib.import_module(moved[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(names)

    return __getattr__, __dir__
