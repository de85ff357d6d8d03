"""Policies out of Python: an ACT policy as one ONNX file, run by onnxruntime ([onnx] extra).

:func:`export_onnx` writes the chunk head -- the network at inference (``z = 0``) with its
normalisation inside: raw observations in, the action chunk in metres out -- as an ONNX graph
(``torch.onnx.export``, the dynamo exporter, opset 18), with a batch axis of any size. The
policy's description (task, inputs, cameras, image size, chunk size, the action statistics)
goes into the file's metadata, so the file alone is a policy.

:class:`OnnxChunkPolicy` runs such a file with onnxruntime and is one of our chunk policies:
``predict_chunk(obs) -> (n_envs, H, 4)`` with ``action_stats``, so it goes inside
:class:`~oneact_gym.wrappers.TemporalEnsembleWrapper`, :func:`~oneact_gym.evaluation.
evaluate_success`, ``oneact-gym eval OUT.onnx`` and the hardware env's examples.

Inputs of the graph (``n`` envs): ``state`` ``(n, 4)`` float32 [m]; ``scene`` ``(n, S)`` float32
[m] where the policy reads the scene vector; ``images`` ``(n, n_cams, h, w, 3)`` uint8, the
cameras in the policy's order, where it reads cameras. Output: ``chunk`` ``(n, H, 4)`` float32
[m].
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ONNX_FORMAT", "OnnxChunkPolicy", "export_onnx"]

#: the ``oneact_gym`` metadata entry's format version
ONNX_FORMAT = 1
_META_KEY = "oneact_gym"
_INSTALL = 'pip install "oneact-gym[onnx]"'


def _need(module: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"ONNX policies need {module} ({_INSTALL})") from exc


def _head(policy: Any) -> Any:
    """The policy's network at inference with its normalisation, as one ``nn.Module``."""
    import torch

    proc, model = policy.processor, policy.model
    use_scene, cams = bool(policy.config.use_scene), tuple(policy.config.cameras)

    class ChunkHead(torch.nn.Module):
        """The processor's own normalisation around the network (its statistics become
        constants of the graph)."""

        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, state: Any, *rest: Any) -> Any:
            it = iter(rest)
            kw = {"state": proc.normalize("state", state)}
            if use_scene:
                kw["scene"] = proc.normalize("scene", next(it))
            if cams:
                kw["images"] = next(it)
            return proc.unnormalize("action", self.model(**kw)[0])

    return ChunkHead().eval()


def export_onnx(policy: Any, path: str | os.PathLike, opset: int = 18) -> Path:
    """Write ``policy`` (an :class:`~oneact_gym.policies.ActionChunkPolicy`) as an ONNX file.

    Args:
        policy: a trained policy (its normalisation statistics are needed).
        path: the ``.onnx`` file to write (atomically).
        opset: the ONNX opset.

    Returns:
        ``path``.
    """
    import torch

    from oneact_gym._io import atomic_write

    _need("onnx")
    _need("onnxscript")
    policy.processor.require_stats()
    cpu = policy.to("cpu") if str(policy.device) != "cpu" else policy
    head = _head(cpu)
    cfg = cpu.config
    names, example = ["state"], [torch.zeros(2, cpu.processor.dims["state"])]
    if cfg.use_scene:
        names.append("scene")
        example.append(torch.zeros(2, cpu.processor.dims["scene"]))
    if cfg.cameras:
        h, w = cfg.image_size
        names.append("images")
        example.append(torch.zeros(2, len(cfg.cameras), h, w, 3, dtype=torch.uint8))
    n = torch.export.Dim("n", min=1, max=4096)
    dims = ({0: n}, tuple({0: n} for _ in names[1:]))  # forward(state, *rest)
    meta = {
        "format": ONNX_FORMAT,
        "task": cpu.task,
        "inputs": names,
        "cameras": list(cfg.cameras),
        "image_size": list(cfg.image_size) if cfg.cameras else None,
        "chunk_size": int(cfg.chunk_size),
        "state_dim": int(cpu.processor.dims["state"]),
        "scene_dim": int(cpu.processor.dims["scene"]) if cfg.use_scene else None,
        "action_stats": {k: np.asarray(v).tolist() for k, v in cpu.action_stats.items()},
        "trained_steps": int(getattr(cpu, "num_timesteps", 0)),
    }

    def write(tmp: str) -> None:
        import warnings

        import onnx

        # the exporter's progress notes, warnings and optimiser log lines are not the user's
        optimiser = logging.getLogger("onnxscript")
        level = optimiser.level
        optimiser.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
                warnings.simplefilter("ignore")
                program = torch.onnx.export(
                    head, tuple(example), input_names=names, output_names=["chunk"],
                    dynamic_shapes=dims, dynamo=True, opset_version=opset, verbose=False,
                )  # fmt: skip
        finally:
            optimiser.setLevel(level)
        proto = program.model_proto
        entry = proto.metadata_props.add()
        entry.key, entry.value = _META_KEY, json.dumps(meta)
        onnx.save(proto, tmp)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, write)
    return path


class OnnxChunkPolicy:
    """An exported policy run by onnxruntime: ``predict_chunk(obs) -> (n_envs, H, 4)`` [m].

    Args:
        path: a file written by :func:`export_onnx` (``oneact-gym export POLICY OUT.onnx
            --format onnx``).
        threads: onnxruntime's intra-op threads (1: one core, as our evaluation runs).

    Raises:
        ValueError: not an ONNX file of ours (the message says what it is).
    """

    def __init__(self, path: str | os.PathLike, threads: int = 1) -> None:
        ort = _need("onnxruntime")
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such ONNX file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(self.path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime's own error types
            first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise ValueError(f"{self.path}: not a readable ONNX model ({first})") from exc
        raw = self.session.get_modelmeta().custom_metadata_map.get(_META_KEY)
        if raw is None:
            raise ValueError(
                f"{self.path}: an ONNX model without oneact-gym's metadata: export it with "
                "oneact-gym export POLICY OUT.onnx --format onnx"
            )
        meta = json.loads(raw)
        if int(meta.get("format", 0)) > ONNX_FORMAT:
            raise ValueError(
                f"{self.path}: written by a newer oneact-gym (format {meta['format']}); upgrade"
            )
        self.meta = meta
        self.task: str | None = meta.get("task")
        self.inputs: tuple[str, ...] = tuple(meta["inputs"])
        self.cameras: tuple[str, ...] = tuple(meta.get("cameras") or ())
        self.chunk_size = int(meta["chunk_size"])
        self.action_stats = {k: np.asarray(v, np.float32) for k, v in meta["action_stats"].items()}

    def __repr__(self) -> str:
        what = f"cameras {list(self.cameras)}" if self.cameras else "state input"
        return f"OnnxChunkPolicy({self.path.name}, task={self.task!r}, {what}, H={self.chunk_size})"

    def predict_chunk(self, observation: Mapping[str, Any]) -> np.ndarray:
        """The next ``H`` targets per env, ``(n_envs, H, 4)`` float32 [m] (single or batched
        Dict observations, as :meth:`ActionChunkPolicy.predict_chunk`)."""
        state = np.asarray(observation["state"], dtype=np.float32)
        batched = state.ndim == 2
        feed: dict[str, np.ndarray] = {"state": state if batched else state[None]}
        if "scene" in self.inputs:
            if "scene" not in observation:
                raise KeyError("observation has no 'scene' key: build the env with a state mode")
            scene = np.asarray(observation["scene"], dtype=np.float32)
            feed["scene"] = scene if batched else scene[None]
        if "images" in self.inputs:
            if "pixels" not in observation:
                raise KeyError(
                    f"observation has no 'pixels' key: build the env with obs_mode='pixels' "
                    f"and cameras={self.cameras!r}"
                )
            pix = observation["pixels"]
            imgs = [np.asarray(pix[c], dtype=np.uint8) for c in self.cameras]
            stacked = np.stack(imgs, axis=1 if batched else 0)
            feed["images"] = stacked if batched else stacked[None]
        return self.session.run(["chunk"], feed)[0]
