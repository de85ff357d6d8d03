"""Checks of a saved policy before anything is built from it: every key of ``policy.json``
(type, range, agreement between ``config``, ``io`` and ``stats``) and the weights' tensor
shapes against the network that record describes, built on torch's ``meta`` device (no
memory). Each failure is one ``ValueError`` line naming the file, the key and the fix.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import torch

from oneact_gym.policies.config import ACTConfig

__all__ = ["MAX_IO_DIM", "check_policy_record", "check_state_dict", "expected_shapes"]

#: the largest state / scene / action vector a record may declare
MAX_IO_DIM = 4096
_SHA256 = re.compile(r"[0-9a-f]{64}")
_FIX = "the file was edited or is not a policy of this oneact-gym: save the policy again"


def _int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _fail(where: str, key: str, problem: str) -> ValueError:
    return ValueError(f"{where}: {key} {problem}; {_FIX}")


def _dims(record: Mapping[str, Any], where: str) -> dict[str, int]:
    io = record.get("io")
    if not isinstance(io, Mapping):
        raise _fail(where, "io", f"must be an object of input sizes, got {io!r:.60}")
    dims = {}
    for key, low in (("state_dim", 1), ("scene_dim", 0), ("action_dim", 1)):
        value = io.get(key)
        if not _int(value) or not low <= value <= MAX_IO_DIM:
            raise _fail(
                where, f"io.{key}", f"must be an integer in {low}..{MAX_IO_DIM}, got {value!r:.60}"
            )
        dims[key.removesuffix("_dim")] = value
    return dims


def _config(record: Mapping[str, Any], where: str) -> ACTConfig:
    raw = record.get("config")
    if not isinstance(raw, Mapping):
        raise _fail(where, "config", f"must be an object of ACT settings, got {raw!r:.60}")
    for key in ("cameras", "image_size"):
        value = raw.get(key, [])
        if key == "image_size" and _int(value):
            continue
        if not isinstance(value, list) or not all(
            isinstance(v, str) if key == "cameras" else _int(v) for v in value
        ):
            kind = "names" if key == "cameras" else "integers"
            raise _fail(where, f"config.{key}", f"must be a list of {kind}, got {value!r:.60}")
    try:
        return ACTConfig.from_dict(raw)
    except (ValueError, TypeError) as exc:
        raise _fail(where, "config", f"is invalid ({exc})") from None


def _check_io(record: Mapping[str, Any], config: ACTConfig, where: str) -> None:
    """The ``io`` entries that repeat the config must agree with it."""
    io = record["io"]
    for key, want in (
        ("cameras", list(config.cameras)),
        ("image_size", list(config.image_size)),
        ("chunk_size", config.chunk_size),
    ):
        if key in io and io[key] != want:
            raise _fail(where, f"io.{key}", f"is {io[key]!r:.60} but config says {want!r}")
    if config.use_scene and io["scene_dim"] == 0:
        raise _fail(where, "io.scene_dim", "is 0 but config.use_scene is true")


def _check_stats(
    record: Mapping[str, Any], dims: Mapping[str, int], config: ACTConfig, where: str
) -> None:
    stats = record.get("stats")
    if not isinstance(stats, Mapping):
        raise _fail(
            where, "stats", f"must be an object of normalisation statistics, got {stats!r:.60}"
        )
    need = ["state", "action"] + (["scene"] if config.use_scene else [])
    for key in ("state", "scene", "action"):
        entry = stats.get(key)
        if entry is None and key not in need:
            continue
        if not isinstance(entry, Mapping):
            raise _fail(
                where, f"stats.{key}", f"must be an object with mean and std, got {entry!r:.60}"
            )
        for part in ("mean", "std"):
            values = entry.get(part)
            ok = isinstance(values, list) and len(values) == dims[key]
            ok = ok and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in values
            )
            if not ok:
                raise _fail(
                    where,
                    f"stats.{key}.{part}",
                    f"must be a list of {dims[key]} finite numbers, got {values!r:.60}",
                )
            if part == "std" and not all(v > 0 for v in values):
                raise _fail(where, f"stats.{key}.std", "must be > 0 everywhere")


def check_policy_record(record: Any, where: str) -> ACTConfig:
    """Raise ``ValueError`` (one line: ``where``, the key, the fix) unless ``record`` is a
    complete policy record of a known format version; returns its config.

    Every key :meth:`ActionChunkPolicy.from_record
    <oneact_gym.policies.ActionChunkPolicy.from_record>` reads is checked for presence, type
    and range, sizes against sane bounds (:data:`oneact_gym.policies.config.MAX_SIZES`,
    :data:`MAX_IO_DIM`), and ``io`` / ``stats`` against ``config``.
    """
    from oneact_gym.policies._format import check_record

    if not isinstance(record, Mapping):
        raise _fail(where, "the record", f"must be a JSON object, got a {type(record).__name__}")
    version = record.get("format_version")
    if not _int(version):
        raise _fail(where, "format_version", f"must be an integer, got {version!r:.60}")
    try:
        check_record(record)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    dims = _dims(record, where)
    config = _config(record, where)
    _check_io(record, config, where)
    _check_stats(record, dims, config, where)
    task = record.get("task")
    if task is not None and not isinstance(task, str):
        raise _fail(where, "task", f"must be a task name or null, got {task!r:.60}")
    for key in ("seed", "trained_steps"):
        value = record.get(key, 0)
        if not _int(value) or not 0 <= value < 2**63:
            raise _fail(where, key, f"must be an integer >= 0, got {value!r:.60}")
    sha = record.get("weights_sha256")
    if sha is not None and not (isinstance(sha, str) and _SHA256.fullmatch(sha)):
        raise _fail(where, "weights_sha256", f"must be 64 hex digits, got {sha!r:.80}")
    return config


def expected_shapes(config: ACTConfig, dims: Mapping[str, int]) -> dict[str, tuple[int, ...]]:
    """Name -> shape of every tensor in the state dict of the network ``config`` and ``dims``
    (``{"state", "scene", "action"}`` sizes) describe, built on the ``meta`` device: nothing is
    allocated and no random number is drawn."""
    import dataclasses

    from oneact_gym.policies.act import ACTModel

    cfg = dataclasses.replace(config, pretrained_backbone=False)  # nothing to download
    with torch.random.fork_rng(devices=[]), torch.device("meta"):
        model = ACTModel(cfg, dims["state"], dims["scene"], dims["action"])
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def check_state_dict(state: Any, record: Mapping[str, Any], config: ACTConfig, where: str) -> None:
    """Raise ``ValueError`` (one line naming ``where``) unless ``state`` is a dict of finite
    tensors with exactly the names and shapes of the network ``record`` describes."""
    fix = "the weights belong to another policy or were replaced: save the policy again"
    if not isinstance(state, Mapping):
        raise ValueError(f"{where}: holds a {type(state).__name__}, not a state dict; {fix}")
    bad = [k for k, v in state.items() if not (isinstance(k, str) and torch.is_tensor(v))]
    if bad:
        raise ValueError(f"{where}: entry {str(bad[0])[:60]!r} is not a named tensor; {fix}")
    want = expected_shapes(config, _dims(record, where))
    missing = [k for k in want if k not in state]
    extra = [k for k in state if k not in want]
    if missing or extra:
        what = f"no tensor {missing[0]!r}" if missing else f"an unknown tensor {extra[0][:60]!r}"
        raise ValueError(
            f"{where}: {what} ({len(missing)} missing, {len(extra)} unknown for the network "
            f"policy.json describes); {fix}"
        )
    for key, shape in want.items():
        got = tuple(state[key].shape)
        if got != shape:
            raise ValueError(
                f"{where}: tensor {key!r} has shape {got}, policy.json's config and io need "
                f"{shape}; {fix}"
            )
        t = state[key]
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ValueError(f"{where}: tensor {key!r} holds NaN or infinite values; {fix}")
