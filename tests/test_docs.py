"""The README and docs/ cannot rot: every code block is run or checked against the code, or says
why it cannot be (``docs/scripts/code_blocks.py`` has the markers), and the site builds with
``mkdocs build --strict`` (the ``[docs]`` extra)."""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("code_blocks", ROOT / "docs/scripts/code_blocks.py")
code_blocks = importlib.util.module_from_spec(_spec)
sys.modules["code_blocks"] = code_blocks
_spec.loader.exec_module(code_blocks)

BLOCKS = code_blocks.all_blocks(ROOT)
BIN = Path(sys.executable).parent


def test_every_block_has_a_marker():
    missing = [b.where for b in BLOCKS if b.kind is None]
    assert not missing, (
        "code blocks without a <!-- docs: run|check|skip REASON --> line above them: "
        + ", ".join(missing)
    )
    no_reason = [b.where for b in BLOCKS if b.kind == "skip" and not b.reason]
    assert not no_reason, "skip markers need a reason: " + ", ".join(no_reason)


# ---------------------------------------------------------------------- check: python
def _imported_names(code: str) -> list[tuple[str, str | None]]:
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.module, a.name) for a in node.names]
    return out


def python_problems(code: str) -> list[str]:
    """What no longer fits the code in a Python block: a syntax error, a module or name that
    its imports name and that does not exist (optional libraries not installed are passed)."""
    try:
        compile(code, "<block>", "exec")
    except SyntaxError as exc:
        return [f"syntax error: {exc}"]
    problems = []
    for module, name in _imported_names(code):
        top = module.split(".")[0]
        if top not in ("oneact_gym",) and importlib.util.find_spec(top) is None:
            continue  # a library this environment does not have (lerobot's venv checks it)
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            problems.append(f"import {module}: {exc}")
            continue
        if name is not None and not hasattr(mod, name):
            try:
                importlib.import_module(f"{module}.{name}")
            except ImportError:
                problems.append(f"from {module} import {name}: no such name")
    return problems


# ---------------------------------------------------------------------- check: shell
def _extras() -> set[str]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return set(meta["project"]["optional-dependencies"])


def _cli_args(words: list[str]) -> list[str] | None:
    """The ``oneact-gym`` arguments of a command, or ``None`` when it runs no ``oneact-gym``."""
    for i, w in enumerate(words):
        if os.path.basename(w) == "oneact-gym":
            return words[i + 1 :]
        if w == "-m" and i + 1 < len(words) and words[i + 1] == "oneact_gym":
            return words[i + 2 :]
    return None


_PARSE = """
import json
import sys
import torch
from unittest import mock
from oneact_gym.cli import COMMANDS, _split_imports, build_parser
from oneact_gym.tasks import load_user_tasks

commands = json.loads(sys.stdin.read())
load_user_tasks(_split_imports(commands[0])[0] if commands else [])
out = []
for args in commands:
    command = next((a for a in _split_imports(args)[1] if not a.startswith("-")), None)
    # a command written for a GPU machine parses as it would there
    with mock.patch.object(torch.cuda, "is_available", return_value=True), \\
            mock.patch.object(torch.cuda, "device_count", return_value=8), \\
            mock.patch("sys.stderr") as err:
        try:
            parsed = build_parser(command if command in COMMANDS else None).parse_args(args)
            ok = parsed.command is not None or "--version" in args
            out.append(None if ok else "no command")
        except SystemExit:
            out.append(" ".join(str(c.args[0]) for c in err.write.call_args_list).strip())
print(json.dumps(out))
"""


def _parse_all(commands: list[list[str]]) -> dict[tuple[str, ...], str | None]:
    """For each ``oneact-gym`` argument list, ``None`` when it parses, else why not. Parsed in
    fresh interpreters, one per set of ``--import`` modules (loaded first, so that they
    register nothing here and a command without them does not see their tasks)."""
    from oneact_gym.cli import _split_imports

    groups: dict[tuple[str, ...], list[list[str]]] = {}
    for args in commands:
        groups.setdefault(tuple(_split_imports(args)[0]), []).append(args)
    out: dict[tuple[str, ...], str | None] = {}
    for group in groups.values():
        proc = subprocess.run(
            [sys.executable, "-c", _PARSE], input=json.dumps(group), cwd=ROOT,
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        out.update(zip(map(tuple, group), json.loads(proc.stdout.splitlines()[-1]), strict=True))
    return out


@functools.cache
def _doc_parses() -> dict[tuple[str, ...], str | None]:
    """:func:`_parse_all` of every ``oneact-gym`` command in the checked shell blocks."""
    return _parse_all([list(a) for b in BLOCKS if b.kind == "check" and b.shell
                       for a in _cli_commands(b.code)])  # fmt: skip


def _cli_commands(code: str) -> list[tuple[str, ...]]:
    """The ``oneact-gym`` argument lists of a shell text, also those inside quoted strings."""
    out: list[tuple[str, ...]] = []
    for words in code_blocks.shell_commands(code):
        for w in words:  # a command in a string: ray exec cluster.yaml "oneact-gym bench ..."
            if " " in w and "oneact-gym" in w:
                out += _cli_commands(w)
        if (args := _cli_args(words)) is not None:
            out.append(tuple(args))
    return out


def _parse_cli(args: tuple[str, ...]) -> str | None:
    done = _doc_parses()
    why = done[args] if args in done else _parse_all([list(args)])[args]
    return None if why is None else f"oneact-gym {' '.join(args)}: does not parse: {why}"


def shell_problems(code: str) -> tuple[int, list[str]]:
    """``(things checked, problems)`` of a shell block (see ``docs/scripts/code_blocks.py``)."""
    commands = _cli_commands(code)
    problems = [p for a in commands if (p := _parse_cli(a)) is not None]
    checked = len(commands)
    extras = _extras()
    for words in code_blocks.shell_commands(code):
        for i, w in enumerate(words):
            if os.path.basename(w) in ("python", "python3") and i + 1 < len(words):
                nxt = words[i + 1]
                if nxt.endswith(".py"):
                    checked += 1
                    if not (ROOT / nxt).is_file():
                        problems.append(f"python {nxt}: no such file in the repository")
                elif nxt == "-m" and i + 2 < len(words) and words[i + 2] != "oneact_gym":
                    checked += 1
                    if importlib.util.find_spec(words[i + 2]) is None:
                        problems.append(f"python -m {words[i + 2]}: no such module")
        if "install" in words and any(os.path.basename(w) == "pip" for w in words):
            for w in words:
                if "[" in w and w.endswith("]"):
                    checked += 1
                    wanted = w[w.index("[") + 1 : -1].split(",")
                    problems += [f"{w}: no extra {e!r} in pyproject.toml"
                                 for e in wanted if e not in extras]  # fmt: skip
    return checked, problems


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.kind == "check"], ids=lambda b: b.where)
def test_checked_block_fits_the_code(block):
    if block.lang == "python":
        assert python_problems(block.code) == [], block.where
    elif block.shell:
        checked, problems = shell_problems(block.code)
        assert problems == [], block.where
        assert checked > 0, f"{block.where}: nothing in it to check; mark it run or skip"
    else:
        pytest.fail(f"{block.where}: 'check' is for python and shell blocks, not {block.lang!r}")


# ---------------------------------------------------------------------- run
@pytest.mark.parametrize("block", [b for b in BLOCKS if b.kind == "run"], ids=lambda b: b.where)
def test_runnable_block_runs(block, tmp_path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env.pop("PYTHONPATH", None)
    if block.lang == "python":
        cmd = [sys.executable, "-c", block.code]
    elif block.shell:
        cmd = ["bash", "-e", "-c", block.code.replace(".venv/bin/", f"{BIN}/")]
    else:
        pytest.fail(f"{block.where}: 'run' is for python and shell blocks, not {block.lang!r}")
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{block.where}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"


# ---------------------------------------------------------------------- the checks catch rot
def test_the_checks_catch_what_rots():
    assert python_problems("from oneact_gym.wrappers import TemporalEnsembleWrapper\n") == []
    assert python_problems("from oneact_gym.wrappers import NoSuchWrapper\n")
    assert python_problems("import oneact_gym.no_such_module\n")
    assert python_problems("def f(:\n")
    assert shell_problems("oneact-gym run --task push --out runs/push\n") == (1, [])
    assert shell_problems("oneact-gym run --task push --no-such-flag 1\n")[1]
    assert shell_problems("oneact-gym run --task no_such_task\n")[1]
    assert shell_problems("python benchmarks/no_such_script.py\n")[1]
    assert shell_problems('pip install "oneact-gym[no_such_extra]"\n')[1]
    assert shell_problems("tensorboard --logdir runs\n") == (0, [])


def test_markers_are_read(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "text\n\n<!-- docs: skip prints only -->\n```text\nout\n```\n\n"
        "```python\nx = 1\n```\n\n<!-- docs: run -->\n  ```bash\n  echo hi\n  ```\n"
    )
    blocks = code_blocks.blocks_of(page)
    assert [(b.kind, b.lang, b.reason) for b in blocks] == [
        ("skip", "text", "prints only"),
        (None, "python", ""),
        ("run", "bash", ""),
    ]
    assert blocks[2].code == "echo hi\n"


# ---------------------------------------------------------------------- the site
def test_docs_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocs", reason='the [docs] extra: pip install -e ".[docs]"')
    pytest.importorskip("mkdocstrings")
    mkdocs = shutil.which("mkdocs", path=str(BIN)) or "mkdocs"
    proc = subprocess.run(
        [mkdocs, "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    site = tmp_path / "site"
    assert (site / "index.html").is_file()
    api = (site / "api" / "wrappers" / "index.html").read_text()
    assert (
        "TemporalEnsembleWrapper" in api
        and "predict_chunk" in (site / "api" / "policies" / "index.html").read_text()
    )
