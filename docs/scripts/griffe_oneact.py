"""A griffe extension for the docs build (``mkdocs.yml``), two jobs.

1. ``wrappers/`` as the subpackage ``oneact_gym.wrappers``: ``pyproject.toml`` installs that
   top-level folder there (setuptools ``package-dir``), but griffe reads the source tree, where
   it is not inside ``oneact_gym/``. The extension loads it with the loader's ``_load_module``
   (griffe 1.x and 2.x), the call griffe makes for every submodule it finds itself.
2. The docstrings' Sphinx roles (``:class:`~oneact_gym.policies.ACTConfig```, ``:func:``,
   ``:mod:``, ...), which mkdocstrings would print as they are, become code spans of the name
   (its last part where the role has a ``~``), as Sphinx shows them.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const):`(~?)([^`]+)`")


def _role_to_code(match: re.Match[str]) -> str:
    tilde, target = match.group(1), match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


class OneActDocs(griffe.Extension):
    """Mount ``wrappers/`` under ``oneact_gym``; render Sphinx roles as code."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None and ":`" in obj.docstring.value:
            obj.docstring.value = ROLE.sub(_role_to_code, obj.docstring.value)

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.name != "oneact_gym" or "wrappers" in pkg.members:
            return
        folder = Path(str(pkg.filepath)).parent.parent / "wrappers"
        wrappers = loader._load_module("wrappers", folder / "__init__.py", submodules=False,
                                       parent=pkg)  # fmt: skip
        pkg.set_member("wrappers", wrappers)
        for path in sorted(folder.glob("*.py")):
            if path.name != "__init__.py":
                module = loader._load_module(path.stem, path, submodules=False, parent=wrappers)
                wrappers.set_member(path.stem, module)
