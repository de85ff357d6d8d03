"""``oneact-gym record``: record your own demonstration, live in the simulator's window, from a
hand-guided Franka, or from an events file.

    oneact-gym record --task push --device keyboard --out demo.json --seed 0
    oneact-gym record --task push --device spacemouse --out demo.json
    oneact-gym record --robot franka.toml --device kinesthetic --out demo.json
    oneact-gym record --task push --device events:demo.events.jsonl --out again.json

Every recording writes its event stream beside the demo (``demo.events.jsonl``); the demo itself
is written only when kept. Key map and devices: ``docs/recording.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any

from oneact_gym._outputs import output_lock, refuse_overlap
from oneact_gym.cli._args import (
    UserError,
    check_input_file,
    check_output_file,
    nonnegative_int,
    task_name,
)

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym record``."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--task",
        type=task_name,
        help="sim task to record in (shown in PyBullet's window for the Panda tasks, MuJoCo's "
        "viewer for the Fetch tasks)",
    )
    where.add_argument(
        "--robot", metavar="CONFIG", help="hardware config (TOML) of the arm to guide by hand"
    )
    parser.add_argument(
        "--device",
        required=True,
        help="keyboard | spacemouse | kinesthetic (with --robot) | events:FILE (plays a "
        "recorded event stream, headless)",
    )
    parser.add_argument("--out", required=True, help="demonstration file to write (JSON)")
    parser.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help="scene seed (default: the events file's, else 0)",
    )
    parser.add_argument(
        "--show",
        action="store_true",
        help="events:FILE only: open the window and play at the control rate",
    )
    parser.add_argument(
        "--no-auto-anchors",
        action="store_true",
        help="do not set anchors at grasp / release (mark every one with M)",
    )


def _device(args: argparse.Namespace) -> tuple[str, Any]:
    from oneact_gym.teleop.devices import parse_device
    from oneact_gym.teleop.events import EventsDevice

    kind, path = parse_device(args.device)
    if kind == "events":
        check_input_file(path, "--device events:", "events file")
        return kind, EventsDevice(path)
    if kind == "kinesthetic" and args.robot is None:
        raise UserError("--device kinesthetic guides a real arm: give --robot CONFIG")
    if kind in ("keyboard", "spacemouse") and args.robot is not None:
        raise UserError(f"--device {kind} drives a sim task: use --task, not --robot")
    return kind, None


def _sim_session(args: argparse.Namespace, kind: str, device: Any, seed: int) -> Any:
    import gymnasium as gym

    from oneact_gym.envs import ENV_IDS
    from oneact_gym.teleop.devices import KeyboardDevice, SpaceMouseDevice
    from oneact_gym.teleop.session import RecordSession, TeleopDriver
    from oneact_gym.teleop.windows import window_for

    task = args.task or (device.header.get("task") if device is not None else None)
    if task is None:
        raise UserError(
            "choose the task: --task TASK (or record with an events file that names it)"
        )
    show = kind != "events" or args.show
    env = gym.make(
        ENV_IDS[task_name(task)],
        terminate_on_success=False,
        render_mode="human" if show else None,
    )
    window = window_for(env) if show else None
    if kind == "keyboard":
        device = KeyboardDevice(window)
    elif kind == "spacemouse":
        device = SpaceMouseDevice(window)
    driver = TeleopDriver(env, realtime=show)
    session = RecordSession(
        driver,
        device,
        seed=seed,
        out=args.out,
        window=window,
        auto_anchors=not args.no_auto_anchors,
    )
    return session, env, device


def _robot_session(args: argparse.Namespace, kind: str, device: Any, seed: int) -> Any:
    from oneact_gym.envs.franka import FrankaEnv
    from oneact_gym.envs.franka_config import load_config
    from oneact_gym.teleop.devices import TerminalKeys
    from oneact_gym.teleop.kinesthetic import TeachingDriver
    from oneact_gym.teleop.session import RecordSession

    check_input_file(args.robot, "--robot", "config file")
    cfg = load_config(args.robot)
    simulated = cfg.robot.backend == "simulated"
    if kind == "events":
        if not simulated:
            raise UserError(
                "an events file cannot move a real arm: use a config with "
                'robot.backend = "simulated", or --device kinesthetic'
            )
        if not args.show:  # headless: as fast as the CPU allows, same result
            cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, realtime=False))
    if kind == "kinesthetic":
        device = TerminalKeys()  # before the robot: no terminal, nothing connected
    env = FrankaEnv.from_config(cfg)
    driver = TeachingDriver(env, guide=simulated)
    session = RecordSession(
        driver,
        device,
        seed=seed,
        out=args.out,
        auto_anchors=not args.no_auto_anchors,
        source=f"oneact-gym record --robot {args.robot} --device {args.device}",
    )
    return session, env, device


def _check_names_fit(out: str) -> None:
    """Refuse, before the session, an ``--out`` whose demo or event stream (written beside it
    at the end) would pass the file-name limit: the session would be lost."""
    from oneact_gym._io import NAME_MAX
    from oneact_gym.teleop.events import events_path_for

    demo, beside = Path(out), events_path_for(out)
    longest = NAME_MAX - len(os.fsencode(beside.name)) + len(os.fsencode(demo.name))
    for path in (demo, beside):
        size = len(os.fsencode(path.name))
        if size > NAME_MAX:
            raise UserError(
                f"--out {out}: {'its event stream ' if path is beside else ''}{path.name[:24]}... "
                f"would be a {size}-byte file name, over the limit of {NAME_MAX}; choose a "
                f"name of at most {min(longest, NAME_MAX)} bytes"
            )


def _refuse_own_inputs(args: argparse.Namespace) -> None:
    """Neither the demo nor its events file (``X.json`` -> ``X.events.jsonl``, written beside
    it) may be the events file played or the robot config: a re-record into ``--out X.json``
    from ``events:X.events.jsonl`` would replace its own source stream."""
    from oneact_gym.teleop.devices import parse_device
    from oneact_gym.teleop.events import events_path_for

    kind, path = parse_device(args.device)
    refuse_overlap(
        [("--out", args.out), ("--out (its events file)", events_path_for(args.out))],
        [("--device events:", path if kind == "events" else None), ("--robot", args.robot)],
    )


def run(args: argparse.Namespace) -> int:
    """Record; 0 when a demo was kept, 1 when the session ended without one."""
    check_output_file(args.out)
    _check_names_fit(args.out)
    from oneact_gym._io import check_free_space

    # a live session is lost if its files cannot be written at the end: a demo and its event
    # stream take tens of kB, so ask for 1 MB before it starts
    check_free_space(args.out, 1 << 20)
    _refuse_own_inputs(args)
    # one recorder per --out (the demo and its events file); the lock lies beside them
    with output_lock(args.out, folder=False, create=True):
        return _record(args)


def _record(args: argparse.Namespace) -> int:
    """:func:`run` once ``--out`` is checked and locked."""
    kind, device = _device(args)
    if args.show and kind != "events":
        raise UserError("--show is for --device events:FILE (the live devices always show)")
    seed = args.seed
    if seed is None:
        seed = int(device.header.get("seed", 0)) if device is not None else 0
    make = _robot_session if args.robot is not None else _sim_session
    session, env, device = make(args, kind, device, seed)
    try:
        result = session.run()
    finally:
        device.close()
        env.close()
    if result.events_path is not None:
        print(f"events: {result.events_path}")
    if result.demo is None:
        return 1
    verdict = {True: "succeeds", False: "fails", None: "was not checked"}[result.replay_success]
    print(f"kept {result.path}: {len(result.demo)} samples; the replay in its scene {verdict}")
    return 0
