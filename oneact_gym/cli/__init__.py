"""The ``oneact-gym`` command line (also ``python -m oneact_gym``).

One module per command, in the order of the workflow: ``record`` (your own demo), ``demo``
(show / trim it), ``augment`` (one demo -> a dataset),
``validate`` (check it), ``train`` (ACT on it), ``run`` (all of that plus evaluation),
``bench`` (the paper's Table 1 grid), ``hardware`` (check a real robot setup). Each module
exposes ``add_arguments(parser)`` and ``run(args) -> int``; this package only wires them
together and imports nothing but the chosen command's module, so ``oneact-gym --help`` stays
fast (no torch, no pybullet).

Errors go through one path, :func:`invoke`: an anticipated failure -- a bad argument, a bad
file, an error type this package declares, a missing optional dependency, an error our code
raises on purpose -- prints ``oneact-gym CMD: error: <what> <fix>`` on one line and exits with
status 2; ``--debug`` shows the traceback instead. Anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import _thread
import argparse
import errno
import importlib
import linecache
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, NoReturn

from oneact_gym._version import __version__
from oneact_gym.cli._args import HelpFormatter, UserError, positive_int

__all__ = [
    "COMMANDS",
    "Command",
    "UserError",
    "build_parser",
    "describe_error",
    "invoke",
    "is_user_error",
    "main",
    "make_parser",
    "positive_int",
]


class Command(NamedTuple):
    """A sub-command: the module that implements it and its one-line help."""

    module: str
    help: str
    #: what to do after Ctrl-C (every command writes only complete files)
    resume: str = "rerun the same command to continue"


#: name -> command, in the order of the workflow (the order ``--help`` lists them)
COMMANDS: dict[str, Command] = {
    "record": Command(
        "oneact_gym.cli.record",
        "record your own demonstration (keyboard, space mouse, hand-guided Franka, events file)",
        "rerun it: the demo is written only when kept",
    ),
    "demo": Command(
        "oneact_gym.cli.demo", "look at a demonstration (demo show) or trim its idle ends"
    ),
    "augment": Command(
        "oneact_gym.cli.augment",
        "replay warped copies of one demo and keep the successes as a dataset",
        "rerun the same command to top the folder up",
    ),
    "validate": Command("oneact_gym.cli.validate", "check every episode file of a dataset"),
    "export": Command(
        "oneact_gym.cli.export",
        "write a dataset as a LeRobotDataset v3.0 folder or a robomimic HDF5 file",
        "rerun it: OUT is written only when complete",
    ),
    "train": Command(
        "oneact_gym.cli.train",
        "train an ACT policy on a dataset",
        "rerun it with --resume to continue from the last checkpoint",
    ),
    "run": Command(
        "oneact_gym.cli.run",
        "one demo -> augmented data -> trained ACT -> success rate of every ensembling mode",
    ),
    "eval": Command(
        "oneact_gym.cli.evaluate",
        "evaluate a saved policy (ours or a LeRobot one) in every execution mode",
        "rerun the same command: finished modes are cached",
    ),
    "bench": Command(
        "oneact_gym.cli.bench",
        "the paper's Table 1 grid (tasks x demos x ensembling variants) beside its numbers",
    ),
    "hardware": Command(
        "oneact_gym.cli.hardware", "check a real robot setup (hardware check --config FILE)"
    ),
}


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """A parser with the package's help formatter and one-line errors (for commands that run
    as their own module, like ``python -m oneact_gym.cli.scripted_demo``)."""
    return _Parser(prog=prog, description=description, formatter_class=HelpFormatter)


def _split_imports(argv: list[str]) -> tuple[list[str], list[str]]:
    """``--import MODULE`` options before the command, and the arguments without them."""
    imports: list[str] = []
    rest: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in COMMANDS:  # the command: everything after it is its own
            rest += [arg, *it]
            break
        if arg == "--import":
            imports.append(next(it, ""))
        elif arg.startswith("--import="):
            imports.append(arg.split("=", 1)[1])
        else:
            rest.append(arg)
    return [m for m in imports if m], rest


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``oneact-gym`` parser; only ``command``'s module is imported (``None``: none)."""
    parser = make_parser(
        "oneact-gym", "Teach a robot arm a manipulation task from one demonstration."
    )
    parser.add_argument("--version", action="version", version=f"oneact-gym {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import a module (or a .py file) that registers tasks of your own before the "
        "command; repeatable; worker processes and Ray tasks import it too",
    )
    sub = parser.add_subparsers(
        dest="command",
        metavar="COMMAND",
        title="commands (in workflow order)",
        parser_class=_Parser,
    )
    for name, cmd in COMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help, formatter_class=HelpFormatter)
        p.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
        )
        if name == command:
            importlib.import_module(cmd.module).add_arguments(p)
    return parser


# ---------------------------------------------------------------------- the error path
def _package_dirs() -> tuple[str, ...]:
    """Folders of our code: ``oneact_gym`` and, once imported, the ``oneact_gym.wrappers``
    folder (it lives outside the package folder)."""
    dirs = {os.path.dirname(os.path.dirname(os.path.abspath(__file__)))}
    wrappers = sys.modules.get("oneact_gym.wrappers")
    if wrappers is not None and getattr(wrappers, "__file__", None):
        dirs.add(os.path.dirname(os.path.abspath(wrappers.__file__)))
    return tuple(d + os.sep for d in dirs)


def _declared_by_us(exc: BaseException) -> bool:
    """The exception's type (or a base) is defined in this package (``DatasetError``,
    ``NonFiniteLossError``, ``TaskEnvError``, ...): those are raised only on purpose."""
    return any(c.__module__.startswith("oneact_gym.") for c in type(exc).__mro__)


def _raised_on_purpose(exc: BaseException) -> bool:
    """The innermost frame is a ``raise X(...)`` statement in our own code."""
    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    filename = os.path.abspath(tb.tb_frame.f_code.co_filename)
    if not filename.startswith(_package_dirs()):
        return False
    return linecache.getline(filename, tb.tb_lineno).lstrip().startswith("raise ")


def _out_of_memory(exc: BaseException) -> bool:
    torch = sys.modules.get("torch")
    oom = getattr(getattr(torch, "cuda", None), "OutOfMemoryError", None)
    return oom is not None and isinstance(exc, oom)


def is_user_error(exc: BaseException) -> bool:
    """Whether ``exc`` is an anticipated failure the user can fix (reported in one line).

    Anticipated: :class:`UserError`; any type this package declares; ``ValueError`` (bad
    values and files); ``OSError`` (paths, permissions, a full disk); a missing third-party
    module; ``EOFError`` / ``UnpicklingError`` (a truncated or garbage file); a CUDA
    out-of-memory error; a ``RuntimeError`` or ``ImportError`` our code raises on purpose.
    Everything else -- ``AttributeError``, ``TypeError``, an ``ImportError`` of our own
    modules -- is a bug and keeps its traceback.
    """
    import pickle

    if isinstance(exc, (UserError, ValueError, OSError, EOFError, pickle.UnpicklingError)):
        return True
    if _declared_by_us(exc) or _out_of_memory(exc):
        return True
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        return not exc.name.startswith("oneact_gym")
    if isinstance(exc, (RuntimeError, ImportError)):
        return _raised_on_purpose(exc)
    return False


_OS_FIXES: dict[int, str] = {
    errno.ENOENT: "check the path",
    errno.EISDIR: "it is a folder: give a file path",
    errno.ENOTDIR: "a part of the path is a file: choose a path under a folder",
    errno.EEXIST: "remove it or choose another path",
    errno.EACCES: "choose a path you can write to, or fix its permissions",
    errno.EPERM: "choose a path you can write to, or fix its permissions",
    errno.EROFS: "the file system is read-only: choose another path",
    errno.ENOSPC: "free some disk space, then rerun the same command (it resumes)",
}


#: top-level module -> the optional extra of ``pyproject.toml`` that installs it
_EXTRAS = {
    "imitation": "imitation",
    "stable_baselines3": "imitation",
    "panda_py": "franka",
    "pyrealsense2": "franka",
}


def describe_error(exc: BaseException) -> str:
    """The one-line message of an anticipated failure (with a fix where the type implies one)."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ""
        text = f"{exc.strerror}: {where}" if where else exc.strerror
        fix = _OS_FIXES.get(exc.errno or -1)
        text = f"{text}; {fix}" if fix else text
    elif isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        text = exc.args[0]  # str(KeyError) would quote the message
    elif isinstance(exc, ModuleNotFoundError) and exc.name:
        extra = _EXTRAS.get(exc.name.partition(".")[0])
        install = f'pip install "oneact-gym[{extra}]"' if extra else f"pip install {exc.name}"
        text = f"{exc}; install it: {install}"
    elif _out_of_memory(exc):
        text = f"out of GPU memory; lower --batch-size or use --device cpu ({exc})"
    elif isinstance(exc, (EOFError, KeyError)) or not str(exc):
        text = f"{type(exc).__name__}: {exc or 'no data'} (a file it read is truncated or empty)"
    else:
        text = str(exc)
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program was, so that cleanup runs as it does for Ctrl-C."""


class _SigtermAsInterrupt:
    """While active (main thread only), SIGTERM -- what a scheduler, ``kill`` or a container
    stop sends -- unwinds the command like Ctrl-C: worker processes are stopped, partial
    temporary files removed, and only complete files stay. Training installs its own handler
    on top, which first writes a checkpoint.

    The signal's exception can land in a finaliser or a weakref callback run by the garbage
    collector, where Python prints and drops it. Such a drop is caught by ``sys.unraisablehook``
    and the signal delivered again from another thread, so that the main thread raises it at
    its next line; a command that returns before that still ends as terminated.
    """

    def __init__(self) -> None:
        self._active = False
        self.dropped = False  # a _Terminated was dropped and not raised again yet
        self._previous: Any = None
        self._previous_hook: Callable[[Any], Any] = sys.unraisablehook

    def __enter__(self) -> _SigtermAsInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous_hook = sys.unraisablehook
            sys.unraisablehook = self._unraisable
            self._previous = signal.signal(signal.SIGTERM, self._handler)
            self._active = True
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if not self._active:
            return
        self._active = False
        signal.signal(signal.SIGTERM, self._previous)
        sys.unraisablehook = self._previous_hook
        if exc_type is None and self.dropped:
            raise _Terminated()

    def _handler(self, signum: int, frame: Any) -> None:
        if frame is not None and frame.f_code is self._unraisable.__code__:
            self._deliver_again()  # raised inside the hook, it would be dropped as well
            return
        self.dropped = False
        raise _Terminated()

    def _unraisable(self, info: Any) -> None:
        if isinstance(info.exc_value, _Terminated):
            self.dropped = True
            self._deliver_again()
        else:
            self._previous_hook(info)

    def _deliver_again(self, delay: float = 0.01) -> None:
        """From another thread, after ``delay`` seconds (s): by then the collector is done."""

        def interrupt() -> None:
            time.sleep(delay)
            if self._active:
                _thread.interrupt_main(signal.SIGTERM)

        _thread.start_new_thread(interrupt, ())


def invoke(
    label: str,
    run: Callable[[argparse.Namespace], Any],
    args: argparse.Namespace,
    *,
    debug: bool = False,
    resume: str = "rerun the same command to continue",
) -> int:
    """Call ``run(args)`` and turn the outcome into an exit status: the one error path.

    Returns ``run``'s status (``None`` -> 0); 2 after an anticipated failure, printed as
    ``"<label>: error: <message>"`` on stderr; 130 after Ctrl-C. With ``debug`` (or for a
    bug, see :func:`is_user_error`) the exception propagates with its traceback.
    """
    try:
        with _SigtermAsInterrupt():
            return int(run(args) or 0)
    except (KeyboardInterrupt, SystemExit) as exc:
        # SystemExit(143) is training's answer to SIGTERM, after its checkpoint
        terminated = isinstance(exc, _Terminated) or (
            isinstance(exc, SystemExit) and exc.code == 128 + signal.SIGTERM
        )
        if debug or (isinstance(exc, SystemExit) and not terminated):
            raise
        print(
            f"{label}: {'terminated' if terminated else 'interrupted'}; every file written so "
            f"far is complete: {resume}",
            file=sys.stderr,
        )
        return 128 + (signal.SIGTERM if terminated else signal.SIGINT)
    except Exception as exc:
        if debug or not is_user_error(exc):
            raise
        print(f"{label}: error: {describe_error(exc)}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``oneact-gym`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    imports, rest = _split_imports(argv)
    try:  # the user's tasks, before the parser lists --task's choices
        from oneact_gym.tasks import load_user_tasks

        load_user_tasks(imports)
    except ValueError as exc:
        print(f"oneact-gym: error: {exc}", file=sys.stderr)
        return 2
    command = next((a for a in rest if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    cmd = COMMANDS[args.command]
    module = importlib.import_module(cmd.module)
    return invoke(
        f"oneact-gym {args.command}", module.run, args, debug=args.debug, resume=cmd.resume
    )
