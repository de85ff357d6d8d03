"""``python -m oneact_gym.cli.scripted_demo``: record a task's demo with the scripted operator.

Re-record the bundled demonstrations (deterministic for a given ``--seed``)::

    python -m oneact_gym.cli.scripted_demo --task push --out oneact_gym/demo/bundled/push.json

See :mod:`oneact_gym.teleop.scripted_operator` for how the operator moves.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from oneact_gym.cli import invoke, make_parser
from oneact_gym.cli._args import check_output_file, nonnegative_int, task_name
from oneact_gym.tasks import task_names
from oneact_gym.teleop.scripted_operator import RECORDING_SCENES

__all__ = ["add_arguments", "main", "run"]

PROG = "python -m oneact_gym.cli.scripted_demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of the scripted-demo recorder."""
    parser.add_argument(
        "--task",
        required=True,
        type=task_name,
        # the operator has a recording scene (and a script) for these registered tasks only
        choices=[t for t in task_names() if t in RECORDING_SCENES],
        help="task to record",
    )
    parser.add_argument("--out", required=True, help="demonstration file to write (JSON)")
    parser.add_argument(
        "--seed", type=nonnegative_int, default=7, help="seed of the operator's tremor and drift"
    )


def run(args: argparse.Namespace) -> int:
    """Record and save the demo; 1 (nothing saved) when the scripted operator fails the task."""
    check_output_file(args.out)
    from oneact_gym.teleop.scripted_operator import record_scripted_demo

    demo, success = record_scripted_demo(args.task, seed=args.seed)
    if not success:
        print(f"the scripted operator failed {args.task}; nothing saved")
        return 1
    demo.save(args.out)
    print(
        f"saved {args.out}: {len(demo)} samples, {demo.duration:.2f} s, anchors "
        f"{[(a.body, a.index) for a in demo.anchors]}"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m oneact_gym.cli.scripted_demo``; returns the exit status."""
    parser = make_parser(PROG, "Record one task's demonstration with the scripted operator.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    add_arguments(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    return invoke(PROG, run, args, debug=args.debug)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
