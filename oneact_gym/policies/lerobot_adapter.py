"""LeRobot policies as our chunk policies: any ``predict_action_chunk`` policy in our wrapper.

:class:`LeRobotChunkPolicy` loads a LeRobot policy folder (what ``lerobot-train`` saves as
``checkpoints/<step>/pretrained_model``: ``config.json``, ``model.safetensors`` and the
``policy_preprocessor.json`` / ``policy_postprocessor.json`` pipelines) and exposes the chunk
policy interface of :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper` and
:func:`~oneact_gym.evaluation.rollouts.evaluate_success`: ``predict_chunk(observation) -> (n_envs,
H, 4)``
and ``action_stats``. Every execution mode (``none``, ``fixed``, ``adaptive``, ``reset``,
``adaptive+reset``, ``chunk_m``, ...) then runs it on our tasks.

Our observation -> LeRobot's features (the names :mod:`oneact_gym.export.lerobot` writes):

* ``state`` (EE position + finger width, metres) -> ``observation.state``
* ``scene`` (object/goal positions, metres) -> ``observation.environment_state``
* ``pixels[<camera>]`` (``H x W x 3`` uint8) -> ``observation.images.<camera>`` (float in [0, 1],
  channels first, as LeRobot's datasets and envs give them)

Only the features the policy's config lists are passed. Normalisation is LeRobot's own: the
saved pre-processor (normalise the inputs, add the batch axis, move to the device) and
post-processor (unnormalise the actions, move to the CPU). ``action_stats`` comes from the
post-processor's statistics (``action`` mean and std), so the adaptive k and the reset cutoff
are in the same normalised units as for our own ACT.

The chunk is the policy's whole ``predict_action_chunk`` output (``chunk_size`` actions for ACT),
returned as absolute targets ``[x, y, z, width]`` [m] -- the action our envs step. A policy that
keeps an observation history inside itself (``n_obs_steps > 1``, e.g. ``DiffusionPolicy``'s
defaults) is refused: its chunks depend on calls the wrapper does not make.

Needs the ``[lerobot]`` extra (LeRobot 0.4 on Python 3.11, which pins torch < 2.11).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["INSTALL_HINT", "LeRobotChunkPolicy", "is_lerobot_policy_dir", "resolve_policy_dir"]

INSTALL_HINT = (
    'LeRobot policies need the extra: pip install "oneact-gym[lerobot]" (LeRobot 0.4 on '
    "Python 3.11 pins torch < 2.11: use its own venv)"
)
_STATE = "observation.state"
_ENV_STATE = "observation.environment_state"
_IMAGES = "observation.images."


def resolve_policy_dir(path: str | os.PathLike) -> Path:
    """The ``pretrained_model`` folder of ``path``: the folder itself, a checkpoint folder, or a
    ``lerobot-train`` output folder (its ``checkpoints/last``).

    Raises:
        FileNotFoundError: none of these holds a LeRobot ``config.json`` + ``model.safetensors``.
    """
    path = Path(path)
    for cand in (path, path / "pretrained_model", path / "checkpoints/last/pretrained_model"):
        if (cand / "config.json").is_file() and (cand / "model.safetensors").is_file():
            return cand
    raise FileNotFoundError(
        f"{path}: no LeRobot policy here (config.json + model.safetensors, in it, in "
        "pretrained_model/ or in checkpoints/last/pretrained_model/)"
    )


def is_lerobot_policy_dir(path: str | os.PathLike) -> bool:
    """Whether ``path`` resolves to a LeRobot policy folder (:func:`resolve_policy_dir`)."""
    try:
        resolve_policy_dir(path)
    except FileNotFoundError:
        return False
    return True


def _require_lerobot() -> Any:
    try:
        import lerobot  # noqa: F401
        from lerobot.configs.policies import PreTrainedConfig
    except ImportError as exc:
        raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
    return PreTrainedConfig


class LeRobotChunkPolicy:
    """A LeRobot policy folder as a chunk policy (``predict_chunk`` + ``action_stats``).

    Args:
        path: the policy folder (see :func:`resolve_policy_dir`).
        device: torch device the policy runs on (``"cpu"``, ``"cuda"``, ...); overrides the
            device saved in the policy's config and processors.

    Attributes:
        policy: the LeRobot policy (``PreTrainedPolicy``).
        chunk_size: actions per chunk.
        cameras: the cameras the policy reads (``observation.images.<camera>``).
        uses_scene: whether it reads ``observation.environment_state``.
        path: the resolved ``pretrained_model`` folder.
    """

    def __init__(self, path: str | os.PathLike, device: str = "cpu") -> None:
        pretrained_config = _require_lerobot()
        import torch
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.path = resolve_policy_dir(path)
        self.device = str(device)
        cfg = pretrained_config.from_pretrained(self.path)
        cfg.device = self.device
        if int(getattr(cfg, "n_obs_steps", 1)) > 1:
            raise ValueError(
                f"{self.path}: {cfg.type} policy with n_obs_steps={cfg.n_obs_steps} keeps an "
                "observation history between calls; train it with n_obs_steps=1 to run it here"
            )
        if not hasattr(get_policy_class(cfg.type), "predict_action_chunk"):
            raise TypeError(f"{self.path}: {cfg.type} policies have no predict_action_chunk")
        self.policy = get_policy_class(cfg.type).from_pretrained(self.path, config=cfg)
        self.policy.to(self.device).eval()
        device_override = {"device_processor": {"device": self.device}}
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            cfg,
            pretrained_path=str(self.path),
            preprocessor_overrides=device_override,
        )
        self._torch = torch
        features = dict(cfg.input_features)
        self.cameras = tuple(k[len(_IMAGES) :] for k in features if k.startswith(_IMAGES))
        self.uses_scene = _ENV_STATE in features
        self.uses_state = _STATE in features
        self.chunk_size = int(cfg.chunk_size)
        self.config = cfg
        self.action_stats = self._action_stats()

    def _action_stats(self) -> dict[str, np.ndarray] | None:
        for step in getattr(self.postprocessor, "steps", []):
            stats = getattr(step, "stats", None)
            if isinstance(stats, Mapping) and "action" in stats:
                act = stats["action"]
                if "mean" in act and "std" in act:
                    return {
                        "mean": np.asarray(act["mean"], dtype=np.float32).reshape(-1),
                        "std": np.asarray(act["std"], dtype=np.float32).reshape(-1),
                    }
        return None

    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keyword arguments of an env whose observations this policy reads:
        ``obs_mode`` (``state``, ``pixels`` or ``both``) and, with cameras, ``image_size``."""
        if not self.cameras:
            return {"obs_mode": "state"}
        shape = self.config.input_features[f"{_IMAGES}{self.cameras[0]}"].shape
        return {"obs_mode": "both" if self.uses_scene else "pixels", "image_size": int(shape[-1])}

    def weights_key(self) -> str:
        """16 hex digits of the sha256 of ``model.safetensors`` (the evaluation cache key)."""
        h = hashlib.sha256()
        with open(self.path / "model.safetensors", "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()[:16]

    def to_batch(self, observation: Mapping[str, Any]) -> dict[str, Any]:
        """Our (batched) observation as LeRobot's unnormalised feature dict of CPU tensors.

        Raises:
            KeyError: the observation lacks a key the policy reads (names the key and the fix).
        """
        torch = self._torch
        batch: dict[str, Any] = {}
        if self.uses_state:
            batch[_STATE] = torch.as_tensor(np.asarray(observation["state"], dtype=np.float32))
        if self.uses_scene:
            if "scene" not in observation:
                raise KeyError(
                    "the LeRobot policy reads observation.environment_state but the observation "
                    "has no 'scene': build the env with obs_mode='state' or 'both'"
                )
            batch[_ENV_STATE] = torch.as_tensor(np.asarray(observation["scene"], dtype=np.float32))
        pixels = observation.get("pixels", {}) if self.cameras else {}
        for cam in self.cameras:
            if cam not in pixels:
                raise KeyError(
                    f"the LeRobot policy reads camera {cam!r} but the observation has "
                    f"{sorted(pixels)}: build the env with obs_mode='pixels' or 'both'"
                )
            img = torch.as_tensor(np.asarray(pixels[cam]))
            batch[f"{_IMAGES}{cam}"] = img.permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return batch

    def predict_chunk(self, observation: Mapping[str, Any]) -> np.ndarray:
        """``(n_envs, H, 4)`` float32 absolute targets [m] for a batched observation (``(H, 4)``
        for one observation whose ``state`` is 1-D)."""
        single = np.ndim(observation["state"]) == 1
        if single:
            observation = {
                k: (
                    {c: np.asarray(v)[None] for c, v in val.items()}
                    if k == "pixels"
                    else np.asarray(val)[None]
                )
                for k, val in observation.items()
            }
        with self._torch.inference_mode():
            batch = self.preprocessor(self.to_batch(observation))
            chunk = self.policy.predict_action_chunk(batch)
            chunk = self.postprocessor(chunk)
        out = chunk.detach().cpu().numpy().astype(np.float32)
        return out[0] if single else out
