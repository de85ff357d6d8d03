"""Weights & Biases beside TensorBoard (issue 27, 4): `train --wandb` and `run --wandb` in
WANDB_MODE=offline hold the same scalars and hyper-parameters as the TensorBoard events, read
back from both files; rollout videos reach both."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("wandb", reason='W&B tracking needs the [wandb] extra')

from oneact_gym.policies.synthetic import write_synthetic_dataset  # noqa: E402

TINY = ["--set", "hidden_dim=32", "n_heads=2", "dim_feedforward=64", "chunk_size=8"]
OG = [sys.executable, "-m", "oneact_gym"]
OFFLINE = {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_DISABLE_GIT": "true"}


def _wandb_records(run_file: Path) -> list:
    """The records of an offline run's ``run-*.wandb`` file: W&B's 7-byte header, then a
    LevelDB-style log (32 KiB blocks; records of crc32, length, type 1 full / 2 first /
    3 middle / 4 last) of ``wandb_internal_pb2.Record`` protobufs."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = run_file.read_bytes()
    assert data[:4] == b":W&B", data[:8]
    block, pos, pending, out = 32768, 7, b"", []
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if kind == 0:  # the zero padding at a block's end
            pos += left
            continue
        chunk, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind == 1:
            out.append(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        else:
            out.append(pending + chunk)
            pending = b""
    return [pb.Record.FromString(b) for b in out]


def _wandb_run(folder: Path) -> tuple[dict, dict, set]:
    """(history: key -> {step: value}, config: key -> value, media keys) of the one run."""
    (run_file,) = folder.glob("wandb/offline-run-*/run-*.wandb")
    history: dict[str, dict[int, float]] = {}
    config: dict[str, object] = {}
    media: set[str] = set()
    for rec in _wandb_records(run_file):
        kind = rec.WhichOneof("record_type")
        if kind == "history":
            items = {i.key or "/".join(i.nested_key): i.value_json for i in rec.history.item}
            step = int(json.loads(items.pop("_step")))
            for k, v in items.items():
                if k.startswith("_"):
                    continue
                value = json.loads(v)
                if isinstance(value, dict) and value.get("_type") == "video-file":
                    media.add(k)
                elif k.endswith("/_type") and value == "video-file":  # a video, flattened
                    media.add(k.removesuffix("/_type"))
                elif isinstance(value, (int, float)):
                    history.setdefault(k, {})[step] = float(value)
        elif kind == "config":
            for i in rec.config.update:
                config[i.key or "/".join(i.nested_key)] = json.loads(i.value_json)
    return history, config, media


def _tensorboard(run_dir: Path) -> tuple[dict, set]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    scalars = {t: {e.step: e.value for e in acc.Scalars(t)} for t in acc.Tags()["scalars"]}
    return scalars, set(acc.Tags()["images"])


def test_train_wandb_offline_holds_the_tensorboard_scalars_and_hparams(tmp_path):
    data = write_synthetic_dataset(tmp_path / "data", n_episodes=6, length=12)
    out = tmp_path / "m"
    r = subprocess.run(
        [*OG, "train", "--data", str(data), "--out", str(out), "--steps", "12", "--val-every",
         "4", "--no-progress", "--wandb", *TINY],
        capture_output=True, text=True, timeout=300, env={**os.environ, **OFFLINE},
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    tb, _ = _tensorboard(out / "runs" / "act_1")
    wb, config, _ = _wandb_run(out)
    assert {"loss/l1", "loss/kl", "val/l1", "lr"} <= set(tb)
    assert set(tb) == set(wb)  # every TensorBoard scalar, no other
    for tag, series in tb.items():
        assert sorted(series) == sorted(wb[tag]), tag
        for step, value in series.items():
            assert wb[tag][step] == pytest.approx(value, rel=1e-6), (tag, step)
    assert config["hidden_dim"] == 32 and config["total_steps"] == 12 and config["task"] == "push"


def test_run_wandb_offline_has_every_modes_scalars_and_videos_in_both(tmp_path):
    out = tmp_path / "R"
    r = subprocess.run(
        [*OG, "run", "--task", "push", "--demos", "3", "--steps", "3", "--episodes", "2",
         "--modes", "none,adaptive+reset", "--videos", "1", "--max-steps", "10",
         "--no-progress", "--wandb", "--out", str(out)],
        capture_output=True, text=True, timeout=600, env={**os.environ, **OFFLINE},
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    wb, _, media = _wandb_run(out)
    for mode in ("none", "adaptive_reset"):
        tb, images = _tensorboard(out / "runs" / f"eval_{mode}_1")
        assert "eval/rollout" in images  # the rollout video, an animated image in TensorBoard
        assert f"eval_{mode}/eval/rollout" in media
        for tag, series in tb.items():
            assert wb[f"eval_{mode}/{tag}"] == pytest.approx(series), tag
    tb, _ = _tensorboard(out / "runs" / "act_1")
    for tag, series in tb.items():
        assert wb[tag] == pytest.approx(series), tag
