"""Pre- and post-processing of ACT, kept apart from the network (LeRobot's habit).

:class:`ACTProcessor` holds the normalisation statistics of the training data and turns

* a training batch (:class:`~oneact_gym.policies.dataset.ChunkBatch`, metres) into the
  network's normalised inputs and targets;
* a gymnasium Dict observation (single or batched, numpy or torch) into the network's inputs,
  checking every key, shape and dtype with a message that says how to fix the env;
* a normalised predicted chunk back into metres.

The network (:class:`~oneact_gym.policies.act.ACTModel`) never sees physical units; the
statistics never enter its state dict (they are saved in ``policy.json``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from oneact_gym.envs.spaces import is_batched_observation
from oneact_gym.policies.config import ACTConfig
from oneact_gym.policies.dataset import ChunkBatch

__all__ = ["ACTProcessor", "ObservationError", "as_tensor"]


class ObservationError(KeyError):
    """An observation lacks a key the policy reads (the message says how to build the env)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def as_tensor(x: Any) -> Tensor:
    """A tensor view of an array-like (numpy arrays are not copied)."""
    return x if isinstance(x, Tensor) else torch.as_tensor(np.asarray(x))


class ACTProcessor:
    """Normalisation statistics and the observation -> input / output -> metres conversions.

    Args:
        config: the policy's config (which inputs are read: ``use_scene``, ``cameras``,
            ``image_size``).
        state_dim: length of ``state``.
        scene_dim: length of ``scene`` (0: none).
        action_dim: length of one action.
        device: where the statistics' tensors live (the network's device).
        stats: ``{"state"|"scene"|"action": {"mean", "std"}}`` in metres, or ``None`` until set.
    """

    def __init__(
        self,
        config: ACTConfig,
        state_dim: int,
        scene_dim: int,
        action_dim: int,
        device: torch.device,
        stats: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        self.config = config
        self.dims = {"state": int(state_dim), "scene": int(scene_dim), "action": int(action_dim)}
        self.device = device
        self.stats: dict[str, dict[str, np.ndarray]] | None = None
        self._tensors: dict[str, tuple[Tensor, Tensor]] = {}
        if stats is not None:
            self.set_stats(stats)

    # ------------------------------------------------------------------ statistics
    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Set the normalisation statistics (metres); std must be > 0."""
        need = ["state", "action"] + (["scene"] if self.config.use_scene else [])
        out: dict[str, dict[str, np.ndarray]] = {}
        for key in ("state", "scene", "action"):
            if key not in stats:
                if key in need:
                    raise ValueError(f"stats has no {key!r} entry (it needs {need})")
                continue
            mean = np.asarray(stats[key]["mean"], dtype=np.float32).reshape(-1)
            std = np.asarray(stats[key]["std"], dtype=np.float32).reshape(-1)
            dim = self.dims[key]
            if mean.shape != (dim,) or std.shape != (dim,):
                raise ValueError(
                    f"stats[{key!r}] has mean {mean.shape} / std {std.shape}, expected "
                    f"({dim},): the statistics belong to another dataset"
                )
            if not (np.all(np.isfinite(mean)) and np.all(std > 0)):
                raise ValueError(f"stats[{key!r}] must be finite with std > 0")
            out[key] = {"mean": mean, "std": std}
        self.stats = out
        self._move_tensors()

    def stats_record(self) -> dict[str, dict[str, list[float]]]:
        """The statistics as JSON-able lists (what ``policy.json`` stores)."""
        self.require_stats()
        return {
            k: {"mean": v["mean"].tolist(), "std": v["std"].tolist()}
            for k, v in self.stats.items()  # type: ignore[union-attr]
        }

    def require_stats(self) -> None:
        """Raise ``RuntimeError`` (with the fix) when no statistics are set yet."""
        if self.stats is None:
            raise RuntimeError(
                "the policy has no normalisation statistics yet: train it with learn(dataset), "
                "build it with ActionChunkPolicy.from_dataset(path), or load a saved one"
            )

    def to(self, device: torch.device) -> ACTProcessor:
        """Move the statistics' tensors to ``device``; returns ``self``."""
        self.device = device
        self._move_tensors()
        return self

    def _move_tensors(self) -> None:
        self._tensors = {
            k: (
                torch.as_tensor(v["mean"], device=self.device),
                torch.as_tensor(v["std"], device=self.device),
            )
            for k, v in (self.stats or {}).items()
        }

    def normalize(self, key: str, x: Tensor) -> Tensor:
        """``(x - mean) / std`` with the statistics of ``key`` (``state``/``scene``/``action``)."""
        mean, std = self._tensors[key]
        return (x - mean) / std

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        """``x * std + mean``: back to metres."""
        mean, std = self._tensors[key]
        return x * std + mean

    # ------------------------------------------------------------------ conversions
    def batch_inputs(self, batch: ChunkBatch) -> dict[str, Tensor | None]:
        """Normalised network inputs of a (device-resident) training batch."""
        self.require_stats()
        return {
            "state": self.normalize("state", batch.state),
            "scene": self.normalize("scene", batch.scene) if self.config.use_scene else None,
            "images": batch.images if self.config.cameras else None,
            **({"image_points": batch.image_points} if batch.image_points is not None else {}),
        }

    def prefix_inputs(self, prefix: Any, prefix_len: Any = None) -> dict[str, Tensor]:
        """The ``prefix`` / ``prefix_len`` network inputs of committed actions ``(n, P, A)``
        [m] (normalised), checked against ``config.rtc_max_prefix``."""
        x = np.asarray(prefix, dtype=np.float32)
        a_dim = self.dims["action"]
        if x.ndim != 3 or x.shape[2] != a_dim:
            raise ValueError(f"prefix must be (n_envs, P, {a_dim}); got {x.shape}")
        n, P = x.shape[:2]
        lens = np.full(n, P) if prefix_len is None else np.asarray(prefix_len).reshape(-1)
        if lens.shape[0] != n or (lens < 0).any() or (lens > P).any():
            raise ValueError(f"prefix_len must be {n} counts in 0..{P}; got {lens.tolist()}")
        if int(lens.max(initial=0)) > self.config.rtc_max_prefix:
            raise ValueError(
                f"a prefix of {int(lens.max())} actions; this policy was trained with up to "
                f"rtc_max_prefix={self.config.rtc_max_prefix} (0: no prefix input)"
            )
        t = torch.as_tensor(x, device=self.device)
        n_read = torch.as_tensor(lens, dtype=torch.long, device=self.device)
        return {"prefix": self.normalize("action", t), "prefix_len": n_read}

    def observation_inputs(
        self, observation: Mapping[str, Any]
    ) -> tuple[dict[str, Tensor | None], int, bool]:
        """``(inputs, n_envs, batched)`` for a single or batched Dict observation.

        Raises:
            TypeError: not a mapping.
            ObservationError: a key the policy reads is missing (the message names the env
                setting that provides it).
            ValueError: a shape or dtype that does not match what the policy was trained on.
        """
        try:
            batched = is_batched_observation(observation, self.dims["state"])
        except KeyError as exc:
            raise ObservationError(exc.args[0]) from None
        dev = self.device
        state = as_tensor(observation["state"])
        if not batched:
            state = state[None]
        n = state.shape[0]
        inputs: dict[str, Tensor | None] = {
            "state": self.normalize("state", state.to(dev, torch.float32)),
            "scene": None,
            "images": None,
        }
        if self.config.use_scene:
            inputs["scene"] = self.normalize("scene", self._scene(observation, n, batched))
        if self.config.cameras:
            inputs["images"] = self._images(observation, n, batched)
        return inputs, n, batched

    def _scene(self, observation: Mapping[str, Any], n: int, batched: bool) -> Tensor:
        if "scene" not in observation:
            raise ObservationError(
                "observation has no 'scene' key: build the env with obs_mode='state' (or "
                "'both'), or use a policy trained with cameras"
            )
        scene = as_tensor(observation["scene"]).to(self.device, torch.float32)
        if not batched:
            scene = scene[None]
        dim = self.dims["scene"]
        if scene.shape != (n, dim):
            raise ValueError(
                f"observation['scene'] must be ({dim},) per env, got "
                f"{tuple(scene.shape)} for {n} env(s): was the policy trained on this task?"
            )
        return scene

    def _images(self, observation: Mapping[str, Any], n: int, batched: bool) -> Tensor:
        cams = tuple(self.config.cameras)
        if "pixels" not in observation:
            raise ObservationError(
                "observation has no 'pixels' key: build the env with obs_mode='pixels' (or "
                f"'both') and cameras={cams!r}, or use a state policy"
            )
        pix = observation["pixels"]
        h, w = self.config.image_size
        imgs = []
        for cam in cams:
            if cam not in pix:
                raise ObservationError(
                    f"observation['pixels'] has no camera {cam!r} (it has {sorted(pix)}): "
                    f"build the env with cameras={cams!r}"
                )
            img = as_tensor(pix[cam])
            if not batched:
                img = img[None]
            if tuple(img.shape) != (n, h, w, 3) or img.dtype != torch.uint8:
                raise ValueError(
                    f"observation['pixels'][{cam!r}] must be uint8 ({h}, {w}, 3) per env, "
                    f"got {img.dtype} {tuple(img.shape)}: build the env with image_size={h}"
                )
            imgs.append(img)
        return torch.stack(imgs, dim=1).to(self.device)

    def action_chunk(self, prediction: Tensor) -> np.ndarray:
        """The network's normalised ``(n, H, A)`` prediction in metres, float32 numpy."""
        return self.unnormalize("action", prediction).to("cpu", torch.float32).numpy()
