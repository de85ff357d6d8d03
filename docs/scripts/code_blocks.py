"""The code blocks of the README and ``docs/``, and what the docs test does with each.

    python docs/scripts/code_blocks.py          # a table: file, line, language, marker
    python docs/scripts/code_blocks.py --counts # blocks run, checked and not runnable

Every fenced block carries a marker, an HTML comment on the line just above its opening fence
(invisible on the site):

- ``<!-- docs: run -->``: ``tests/test_docs.py`` runs it (Python in a fresh interpreter,
  shell with ``bash -e``; both in an empty temporary folder, ``.venv/bin/`` meaning the test's
  own environment).
- ``<!-- docs: check -->``: too long to run in a test (a training, a benchmark): the test checks
  that it still fits the code. Python: it compiles and every name it imports exists. Shell:
  every ``oneact-gym`` command parses with the CLI's own parser (commands, flags, choices),
  every ``python FILE.py`` names a file of the repository, every ``pip install ".[extra]"`` an
  extra of ``pyproject.toml``.
- ``<!-- docs: skip REASON -->``: not runnable (a printed output, a file's content, a
  command for a robot or a GPU); the reason is required.

A block without a marker fails the test, so a new block has to say which it is.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MARKER = re.compile(r"^\s*<!--\s*docs:\s*(run|check|skip)\b\s*(.*?)\s*-->\s*$")
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)")
KINDS = ("run", "check", "skip")


@dataclass(frozen=True)
class CodeBlock:
    """One fenced block: where it is, its language, its marker and its text."""

    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    kind: str | None  # "run", "check", "skip" or None (no marker)
    reason: str
    code: str

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"

    @property
    def shell(self) -> bool:
        return self.lang in ("bash", "sh", "shell", "console")


def doc_files(root: Path = ROOT) -> list[Path]:
    """The README and every Markdown file under ``docs/``."""
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def blocks_of(path: Path) -> list[CodeBlock]:
    """The fenced code blocks of one Markdown file, in order."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[CodeBlock] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m.group(1), m.group(2), m.group(3)
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            j += 1
        body = [ln[len(indent) :] if ln.startswith(indent) else ln for ln in lines[i + 1 : j]]
        mark = MARKER.match(lines[i - 1]) if i > 0 else None
        out.append(
            CodeBlock(
                path=path,
                line=i + 1,
                lang=lang.lower(),
                kind=mark.group(1) if mark else None,
                reason=mark.group(2) if mark else "",
                code="\n".join(body) + "\n",
            )
        )
        i = j + 1
    return out


def all_blocks(root: Path = ROOT) -> list[CodeBlock]:
    """Every code block of :func:`doc_files`."""
    return [b for path in doc_files(root) for b in blocks_of(path)]


def shell_commands(code: str) -> list[list[str]]:
    """The simple commands of a shell block: continuation lines joined, comments dropped, split
    at ``&&``, ``||``, ``;`` and ``|``; each as its words (``shlex``)."""
    import shlex

    text = re.sub(r"\\\n", " ", code)
    commands: list[list[str]] = []
    for line in text.splitlines():
        lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lex.whitespace_split = True
        lex.commenters = "#"
        words: list[str] = []
        for tok in lex:
            if tok and set(tok) <= set(";&|"):
                if words:
                    commands.append(words)
                words = []
            else:
                words.append(tok)
        if words:
            commands.append(words)
    return commands


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", action="store_true", help="only the counts per marker")
    args = parser.parse_args()
    blocks = all_blocks()
    if not args.counts:
        for b in blocks:
            print(f"{b.where:32} {b.lang or '-':8} {b.kind or 'NO MARKER':6} {b.reason}")
    counts = {k: sum(b.kind == k for b in blocks) for k in (*KINDS, None)}
    print(
        f"{len(blocks)} code blocks in {len(doc_files())} files: {counts['run']} run, "
        f"{counts['check']} checked against the code, {counts['skip']} marked not runnable, "
        f"{counts[None]} without a marker"
    )


if __name__ == "__main__":
    main()
