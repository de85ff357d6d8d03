"""``oneact-gym demo show|trim``: look at a demonstration, or drop its idle start and end.

oneact-gym demo show demo.json               # summary + demo.png
oneact-gym demo trim demo.json --out trimmed.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

from oneact_gym._outputs import output_lock, refuse_overlap
from oneact_gym.cli._args import UserError, check_input_file, check_output_file, positive_float

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym demo``."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", title="actions")
    show = sub.add_parser(
        "show",
        help="print a summary and write a PNG (EE path 3D / top, gripper, anchors)",
        description="Print a demonstration's summary and write a picture of it.",
        formatter_class=parser.formatter_class,
    )
    show.add_argument("demo", help="demonstration file (ours or the published JSON)")
    show.add_argument("--png", default=None, help="picture to write (default: DEMO.png)")
    trim = sub.add_parser(
        "trim",
        help="drop the idle samples at the start and the end",
        description="Drop the samples where the hand and gripper do not move at the start "
        "and the end of a demonstration; anchors are kept.",
        formatter_class=parser.formatter_class,
    )
    trim.add_argument("demo", help="demonstration file")
    trim.add_argument("--out", required=True, help="trimmed demonstration to write")
    trim.add_argument(
        "--tolerance-m",
        type=positive_float,
        default=0.002,
        help="hand / gripper motion still counted as idle [m]",
    )


def run(args: argparse.Namespace) -> int:
    """Show or trim; 0 on success."""
    action = getattr(args, "action", None)
    if action not in ("show", "trim"):
        raise UserError("choose an action: oneact-gym demo show DEMO | demo trim DEMO --out FILE")
    from oneact_gym.demo.tools import plot_demo, summary, trim_idle
    from oneact_gym.demo.value import Demonstration

    check_input_file(args.demo, "DEMO", "demonstration file")
    demo = Demonstration.load(args.demo)
    if action == "show":
        png = Path(args.png) if args.png else Path(args.demo).with_suffix(".png")
        refuse_overlap([("--png", png)], [("DEMO", args.demo)])
        check_output_file(png, "--png")
        print(summary(demo))
        with output_lock(png, folder=False):  # one writer per picture
            print(f"picture: {plot_demo(demo, png)}")
        return 0
    refuse_overlap([("--out", args.out)], [("DEMO", args.demo)])
    check_output_file(args.out)
    trimmed = trim_idle(demo, args.tolerance_m)
    with output_lock(args.out, folder=False):  # one writer per trimmed demo
        trimmed.save(args.out)
    cut = trimmed.metadata["trimmed"]
    print(
        f"saved {args.out}: {len(trimmed)} of {len(demo)} samples ({cut['dropped_start']} idle "
        f"at the start, {cut['dropped_end']} at the end dropped), {trimmed.duration:.2f} s"
    )
    return 0
