"""The ``oneact-gym`` command line.

Each sub-command lives in the module that owns its concept and exposes two functions,
``add_arguments(parser)`` and ``run(args) -> int``; this file only wires them together, so that
``oneact-gym --help`` imports nothing heavy. Errors the user can fix (bad arguments, bad files)
print one line on stderr and exit with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["COMMANDS", "UserError", "main", "positive_int"]

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "augment": (
        "oneact_gym.augment_cli",
        "replay warped copies of one demo and keep the successes as a dataset",
    ),
    "validate": ("oneact_gym.data.validate_cli", "check every episode file of a dataset"),
    "hardware": (
        "oneact_gym.envs.franka_cli",
        "check a real robot setup (hardware check --config FILE)",
    ),
    "run": (
        "oneact_gym.run_cli",
        "one demo -> augmented data -> trained ACT -> success rate of every ensembling mode",
    ),
    "bench": (
        "oneact_gym.bench_cli",
        "the paper's Table 1 grid (tasks x demos x ensembling variants) beside its numbers",
    ),
    "train": ("oneact_gym.policies.train_cli", "train an ACT policy on a dataset"),
}


def positive_int(text: str) -> int:
    """``argparse`` type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


class UserError(Exception):
    """An error caused by the user's input; printed as one line without a traceback."""


def _build_parser(command: str | None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (so ``--help`` stays light)."""
    parser = argparse.ArgumentParser(
        prog="oneact-gym",
        description="Teach a robot arm a manipulation task from one demonstration.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
        )
        p.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``oneact-gym`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = _build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print("oneact-gym: interrupted; everything written so far is complete", file=sys.stderr)
        return 130
    except (UserError, ValueError, FileNotFoundError, PermissionError, ImportError) as exc:
        if args.debug:
            raise
        print(f"oneact-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
