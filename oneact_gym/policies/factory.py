"""Load any saved chunk policy: ours (``policy.json`` + ``weights.pt``), an exported ``.onnx``
file (run by onnxruntime) or a LeRobot folder.

The factory lives with what it makes (LeRobot's ``policies/factory.py`` habit); ``oneact-gym
eval`` and ``bench --policy`` both call :func:`load_chunk_policy`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["load_chunk_policy", "weights_key"]


def weights_key(model_dir: str | os.PathLike) -> str:
    """Short hash identifying a saved policy's weights (16 hex digits of its ``policy.json``'s
    ``weights_sha256``; empty when the folder has none)."""
    path = Path(model_dir) / "policy.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return ""
    return str(record.get("weights_sha256", ""))[:16] if isinstance(record, dict) else ""


def load_chunk_policy(path: str | os.PathLike, device: str) -> tuple[Any, dict, str, str]:
    """``(policy, env_kwargs, weights_key, kind)`` of a saved policy folder, ours or LeRobot's.

    ``env_kwargs`` are the observation settings of the env the policy reads (``obs_mode``,
    ``image_size``); ``kind`` names the policy for reports.
    """
    from oneact_gym.policies.lerobot_adapter import is_lerobot_policy_dir

    if str(path).endswith(".onnx") and Path(path).is_file():
        return _load_onnx(Path(path))
    if is_lerobot_policy_dir(path):
        from oneact_gym.policies.lerobot_adapter import LeRobotChunkPolicy

        policy = LeRobotChunkPolicy(path, device="cpu" if device == "auto" else device)
        return policy, policy.env_kwargs(), policy.weights_key(), f"LeRobot {policy.config.type}"
    import tempfile

    from oneact_gym._outputs import OutputInUseError, snapshot_folder
    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy
    from oneact_gym.policies.serialization import resolve_saved

    folder = resolve_saved(path)
    # a training may be rewriting the folder (best/ at each better validation): the policy,
    # its record and the cache key must all come from one save of it
    with tempfile.TemporaryDirectory(prefix=".oneact-gym-eval-") as tmp:
        try:
            snap = snapshot_folder(folder, tmp, _weights_match_record, tries=25)
        except OutputInUseError:
            # never consistent: a folder whose files disagree for good (the loader says how),
            # or one rewritten without pause (the loader reads it through one handle)
            snap = folder
        try:
            ours = ActionChunkPolicy.load(snap, device=device)
        except (OSError, ValueError) as exc:  # name the user's folder, not the copy
            if snap == folder or str(snap) not in str(exc):
                raise
            raise ValueError(str(exc).replace(str(snap), str(folder))) from None
    cfg = ours.config
    kw: dict = {"obs_mode": "state"}
    if cfg.cameras:
        # the envs take one side [px]; the config holds (height, width) of square images
        kw = {"obs_mode": "both" if cfg.use_scene else "pixels", "image_size": cfg.image_size[0]}
    # the key of the weights loaded, not of what the folder holds by now
    return ours, kw, str(ours.weights_sha256 or "")[:16], "oneact-gym ACT"


def _load_onnx(path: Path) -> tuple[Any, dict, str, str]:
    """An exported policy (``oneact-gym export POLICY OUT.onnx --format onnx``), run by
    onnxruntime on one thread; its cache key is the file's own hash."""
    from oneact_gym.policies.onnx_policy import OnnxChunkPolicy
    from oneact_gym.policies.serialization import sha256_file

    policy = OnnxChunkPolicy(path)
    kw: dict = {"obs_mode": "state"}
    if policy.cameras:
        size = policy.meta.get("image_size") or [96]
        kw = {"obs_mode": "both" if "scene" in policy.inputs else "pixels",
              "image_size": int(size[0])}  # fmt: skip
    return policy, kw, sha256_file(path)[:16], "ONNX (onnxruntime)"


def _weights_match_record(folder: Path) -> bool:
    """Whether ``folder``'s ``weights.pt`` is the file its ``policy.json`` names by hash (a
    record without the hash, or files that do not parse, are left to the loader's checks)."""
    from oneact_gym.policies.serialization import CONFIG_FILE, WEIGHTS_FILE, sha256_file

    try:
        expected = json.loads((folder / CONFIG_FILE).read_text()).get("weights_sha256")
        return not expected or sha256_file(folder / WEIGHTS_FILE) == expected
    except (OSError, ValueError, AttributeError):
        return True
