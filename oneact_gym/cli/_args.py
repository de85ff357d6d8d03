"""Argument types and checks shared by the ``oneact-gym`` commands.

Everything here runs before a command does any work, so a bad value costs the user one line
and nothing on disk changes. Nothing here imports torch, pybullet or h5py at import time
(``oneact-gym --help`` imports this module).
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from oneact_gym.tasks import TASKS, canonical_task_name

__all__ = [
    "HelpFormatter",
    "steps_scale_note",
    "UserError",
    "act_overrides",
    "add_backend_arguments",
    "THREADS_HELP",
    "add_workers_argument",
    "default_local_workers",
    "backend_session",
    "check_input_dir",
    "check_input_file",
    "check_output_dir",
    "check_output_file",
    "comma_list",
    "execution_modes",
    "device_name",
    "fraction",
    "nonnegative_float",
    "nonnegative_int",
    "parse_set",
    "positive_float",
    "positive_int",
    "registered_task_list",
    "task_name",
]

T = TypeVar("T")


class UserError(Exception):
    """An error caused by the user's input; printed as one line without a traceback.

    The message names the bad value and says the fix (``--out x: is a file; choose a folder``).
    """


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with ``(default: X)`` after every option that has a meaningful default.

    ``None`` and ``False`` defaults (optional values, flags) are not shown, nor a default the
    help text already describes (it says "default").
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" in text
            or action.default is None
            or action.default is False
            or action.default is argparse.SUPPRESS
            or action.default == []
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


# ---------------------------------------------------------------------- argparse types
def _number(text: str, cast: Callable[[str], T], kind: str) -> T:
    try:
        value = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite {kind}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """``argparse`` type: an integer >= 1."""
    value = _number(text, int, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """``argparse`` type: an integer >= 0 (seeds, counts that may be zero)."""
    value = _number(text, int, "an integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """``argparse`` type: a finite number > 0 (learning rates, distances in metres)."""
    value = _number(text, float, "a number")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value:g}")
    return value


def nonnegative_float(text: str) -> float:
    """``argparse`` type: a finite number >= 0 (durations in seconds)."""
    value = _number(text, float, "a number")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value:g}")
    return value


def fraction(text: str) -> float:
    """``argparse`` type: a number in [0, 1) (a held-out fraction)."""
    value = _number(text, float, "a number")
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {value:g}")
    return value


def task_name(text: str) -> str:
    """``argparse`` type for ``--task``: spelling variants (``pick-and-place``) map onto the
    registered name; an unknown name is refused with the list and how to add a task."""
    try:
        return canonical_task_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("task: ")) from None


def device_name(text: str) -> str:
    """``argparse`` type for ``--device``: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``, and a CUDA
    device must exist here (checked by :func:`oneact_gym.experiments.stages.check_device`, which
    imports
    torch only for a CUDA name)."""
    from oneact_gym.experiments.stages import check_device

    try:
        return check_device(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def comma_list(
    cast: Callable[[str], T], choices: Callable[[], Sequence[str]] | None = None
) -> Callable[[str], tuple[T, ...]]:
    """``argparse`` type: ``"a,b,c"`` -> a non-empty tuple, each item through ``cast`` (an
    ``argparse`` type or a plain converter); ``choices()`` lists the allowed values."""

    def parse(text: str) -> tuple[T, ...]:
        items = [x.strip() for x in text.split(",") if x.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
        out = []
        for item in items:
            try:
                value = cast(item)
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentTypeError(f"{item!r}: {exc}") from None
            except ValueError:
                raise argparse.ArgumentTypeError(f"bad item {item!r} in {text!r}") from None
            if choices is not None and value not in choices():
                raise argparse.ArgumentTypeError(
                    f"{item!r} is not one of {', '.join(map(str, choices()))}"
                )
            out.append(value)
        return tuple(out)

    parse.__name__ = f"list of {getattr(cast, '__name__', 'values')}"
    return parse


def registered_task_list() -> Callable[[str], tuple[str, ...]]:
    """``argparse`` type for ``--tasks push,stack``: registered task names."""
    return comma_list(task_name, choices=lambda: tuple(TASKS))


# ---------------------------------------------------------------------- --set KEY=VALUE
def parse_set(items: Sequence[str], flag: str = "--set") -> dict[str, Any]:
    """``["hidden_dim=256", "lr_schedule=cosine"]`` -> ``{"hidden_dim": 256, ...}``.

    Values are read as JSON (``false``, ``1e-4``, ``[1, 2]``); anything that is not JSON is
    kept as a bare string (``cosine``).
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"{flag} expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value  # bare strings, e.g. lr_schedule=cosine
    return out


# JSON value types a --set value may have, per annotation name of an ACTConfig field
_JSON_TYPES: dict[str, tuple[tuple[type, ...], str]] = {
    "int": ((int,), "an integer"),
    "float": ((int, float), "a number"),
    "bool": ((bool,), "true or false"),
    "str": ((str,), "a string"),
    "None": ((type(None),), "null"),
}


def _check_json_type(key: str, value: Any, annotation: str) -> None:
    """``value`` has a JSON type the field's annotation (``"float | None"``, ...) allows.

    Only the type: ranges and combinations are checked by ``ACTConfig`` itself.
    """
    kinds = [_JSON_TYPES[a.strip()] for a in annotation.split("|") if a.strip() in _JSON_TYPES]
    if not kinds:
        return  # an annotation we do not map: leave it to ACTConfig
    ok = any(
        isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        for types, _ in kinds
    )
    if not ok:
        want = " or ".join(text for _, text in kinds)
        raise UserError(f"--set {key}={json.dumps(value)}: expected {want}")


def act_overrides(items: Sequence[str], *, reserved: dict[str, str]) -> dict[str, Any]:
    """``--set`` items as :class:`~oneact_gym.policies.config.ACTConfig` overrides, keys and
    value types checked before any work (ranges are checked when the config is built).

    Args:
        items: the ``KEY=VALUE`` strings.
        reserved: field -> the flag that sets it instead (``{"cameras": "--cameras"}``).
    """
    import dataclasses

    from oneact_gym.policies.config import ACTConfig

    overrides = parse_set(items)
    fields = {f.name: f for f in dataclasses.fields(ACTConfig)}
    for key, value in overrides.items():
        if key in reserved:
            raise UserError(f"--set {key}: set it with {reserved[key]} instead")
        if key not in fields:
            known = ", ".join(sorted(set(fields) - set(reserved)))
            raise UserError(f"--set {key}: not an ACTConfig field; use one of {known}")
        _check_json_type(key, value, str(fields[key].type))
    return overrides


# ---------------------------------------------------------------------- paths
def _nearest_existing(path: Path) -> Path:
    """``path`` or its closest ancestor that exists (``.`` for a relative path)."""
    probe = path
    while not probe.exists() and not probe.is_symlink() and probe != probe.parent:
        probe = probe.parent
    return probe


def _check_creatable(path: Path, flag: str, what: str) -> None:
    """Raise :class:`UserError` unless ``path`` can be created (or written) by this user."""
    base = _nearest_existing(path.absolute())
    if base != path.absolute() and not base.is_dir():
        raise UserError(
            f"{flag} {path}: {base} is a file, so no {what} can be made under it; "
            "choose a path under a folder"
        )
    folder = base if base.is_dir() else base.parent
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(
            f"{flag} {path}: {folder} is not writable; choose a folder you can write to"
        )


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """An output folder that exists or can be created, checked before any work.

    Raises:
        UserError: ``path`` is a file, lies under a file, or cannot be written.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {p}: is a file, not a folder; choose a folder path")
    _check_creatable(p, flag, "folder")
    return p


def check_output_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """An output file path whose folder exists or can be created, checked before any work.

    Raises:
        UserError: ``path`` is a folder, lies under a file, or cannot be written.
    """
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{flag} {p}: is a folder; give a file path such as {p / 'demo.json'}")
    _check_creatable(p, flag, "file")
    return p


def check_input_file(path: str | os.PathLike, flag: str, what: str = "file", fix: str = "") -> Path:
    """An existing, readable file; ``fix`` is appended to the message of a missing one.

    Raises:
        UserError: it does not exist, is a folder, or cannot be read.
    """
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{flag} {p}: is a folder, not a {what}")
    if not p.is_file():
        raise UserError(f"{flag} {p}: no such {what}{f'; {fix}' if fix else ''}")
    if not os.access(p, os.R_OK):
        raise UserError(f"{flag} {p}: not readable; fix its permissions")
    return p


def check_input_dir(path: str | os.PathLike, flag: str, what: str = "folder") -> Path:
    """An existing folder.

    Raises:
        UserError: it does not exist or is a file.
    """
    p = Path(path)
    if not p.is_dir():
        problem = "is a file" if p.exists() else "does not exist"
        raise UserError(f"{flag} {p}: {problem}; give a {what}")
    return p


def add_backend_arguments(parser: argparse.ArgumentParser) -> None:
    """``--backend {local,ray}`` and ``--ray-address`` (augment, run, bench)."""
    parser.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where replays, evaluations and bench models run: this machine's processes, or "
        'Ray (needs pip install "oneact-gym[ray]"; see docs/scale.md)',
    )
    parser.add_argument(
        "--ray-address",
        default=None,
        help="--backend ray: 'auto' joins the cluster of this node, host:port or "
        "ray://host:10001 a given one (default: start a local Ray instance)",
    )


#: ``--threads`` of the commands that train and evaluate (run, bench)
THREADS_HELP = (
    "torch CPU threads for training and evaluation (default on CPU: training on 2 where the "
    "machine has 2 cores, capped by OMP_NUM_THREADS; evaluation on 1)"
)

#: most augmentation processes a command starts by default (each imports the simulator)
MAX_DEFAULT_WORKERS = 4


def default_local_workers() -> int:
    """Augmentation processes when ``--workers`` is not given and the backend is local: this
    machine's usable cores, at most :data:`MAX_DEFAULT_WORKERS` (100 push replays: 13.9 s on
    one, 7.8 s on two; the dataset is the same for any number)."""
    from oneact_gym._cpus import usable_cpus

    return min(MAX_DEFAULT_WORKERS, usable_cpus())


def add_workers_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--workers`` (default ``None``: :func:`default_local_workers` locally, the cluster's
    CPUs under ``--backend ray``)."""
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help=f"{what} (default: this machine's cores, at most {MAX_DEFAULT_WORKERS}), or Ray "
        "replay actors with --backend ray (default: the cluster's CPUs); the dataset is the "
        "same for any number",
    )


def backend_session(args: argparse.Namespace) -> Any:
    """The context manager that runs a command on ``args.backend`` (yields ``None`` or the
    :class:`~oneact_gym.parallel.backend.RayBackend`).

    Raises:
        UserError: ``--ray-address`` without ``--backend ray``.
    """
    from oneact_gym.parallel.backend import use_backend

    if args.ray_address is not None and args.backend != "ray":
        raise UserError(f"--ray-address {args.ray_address}: needs --backend ray")
    return use_backend(args.backend, args.ray_address)


def steps_scale_note() -> str:
    """``"; x2 for fetch_push; stack: cpu 3000, cpu-pixels 12000"``: the tasks whose default
    training steps differ from the preset's (help text)."""
    from oneact_gym.tasks import TASKS

    scaled = [
        f"x{t.train_steps_scale:g} for {t.name}" for t in TASKS.values() if t.train_steps_scale != 1
    ]
    own = [
        f"{t.name}: " + ", ".join(f"{p} {n}" for p, n in t.train_steps.items())
        for t in TASKS.values()
        if t.train_steps
    ]
    return "".join("; " + part for part in (", ".join(scaled), *own) if part)


def execution_modes(text: str) -> tuple[str, ...]:
    """``argparse`` type of ``--modes`` / ``--rules`` / ``--variants``: names of the one
    execution-mode registry (:func:`oneact_gym.execution.parse_modes`: comma-separated names,
    group names such as ``ensembling``, or ``all``), checked with the registry's one message."""
    from oneact_gym.execution.registry import ModeError, parse_modes

    try:
        return parse_modes(text)
    except ModeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_wandb_arguments(parser: argparse.ArgumentParser) -> None:
    """``--wandb`` and ``--wandb-project``: Weights & Biases beside TensorBoard."""
    parser.add_argument(
        "--wandb",
        action="store_true",
        help="also log to Weights & Biases: the same scalars, hyper-parameters and rollout "
        "videos as TensorBoard ([wandb] extra; WANDB_MODE=offline keeps the run in OUT/wandb)",
    )
    parser.add_argument(
        "--wandb-project", default="oneact-gym", help="the W&B project of --wandb"
    )


def wandb_session(args: argparse.Namespace, out: Any, config: Any = None) -> Any:
    """The W&B run of ``--wandb`` (files in ``out/wandb``), or a block that does nothing."""
    import contextlib
    from pathlib import Path

    if not getattr(args, "wandb", False):
        return contextlib.nullcontext()
    from oneact_gym.policies.tracking import wandb_tracking

    cfg = config if config is not None else {
        k: v if isinstance(v, (int, float, str, bool, type(None))) else str(v)
        for k, v in vars(args).items()
    }
    return wandb_tracking(args.wandb_project, Path(out), config=cfg, name=Path(out).name)
