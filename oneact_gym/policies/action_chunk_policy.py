"""``ActionChunkPolicy``: ACT held the way one holds a stable-baselines3 model.

It owns the network (:class:`~oneact_gym.policies.act.ACTModel`), the pre/post-processing of
its inputs and outputs (:class:`~oneact_gym.policies.processor.ACTProcessor`: the normalisation
statistics of its training data) and the description of the observations it reads; it turns
gymnasium Dict observations into action chunks in physical units (metres)::

    policy = ActionChunkPolicy.from_dataset("data/push", preset="cpu")
    policy.learn("data/push", total_steps=3000, out_dir="models/push")
    chunk = policy.predict_chunk(obs)          # (n_envs, H, 4) absolute EE targets + widths
    action, _ = policy.predict(obs)            # the chunk's first action, every call
    policy.save("models/push/final"); ActionChunkPolicy.load("models/push")   # best checkpoint

The inputs are chosen by the observation keys it is built with: ``state`` always; ``scene``
(object/goal positions) for the state-input variant; ``pixels/<cam>`` for the camera variant.
Training lives in :mod:`oneact_gym.policies.training`, the file format in
:mod:`oneact_gym.policies.serialization`, checkpoints in :mod:`oneact_gym.policies.checkpoint`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from gymnasium import spaces
from torch import Tensor

from oneact_gym._outputs import writes_output
from oneact_gym._version import __version__
from oneact_gym.envs.spaces import is_batched_observation
from oneact_gym.envs.spaces import observation_space as policy_space
from oneact_gym.policies._policy_check import check_policy_record
from oneact_gym.policies.act import ACTModel, kl_divergence, masked_l1, rtc_training_inputs
from oneact_gym.policies.checkpoint import Checkpoint, load_checkpoint
from oneact_gym.policies.config import ACTConfig, make_config
from oneact_gym.policies.dataset import ChunkBatch, ChunkDataset
from oneact_gym.policies.devices import resolve_device, torch_threads
from oneact_gym.policies.processor import ACTProcessor, ObservationError
from oneact_gym.policies.serialization import (
    FORMAT_NAME,
    FORMAT_VERSION,
    read_policy,
    resolve_saved,
    write_policy_folder,
)
from oneact_gym.policies.training import (
    TrainResult,
    TrainSettings,
    check_dataset,
    check_resume,
    train,
)
from oneact_gym.tasks import TASKS, canonical_task_name

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = [
    "ActionChunkPolicy",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ObservationError",
    "resolve_device",
    "torch_threads",
]


def _check_space(config: ACTConfig, space: spaces.Dict) -> None:
    """Raise ``ValueError`` (with the fix) unless ``space`` has every input ``config`` reads."""
    scene = space.spaces.get("scene")
    if config.use_scene and (scene is None or int(scene.shape[0]) == 0):
        raise ValueError(
            "the config reads the 'scene' vector but the observation space has no 'scene' "
            "key: build the env with obs_mode='state' (or 'both'), or set use_scene=False"
        )
    if not config.cameras:
        return
    pix = space.spaces.get("pixels")
    if not isinstance(pix, spaces.Dict):
        raise ValueError(
            f"the config reads cameras {list(config.cameras)} but the observation space "
            "has no 'pixels' key: build the env with obs_mode='pixels' (or 'both'), or "
            "set cameras=()"
        )
    for cam in config.cameras:
        if cam not in pix.spaces:
            raise ValueError(
                f"the observation space has no camera {cam!r} (it has {list(pix.spaces)}): "
                f"build the env with cameras={tuple(config.cameras)!r}"
            )
        shape = tuple(pix[cam].shape)
        if shape != (*config.image_size, 3):
            raise ValueError(
                f"camera {cam!r} gives {shape} images but the config says "
                f"image_size={config.image_size}: build the env with "
                f"image_size={config.image_size[0]} or set image_size to match"
            )


def _task_key(name: str) -> str:
    try:
        return canonical_task_name(name)
    except ValueError:  # a task this process never registered: compare the spelling
        return name.strip().lower().replace("-", "_").replace(" ", "_")


class ActionChunkPolicy:
    """An ACT policy: observations -> chunks of H absolute EE targets [m] + gripper widths [m].

    Args:
        observation_space: the env's Dict observation space (``state`` Box(4), optional ``scene``
            Box(S), optional ``pixels`` Dict of Box(h, w, 3) uint8).
        action_space: the env's Box(4) action space (only its shape is used).
        config: an :class:`ACTConfig`; ``None`` builds one from ``preset`` with every camera of
            the observation space (or the state-input variant when there are none).
        preset: preset name used when ``config`` is ``None`` (``"cpu"`` or ``"paper"``).
        stats: normalisation statistics ``{"state"|"scene"|"action": {"mean", "std"}}`` in
            metres; ``None`` until :meth:`learn` computes them from its dataset.
        task: task name recorded with the policy.
        device: ``"auto"``, ``"cpu"``, ``"cuda"``...
        seed: seeds the weight initialisation (and the default training seed).
        load_pretrained: fetch the ImageNet backbone weights that ``config.pretrained_backbone``
            asks for; ``False`` when the weights come from a file anyway (:meth:`load`,
            :meth:`from_checkpoint`), so nothing is downloaded.
        **overrides: :class:`ACTConfig` fields changed from the preset.

    Attributes:
        num_timesteps: gradient steps the weights were trained for.
        train_result: what the last :meth:`learn` call learned (``None`` before one).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box | None = None,
        config: ACTConfig | None = None,
        *,
        preset: str = "cpu",
        stats: Mapping[str, Mapping[str, Any]] | None = None,
        task: str | None = None,
        device: str | torch.device = "auto",
        seed: int = 0,
        load_pretrained: bool = True,
        **overrides: Any,
    ) -> None:
        if (
            not isinstance(observation_space, spaces.Dict)
            or "state" not in observation_space.spaces
        ):
            raise ValueError(
                "observation_space must be a gymnasium Dict space with a 'state' key (the env's "
                f"observation space), got {observation_space!r}"
            )
        pix = observation_space.spaces.get("pixels")
        if config is None:
            cams = tuple(pix.spaces) if isinstance(pix, spaces.Dict) else ()
            cams = tuple(overrides.pop("cameras", cams))
            size = overrides.pop("image_size", None)
            if size is None:
                known = isinstance(pix, spaces.Dict) and cams and cams[0] in pix.spaces
                size = tuple(pix[cams[0]].shape[:2]) if known else 96
            config = make_config(preset, cameras=cams, image_size=size, **overrides)
        elif overrides:
            config = config.replace(**overrides)
        _check_space(config, observation_space)
        self.config: ACTConfig = config
        self.task = task
        self.seed = int(seed)
        self.device = resolve_device(device)
        self.num_timesteps = 0
        #: the SHA-256 of the weights file this policy was loaded from (``None``: not loaded)
        self.weights_sha256: str | None = None
        self.train_result: TrainResult | None = None
        self.state_dim = int(observation_space["state"].shape[0])
        scene_space = observation_space.spaces.get("scene")
        self.scene_dim = int(scene_space.shape[0]) if scene_space is not None else 0
        self.action_dim = int(action_space.shape[0]) if action_space is not None else 4
        # what the policy reads: only shapes matter, so no bounds
        self.observation_space = policy_space(
            scene_dim=self.scene_dim if config.use_scene else 0,
            cameras=config.cameras,
            image_size=config.image_size,
            state_dim=self.state_dim,
            bounded=False,
        )
        self.action_space = action_space
        self._build_model(pretrained=config.pretrained_backbone and load_pretrained)
        self.processor = ACTProcessor(
            config, self.state_dim, self.scene_dim, self.action_dim, self.device, stats
        )
        self._dataset_cache: ChunkDataset | None = None

    def _build_model(self, pretrained: bool) -> None:
        cfg = self.config
        if pretrained != cfg.pretrained_backbone:
            cfg = dataclasses.replace(cfg, pretrained_backbone=pretrained)
        # seed the initialisation without touching the global RNG
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.model = ACTModel(cfg, self.state_dim, self.scene_dim, self.action_dim)
        self.model.to(self.device)
        self.model.eval()

    # ------------------------------------------------------------------ other constructors
    @staticmethod
    def observation_space_of(dataset: ChunkDataset) -> spaces.Dict:
        """The observation space (unbounded) that matches a dataset's arrays."""
        return policy_space(
            scene_dim=dataset.scene_dim,
            cameras=dataset.cameras,
            image_size=dataset.image_size or 96,
            state_dim=dataset.state_dim,
            bounded=False,
        )

    @classmethod
    def from_dataset(
        cls,
        dataset: str | os.PathLike | ChunkDataset,
        preset: str = "cpu",
        config: ACTConfig | None = None,
        *,
        cameras: Sequence[str] | None = None,
        device: str | torch.device = "auto",
        seed: int = 0,
        **overrides: Any,
    ) -> ActionChunkPolicy:
        """A policy shaped for a dataset, with its normalisation statistics.

        Args:
            dataset: a dataset folder or an already loaded :class:`ChunkDataset`.
            preset: ``"cpu"`` or ``"paper"`` (ignored when ``config`` is given).
            config: a full config instead of a preset.
            cameras: cameras to read; ``None`` uses every camera of the dataset (none for a
                state dataset: the state-input variant), ``()`` forces the state-input variant.
            device: torch device (``"auto"``: CUDA if available).
            seed: initialisation and default training seed.
            **overrides: :class:`ACTConfig` fields changed from the preset.
        """
        if isinstance(dataset, ChunkDataset):
            ds = dataset
            if cameras is not None and tuple(cameras) != ds.cameras:
                missing = [c for c in cameras if c not in ds.cameras]
                if missing:
                    raise ValueError(f"the loaded dataset has no images for cameras {missing}")
        else:
            want = tuple(cameras) if cameras is not None else None
            if config is not None:
                want = config.cameras
            ds = ChunkDataset.from_folder(dataset, cameras=want)
        cams = ds.cameras if cameras is None else tuple(cameras)
        if config is None:
            size = ds.image_size or (96, 96)
            config = make_config(preset, cameras=cams, image_size=size, **overrides)
        elif overrides:
            config = config.replace(**overrides)
        policy = cls(
            cls.observation_space_of(ds),
            spaces.Box(-np.inf, np.inf, shape=(ds.action_dim,), dtype=np.float32),
            config,
            stats=ds.compute_stats(),
            task=ds.task,
            device=device,
            seed=seed,
        )
        policy._dataset_cache = ds
        return policy

    @classmethod
    def from_record(
        cls, record: Mapping[str, Any], device: str | torch.device = "auto"
    ) -> ActionChunkPolicy:
        """An untrained policy with the config, inputs and stats of a saved record (the weights
        come from a file afterwards, so no pretrained backbone is fetched)."""
        config = check_policy_record(record, "the policy record")
        io = record["io"]
        space = policy_space(
            scene_dim=int(io["scene_dim"]),
            cameras=config.cameras,
            image_size=config.image_size,
            state_dim=int(io["state_dim"]),
            bounded=False,
        )
        action = spaces.Box(-np.inf, np.inf, shape=(int(io["action_dim"]),), dtype=np.float32)
        policy = cls(
            space,
            action,
            config,
            stats=record["stats"],
            task=record.get("task"),
            device=device,
            seed=int(record.get("seed", 0)),
            load_pretrained=False,
        )
        policy.num_timesteps = int(record.get("trained_steps", 0))
        return policy

    @classmethod
    def from_checkpoint(
        cls, out_dir: str | os.PathLike | Checkpoint, device: str | torch.device = "auto"
    ) -> ActionChunkPolicy:
        """The policy of a training checkpoint (``<out_dir>/checkpoints/last.pt``, or
        ``prev.pt`` with a warning when ``last.pt`` is unusable, or a ``.pt`` file, or a
        :class:`~oneact_gym.policies.checkpoint.Checkpoint` already loaded) with its weights;
        ``learn(..., out_dir=out_dir, resume=True)`` then continues the run."""
        ckpt = out_dir if isinstance(out_dir, Checkpoint) else load_checkpoint(out_dir)
        policy = cls.from_record(ckpt.record, device=device)
        policy.model.load_state_dict(ckpt.state["model"])
        policy.num_timesteps = ckpt.step
        return policy

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        device: str | torch.device = "auto",
        env: gym.Env | None = None,
    ) -> ActionChunkPolicy:
        """Load a policy written by :meth:`save` (or the best one of a training ``--out``).

        Args:
            path: the policy folder, or a training output folder (loads ``path/best``).
            device: torch device for the weights.
            env: if given, checked with :meth:`check_env` (observation keys and shapes, and
                that it runs the policy's task).
        """
        saved = read_policy(path)  # every key and tensor shape checked, nothing built yet
        policy = cls.from_record(saved.record, device=device)
        policy.model.load_state_dict(saved.state)
        policy.model.eval()
        policy.weights_sha256 = saved.record.get("weights_sha256")
        if env is not None:
            policy.check_env(env)
        return policy

    resolve_saved = staticmethod(resolve_saved)

    # ------------------------------------------------------------------ statistics
    @property
    def stats(self) -> dict[str, dict[str, np.ndarray]] | None:
        """Normalisation statistics ``{"state"|"scene"|"action": {"mean", "std"}}`` [m]."""
        return self.processor.stats

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Set the normalisation statistics (metres); std must be > 0."""
        self.processor.set_stats(stats)

    @property
    def action_stats(self) -> dict[str, np.ndarray]:
        """``{"mean": (4,), "std": (4,)}`` of the training actions in metres (std >= 1e-2)."""
        self.processor.require_stats()
        return {k: v.copy() for k, v in self.stats["action"].items()}  # type: ignore[index]

    @property
    def chunk_size(self) -> int:
        """H, the number of actions per predicted chunk."""
        return self.config.chunk_size

    # ------------------------------------------------------------------ training
    def model_inputs(self, batch: ChunkBatch) -> dict[str, Tensor | None]:
        """Normalised network inputs of a (device-resident) training batch."""
        return self.processor.batch_inputs(batch)

    def compute_loss(self, batch: ChunkBatch, use_posterior: bool = True) -> dict[str, Tensor]:
        """ACT's loss on a batch: masked L1 on normalised actions + ``kl_weight`` * KL.

        With ``use_posterior=False`` the CVAE encoder is skipped and z = 0 (the inference path;
        used for validation), so ``kl`` is 0.

        With ``config.aux_scene_weight > 0`` the total also holds that weight times the L1 error
        of the auxiliary scene prediction from the images (``"aux_scene"``, normalised units).

        Returns:
            ``{"l1", "kl", "total"}`` (and ``"aux_scene"``) scalar tensors.
        """
        inputs = self.model_inputs(batch)
        target = self.processor.normalize("action", batch.action)
        aux_w = self.config.aux_scene_weight
        extra = {"return_aux": True} if aux_w > 0 else {}
        loss_pad = batch.is_pad
        if self.config.rtc_max_prefix > 0 and use_posterior:  # training-time RTC
            prefix, d, loss_pad = rtc_training_inputs(self.config, target, batch.is_pad)
            extra = {**extra, "prefix": prefix, "prefix_len": d}
        if use_posterior:
            out = self.model(**inputs, actions=target, is_pad=batch.is_pad, **extra)
            kl = kl_divergence(out[1], out[2])
        else:
            out = self.model(**inputs, **extra)
            kl = out[0].new_zeros(())
        l1 = masked_l1(out[0], target, loss_pad)
        losses = {"l1": l1, "kl": kl, "total": l1 + self.config.kl_weight * kl}
        if aux_w > 0 and out[3] is not None:
            scene = self.processor.normalize("scene", batch.scene)
            losses["aux_scene"] = torch.nn.functional.l1_loss(out[3], scene)
            losses["total"] = losses["total"] + aux_w * losses["aux_scene"]
        return losses

    @writes_output("out_dir", main_only=True)  # one writer per --out; rank 0 only
    def learn(
        self,
        dataset: str | os.PathLike | ChunkDataset,
        total_steps: int,
        eval_env: gym.Env | None = None,
        eval_every: int = 1000,
        progress_bar: bool = True,
        tensorboard_log: str | os.PathLike | None = "runs/",
        tb_log_name: str = "act",
        *,
        resume: bool = False,
        callback: Any = None,
        **kwargs: Any,
    ) -> ActionChunkPolicy:
        """Train for ``total_steps`` gradient steps (counted from 0, also when resuming).

        Before training, the statistics come from the checkpoint (``resume``) or, when the
        policy has none, from the dataset; the task from the dataset when unset. Afterwards
        :attr:`train_result` holds what the run learned and :attr:`num_timesteps` its steps.

        Args:
            dataset: a dataset folder or a loaded :class:`ChunkDataset`.
            total_steps: the step count to reach.
            eval_env: an env for the periodic success-rate evaluation (``None``: none).
            eval_every: steps between those evaluations.
            progress_bar: show the training bar (plain lines when the output is not a
                terminal).
            tensorboard_log: TensorBoard root (``None``: no logging).
            tb_log_name: run name prefix under ``tensorboard_log``.
            resume: continue from ``<out_dir>/checkpoints/last.pt`` (``prev.pt`` when that is
                unusable); with no checkpoint it raises ``FileNotFoundError`` rather than start
                over over an earlier run's ``best/``.
            callback: see :func:`oneact_gym.policies.training.train`.
            **kwargs: the other :class:`~oneact_gym.policies.training.TrainSettings` fields
                (``out_dir``, ``checkpoint_every``, ``val_fraction``, ``seed``, ``verbose``...).

        Returns:
            ``self``.
        """
        settings = TrainSettings(
            eval_every=eval_every,
            progress_bar=progress_bar,
            tensorboard_log=tensorboard_log,
            tb_log_name=tb_log_name,
            **kwargs,
        )
        if total_steps < 0:
            raise ValueError(f"total_steps must be >= 0, got {total_steps}")
        if resume and settings.out_dir is None:
            raise ValueError("resume=True needs out_dir (where the checkpoint lives)")
        ckpt = load_checkpoint(settings.out_dir) if resume else None  # type: ignore[arg-type]
        ds = self._training_data(dataset, settings.progress_bar)
        check_dataset(self, ds)
        if ckpt is not None:
            check_resume(ckpt, self, ds)
            self.set_stats(ckpt.record["stats"])
        elif self.stats is None:
            self.set_stats(ds.compute_stats())
        if self.task is None:
            self.task = ds.task
        self.train_result = train(
            self, ds, total_steps, settings, eval_env=eval_env, callback=callback, resume_from=ckpt
        )
        self.num_timesteps = self.train_result.steps
        return self

    def _training_data(
        self, dataset: str | os.PathLike | ChunkDataset, progress: bool
    ) -> ChunkDataset:
        if isinstance(dataset, (str, os.PathLike)):
            cache = self._dataset_cache
            if cache is not None and cache.source and Path(cache.source) == Path(dataset):
                dataset = cache
        self._dataset_cache = None  # do not keep a large dataset alive after training
        if isinstance(dataset, ChunkDataset):
            return dataset
        return ChunkDataset.from_folder(dataset, cameras=self.config.cameras, progress=progress)

    @property
    def train_summary(self) -> dict[str, Any] | None:
        """:attr:`train_result` as a plain dict (``None`` before training), for scripts."""
        return None if self.train_result is None else dataclasses.asdict(self.train_result)

    # ------------------------------------------------------------------ inference
    def predict_chunk(
        self,
        observation: Mapping[str, Any],
        prefix: Any = None,
        prefix_len: Any = None,
    ) -> np.ndarray:
        """Predict the next H actions, ``(n_envs, H, 4)`` float32 in metres (z = 0).

        Args:
            observation: the env's Dict observation, single (``state`` (4,)) or batched
                (``state`` (n, 4)); numpy arrays or torch tensors; images uint8 (h, w, 3) or
                (n, h, w, 3).
            prefix: ``(n_envs, P, 4)`` committed actions [m] (entry ``j`` for chunk position
                ``j``), for a policy trained with ``rtc_max_prefix > 0``; ``None``: none.
            prefix_len: ``(n_envs,)`` how many of each env's prefix to read (default all ``P``).
        """
        self.processor.require_stats()
        inputs, _, _ = self.processor.observation_inputs(observation)
        if prefix is not None:
            inputs = {**inputs, **self.processor.prefix_inputs(prefix, prefix_len)}
        was_training = self.model.training
        self.model.eval()
        try:
            with torch.inference_mode(), torch_threads(self._inference_threads()):
                pred, _, _ = self.model(**inputs)
                chunk = self.processor.action_chunk(pred)
        finally:
            self.model.train(was_training)
        return chunk

    def sample_chunks(
        self, observation: Mapping[str, Any], n_samples: int, rng: Any = None
    ) -> np.ndarray:
        """``n_samples`` chunks per env, ``(n_envs, n_samples, H, 4)`` float32 in metres, decoded
        from latents ``z ~ N(0, I)`` (the CVAE prior) instead of ``z = 0``.

        The :class:`~oneact_gym.wrappers.bidirectional.ChunkSampler` protocol (what ``bid``
        needs). ``rng``: a ``numpy.random.Generator`` or a seed; the latents are drawn with numpy,
        so the same ``rng`` state gives the same samples on every device.
        """
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be an int >= 1, got {n_samples!r}")
        rng = np.random.default_rng(rng)
        self.processor.require_stats()
        inputs, n_envs, _ = self.processor.observation_inputs(observation)
        z = rng.standard_normal((n_envs * n_samples, self.config.latent_dim))
        rep = {
            k: None if v is None else v.repeat_interleave(n_samples, dim=0)
            for k, v in inputs.items()
        }
        was_training = self.model.training
        self.model.eval()
        try:
            with torch.inference_mode(), torch_threads(self._inference_threads()):
                zt = torch.as_tensor(z, dtype=torch.float32, device=self.device)
                pred, _, _ = self.model(**rep, z=zt)
                chunks = self.processor.action_chunk(pred)
        finally:
            self.model.train(was_training)
        return chunks.reshape(n_envs, n_samples, *chunks.shape[1:])

    def _inference_threads(self) -> int | None:
        # A batch-1 query of the state-input network takes 1.3-1.4 ms on one or two threads
        # when the machine is idle, but with another torch job running a spinning second OpenMP
        # thread took it to 7-180 ms on the 2-core machine (docs/act.md). Camera models keep
        # torch's setting: their convolutions need both cores for < 40 ms.
        if self.device.type == "cpu" and not self.config.cameras:
            return 1
        return None

    def predict(
        self,
        observation: Mapping[str, Any],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style: the first action of a fresh chunk, ``((4,) or (n, 4), None)``.

        The policy is stateless (every call queries the network; ``state`` and
        ``episode_start`` are accepted and ignored) and deterministic (z = 0). Executing chunks
        open-loop or ensembling them is the job of
        :class:`oneact_gym.wrappers.TemporalEnsembleWrapper`.
        """
        del state, episode_start, deterministic
        first = self.predict_chunk(observation)[:, 0]
        batched = is_batched_observation(observation, self.state_dim)
        return (first if batched else first[0]), None

    # ------------------------------------------------------------------ devices
    def to(self, device: str | torch.device) -> ActionChunkPolicy:
        """Move the policy to ``device``; returns ``self``."""
        self.device = resolve_device(device)
        self.model.to(self.device)
        self.processor.to(self.device)
        return self

    # ------------------------------------------------------------------ save / describe
    def io_spec(self) -> dict[str, Any]:
        """What the policy reads and writes: observation keys, sizes, cameras, image size."""
        keys = ["state"] + (["scene"] if self.config.use_scene else [])
        keys += [f"pixels/{c}" for c in self.config.cameras]
        return {
            "observation_keys": keys,
            "state_dim": self.state_dim,
            "scene_dim": self.scene_dim,
            "action_dim": self.action_dim,
            "cameras": list(self.config.cameras),
            "image_size": list(self.config.image_size),
            "chunk_size": self.config.chunk_size,
        }

    def describe(self, trained_steps: int | None = None) -> dict[str, Any]:
        """The JSON record saved beside the weights (``trained_steps``: default
        :attr:`num_timesteps`)."""
        stats = self.processor.stats_record()
        steps = self.num_timesteps if trained_steps is None else trained_steps
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "io": self.io_spec(),
            "task": self.task,
            "seed": self.seed,
            "trained_steps": int(steps),
            "stats": stats,
            "versions": {
                "oneact_gym": str(__version__),
                "torch": str(torch.__version__),
            },
        }

    def save(self, path: str | os.PathLike, trained_steps: int | None = None) -> Path:
        """Write the policy as a folder: ``weights.pt`` (the network's state dict), then
        ``policy.json`` (format version, config, inputs, stats, weights hash), each atomically.
        ``trained_steps`` is recorded (default :attr:`num_timesteps`). Returns the folder."""
        return write_policy_folder(path, self.describe(trained_steps), self.model.state_dict())

    # ------------------------------------------------------------------ checks
    def check_env(self, env: Any) -> None:
        """Raise ``ValueError`` (with the fix) unless ``env`` gives what the policy reads
        (:meth:`check_observation_space`) and runs the task it was trained on."""
        self.check_observation_space(env.observation_space)
        spec = getattr(getattr(env, "unwrapped", env), "task_spec", None)
        name = getattr(spec, "name", None)
        if name is None or self.task is None or _task_key(name) == _task_key(self.task):
            return
        mine = TASKS.get(_task_key(self.task))
        build = f"gym.make({mine.env_id!r}, ...)" if mine is not None else "an env of that task"
        raise ValueError(
            f"the env runs task {name!r} but the policy was trained on {self.task!r}: build "
            f"{build}, or load a policy trained on {name!r}"
        )

    def check_observation_space(self, space: spaces.Space) -> None:
        """Raise ``ValueError`` (with the fix) unless ``space`` provides what the policy reads."""
        if not isinstance(space, spaces.Dict):
            raise ValueError(f"expected a Dict observation space, got {space!r}")
        for key, sub in self.observation_space.spaces.items():
            if key not in space.spaces:
                hint = {
                    "scene": "build the env with obs_mode='state' (or 'both')",
                    "pixels": "build the env with obs_mode='pixels' (or 'both') and "
                    f"cameras={tuple(self.config.cameras)!r}",
                }.get(key, "pass the env the policy was trained for")
                raise ValueError(f"the env's observation has no {key!r} key: {hint}")
            if key == "pixels":
                for cam, box in sub.spaces.items():
                    if cam not in space["pixels"].spaces:
                        raise ValueError(
                            f"the env has no camera {cam!r} (it has "
                            f"{list(space['pixels'].spaces)}): build it with "
                            f"cameras={tuple(self.config.cameras)!r}"
                        )
                    got = tuple(space["pixels"][cam].shape)
                    if got != tuple(box.shape):
                        raise ValueError(
                            f"camera {cam!r} gives {got} images, the policy was trained on "
                            f"{tuple(box.shape)}: build the env with image_size={box.shape[0]}"
                        )
            elif tuple(space[key].shape) != tuple(sub.shape):
                raise ValueError(
                    f"the env's {key!r} has shape {tuple(space[key].shape)}, the policy expects "
                    f"{tuple(sub.shape)}: was it trained on another task (policy task "
                    f"{self.task!r})?"
                )

    def __repr__(self) -> str:
        c = self.config
        variant = f"cameras={list(c.cameras)}" if c.cameras else "state-input"
        return (
            f"ActionChunkPolicy(task={self.task!r}, {variant}, use_scene={c.use_scene}, "
            f"chunk={c.chunk_size}, hidden={c.hidden_dim}, steps={self.num_timesteps}, "
            f"device={self.device})"
        )
