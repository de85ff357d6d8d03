"""The CPU camera preset: encoder options of ACTConfig, the network they build, random shifts,
old policies loading with the old encoder, and the preset run and bench pick."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from act_helpers import TINY, _one_torch_thread  # noqa: F401

from oneact_gym.policies import ActionChunkPolicy, ChunkDataset
from oneact_gym.policies.act import ACTModel
from oneact_gym.policies.config import (
    PRESET_DEFAULT_STEPS,
    PRESET_IMAGE_SIZE,
    PRESETS,
    ACTConfig,
    default_preset,
    make_config,
)
from oneact_gym.policies.synthetic import write_synthetic_dataset
from oneact_gym.policies.vision import SpatialSoftmax, random_shift

CAMS = ("wrist", "iso")


@pytest.fixture(scope="module")
def pixel_ds(tmp_path_factory):
    d = write_synthetic_dataset(
        tmp_path_factory.mktemp("px"), n_episodes=3, length=10, cameras=CAMS, image_size=32
    )
    return ChunkDataset.from_folder(d)


def _obs(ds, rows):
    return {
        "state": ds.state[rows].numpy(),
        "pixels": {c: ds.images[rows, j].numpy() for j, c in enumerate(ds.cameras)},
    }


def test_preset_is_registered_with_steps_and_image_size():
    cfg = make_config("cpu-pixels", cameras=CAMS)
    assert "cpu-pixels" in PRESETS and PRESET_DEFAULT_STEPS["cpu-pixels"] > 0
    assert cfg.image_size == (PRESET_IMAGE_SIZE["cpu-pixels"],) * 2 == (64, 64)
    assert (cfg.backbone, cfg.image_tokens, cfg.pretrained_backbone) == \
        ("resnet18-layer1", "camera", False)
    assert cfg.random_shift > 0 and not cfg.use_scene
    assert make_config("paper", cameras=CAMS).image_size == (96, 96)
    assert make_config("paper", cameras=CAMS).backbone == "resnet18"


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"backbone": "vgg"}, "backbone must be one of"),
        ({"image_tokens": "pool"}, "image_tokens must be one of"),
        ({"random_shift": -1}, "random_shift must be an integer"),
        ({"random_shift": 1.5}, "random_shift must be an integer"),
        ({"n_keypoints": 0}, "n_keypoints must be a positive integer"),
        ({"backbone": "conv", "pretrained_backbone": True}, "pretrained_backbone=false"),
        ({"cameras": CAMS, "image_size": 32, "random_shift": 9}, "at most 8"),
        ({"cameras": CAMS, "image_size": 32, "backbone": "resnet18-layer3"}, None),
    ],
)
def test_encoder_fields_are_validated(fields, match):
    if match is None:
        assert ACTConfig(**fields).backbone == "resnet18-layer3"
        return
    with pytest.raises(ValueError, match=match):
        ACTConfig(**fields)


def test_old_config_dicts_mean_the_resnet18_grid():
    old = ACTConfig(cameras=CAMS).to_dict()
    for key in ("backbone", "image_tokens", "n_keypoints", "random_shift"):
        old.pop(key)
    cfg = ACTConfig.from_dict(old)
    assert (cfg.backbone, cfg.image_tokens, cfg.random_shift) == ("resnet18", "grid", 0)
    new = make_config("cpu-pixels", cameras=CAMS)
    assert ACTConfig.from_dict(json.loads(json.dumps(new.to_dict()))) == new


@pytest.mark.parametrize(
    "fields, n_tokens",
    [
        (dict(backbone="conv", image_tokens="keypoints", n_keypoints=5), 2 * 5),
        (dict(backbone="conv", image_tokens="keypoints", n_keypoints=5, shared_backbone=True), 10),
        (dict(backbone="resnet18-layer2", image_tokens="grid"), 2 * 4 * 4),
        (dict(backbone="conv", image_tokens="grid"), 2 * 8 * 8),
        (dict(backbone="resnet18-layer1", image_tokens="keypoints", n_keypoints=3), 6),
        (dict(backbone="conv", image_tokens="camera", n_keypoints=5), 2),
        (dict(backbone="conv", image_tokens="camera", shared_backbone=True), 2),
    ],
)
def test_encoders_give_the_expected_tokens(fields, n_tokens):
    cfg = ACTConfig(**TINY, cameras=CAMS, image_size=32, pretrained_backbone=False, **fields)
    model = ACTModel(cfg, state_dim=4).eval()
    images = torch.randint(0, 256, (3, 2, 32, 32, 3), dtype=torch.uint8)
    assert model._image_tokens(images).shape == (3, n_tokens, cfg.hidden_dim)
    chunk, mu, logvar = model(torch.zeros(3, 4), images=images)
    assert chunk.shape == (3, cfg.chunk_size, 4) and mu is None
    n_backbones = 1 if cfg.shared_backbone else 2
    assert len(model.backbones) == n_backbones


def test_spatial_softmax_finds_the_bright_spot():
    ss = SpatialSoftmax(1, 1)
    with torch.no_grad():
        ss.proj.weight.fill_(1.0)
        ss.proj.bias.zero_()
        ss.log_temperature.fill_(-4.0)  # sharp: the argmax cell dominates
    f = torch.zeros(1, 1, 5, 9)
    f[0, 0, 4, 0] = 10.0  # bottom row, left column
    np.testing.assert_allclose(ss(f)[0, 0].detach().numpy(), [-1.0, 1.0], atol=1e-3)


def test_random_shift_is_seeded_bounded_and_zero_is_identity():
    x = torch.arange(2 * 3 * 16 * 16, dtype=torch.float32).reshape(2, 3, 16, 16)
    assert random_shift(x, 0) is x
    torch.manual_seed(3)
    a = random_shift(x, 2)
    torch.manual_seed(3)
    b = random_shift(x, 2)
    assert torch.equal(a, b) and a.shape == x.shape
    # every output pixel is an input pixel of the same image and channel, at most 2 px away
    for n in range(2):
        inner = a[n, :, 4:12, 4:12]
        hits = [
            (r, c)
            for r in range(-2, 3)
            for c in range(-2, 3)
            if torch.equal(inner, x[n, :, 4 + r : 12 + r, 4 + c : 12 + c])
        ]
        assert len(hits) == 1


def _gather_shift(images, pad):
    """random_shift as first written (edge pad, one advanced-indexing gather): the reference."""
    n, _, h, w = images.shape
    padded = torch.nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (n, 2))
    rows = offsets[:, :1] + torch.arange(h)[None]
    cols = offsets[:, 1:] + torch.arange(w)[None]
    batch = torch.arange(n)[:, None, None]
    return padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)


@pytest.mark.parametrize("channels_last", [False, True])
def test_random_shift_matches_the_gather_reference_on_bytes_and_floats(channels_last):
    raw = torch.randint(0, 256, (5, 3, 12, 10), dtype=torch.uint8)
    if channels_last:
        raw = raw.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    torch.manual_seed(7)
    ref = _gather_shift(raw.float(), 3)
    torch.manual_seed(7)
    on_bytes = random_shift(raw, 3)
    assert on_bytes.dtype == torch.uint8 and torch.equal(on_bytes.float(), ref)
    torch.manual_seed(7)
    assert torch.equal(random_shift(raw.float() / 255.0, 3), ref / 255.0)


def test_shift_only_in_training_and_learn_save_load_round_trip(pixel_ds, tmp_path):
    kw = {**TINY, "n_keypoints": 4, "random_shift": 2, "lr_backbone": 1e-3}
    p = ActionChunkPolicy.from_dataset(pixel_ds, preset="cpu-pixels", device="cpu", seed=1, **kw)
    assert p.config.image_size == (32, 32) and p.config.backbone == "resnet18-layer1"
    before = p.predict_chunk(_obs(pixel_ds, [0, 1]))
    torch.manual_seed(0)
    again = p.predict_chunk(_obs(pixel_ds, [0, 1]))
    np.testing.assert_array_equal(before, again)  # inference draws no shift
    p.learn(pixel_ds, 6, progress_bar=False, tensorboard_log=None, val_fraction=0.0)
    after = p.predict_chunk(_obs(pixel_ds, [0, 1]))
    assert not np.allclose(before, after)
    q = ActionChunkPolicy.from_dataset(pixel_ds, preset="cpu-pixels", device="cpu", seed=1, **kw)
    q.learn(pixel_ds, 6, progress_bar=False, tensorboard_log=None, val_fraction=0.0)
    np.testing.assert_array_equal(q.predict_chunk(_obs(pixel_ds, [0, 1])), after)  # seeded
    loaded = ActionChunkPolicy.load(p.save(tmp_path / "pol"), device="cpu")
    assert loaded.config == p.config
    np.testing.assert_array_equal(loaded.predict_chunk(_obs(pixel_ds, [0, 1])), after)


def test_a_saved_policy_without_the_new_fields_loads_as_resnet18(pixel_ds, tmp_path):
    p = ActionChunkPolicy.from_dataset(
        pixel_ds, preset="cpu", device="cpu", pretrained_backbone=False, **TINY
    )
    folder = p.save(tmp_path / "old")
    record = json.loads((folder / "policy.json").read_text())
    for key in ("backbone", "image_tokens", "n_keypoints", "random_shift"):
        record["config"].pop(key)
    (folder / "policy.json").write_text(json.dumps(record))
    loaded = ActionChunkPolicy.load(folder, device="cpu")
    assert loaded.config.backbone == "resnet18" and loaded.config.image_tokens == "grid"
    np.testing.assert_array_equal(
        loaded.predict_chunk(_obs(pixel_ds, [0])), p.predict_chunk(_obs(pixel_ds, [0]))
    )


def test_default_preset_follows_cuda(monkeypatch):
    assert default_preset("state", cuda=True)[0] == "cpu"
    assert default_preset("pixels", cuda=True)[0] == "paper"
    assert default_preset("pixels", cuda=False)[0] == "cpu-pixels"
    from oneact_gym.experiments.run import RunConfig

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = RunConfig(obs="pixels")
    assert (cfg.preset, cfg.image_size, cfg.steps) == ("cpu-pixels", 64, 6000)
    assert "no CUDA" in cfg.preset_reason
    assert cfg.model_config().backbone == "resnet18-layer1"
    named = RunConfig(obs="pixels", preset="paper")
    assert (named.preset, named.image_size, named.preset_reason) == ("paper", 96, "named")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert RunConfig(obs="pixels").preset == "paper"
    assert RunConfig(obs="state").preset == "cpu"


def test_bench_picks_the_camera_preset_for_its_input(monkeypatch):
    from dataclasses import replace

    from oneact_gym.experiments.bench.grid import BUDGETS, BenchConfig

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert (BenchConfig().preset, BenchConfig().image_size) == ("cpu", 96)
    cfg = BenchConfig(obs="pixels")
    assert (cfg.preset, cfg.image_size) == ("cpu-pixels", 64)
    # what `bench --budget cpu --obs pixels` builds: preset and size follow the new input
    cfg = replace(BUDGETS["cpu"], obs="pixels", preset=None, image_size=None)
    assert (cfg.preset, cfg.image_size) == ("cpu-pixels", 64)
    assert BUDGETS["paper"].preset == "paper"  # named: also on a CPU
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert BenchConfig(obs="pixels").preset == "paper"


def _bench_cfg(*argv: str):
    from oneact_gym.cli import build_parser
    from oneact_gym.cli.bench import bench_config

    return bench_config(build_parser("bench").parse_args(["bench", *argv]))


def test_bench_trains_a_camera_preset_with_its_own_steps(monkeypatch):
    from oneact_gym.experiments.bench.grid import BUDGETS, PRESET_BENCH_STEPS

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    state = _bench_cfg("--budget", "cpu")
    assert (state.preset, state.steps) == ("cpu", PRESET_BENCH_STEPS["cpu"])
    pixels = _bench_cfg("--budget", "cpu", "--obs", "pixels")
    assert (pixels.preset, pixels.image_size) == ("cpu-pixels", 64)
    assert pixels.steps == PRESET_BENCH_STEPS["cpu-pixels"]
    assert pixels.steps["push"] > state.steps["push"]  # 6000: where push pixels plateau
    given = _bench_cfg("--budget", "cpu", "--obs", "pixels", "--steps", "123")
    assert set(given.steps.values()) == {123}
    # a budget with its own sizes keeps them for another input (smoke stays minutes)
    smoke = _bench_cfg("--budget", "smoke", "--obs", "pixels")
    assert smoke.preset == "cpu-pixels" and smoke.steps == BUDGETS["smoke"].steps
    named = _bench_cfg("--budget", "paper", "--preset", "cpu-pixels")
    assert named.steps == PRESET_BENCH_STEPS["cpu-pixels"]
    assert BUDGETS["paper"].steps == PRESET_BENCH_STEPS["paper"]


_GPU_SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_pixels.sh"


def test_gpu_script_parses_and_refuses_unknown_arguments():
    assert subprocess.run(["bash", "-n", str(_GPU_SCRIPT)]).returncode == 0
    r = subprocess.run(["bash", str(_GPU_SCRIPT), "--fast"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown argument --fast" in r.stderr


@pytest.mark.slow
def test_gpu_script_smoke_runs_on_cpu(tmp_path):
    env = {**os.environ, "OUT": str(tmp_path / "gpu"), "PYTHON": sys.executable}
    r = subprocess.run(
        ["bash", str(_GPU_SCRIPT), "--smoke"], capture_output=True, text=True, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    results = json.loads((tmp_path / "gpu" / "run" / "results.json").read_text())
    assert results["config"]["preset"] == "paper" and set(results["modes"]) == {
        "none",
        "adaptive+reset",
    }
    assert (tmp_path / "gpu" / "speed.json").is_file()


_SIDE_BY_SIDE = Path(__file__).resolve().parents[1] / "benchmarks" / "pixels_vs_state.py"
_CSV_HEAD = "task,n_demos,variant,mode,n_seeds,n_episodes,success_rate,ci95_lo,ci95_hi\n"


def test_pixels_vs_state_table_joins_the_shared_cells(tmp_path):
    pix, state = tmp_path / "pix.csv", tmp_path / "state.csv"
    pix.write_text(
        _CSV_HEAD
        + "push,100,plain_chunking,none,2,100,0.7500,0.6600,0.8200\n"
        + "stack,100,plain_chunking,none,1,50,0.4000,0.2800,0.5400\n"
    )
    state.write_text(_CSV_HEAD + "push,100,plain_chunking,none,2,100,0.9700,0.9200,0.9900\n")
    cmd = [sys.executable, str(_SIDE_BY_SIDE), "--pixels", str(pix), "--state", str(state)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = [line for line in r.stdout.splitlines() if line.startswith("| push")]
    assert rows == [
        "| push | 100 | plain_chunking | 75 [66-82] (2 seeds) | 97 [92-99] (2 seeds) | -22 |"
    ]
    assert "stack" not in r.stdout  # only in one file
    r = subprocess.run(cmd[:3] + [str(tmp_path / "none.csv")], capture_output=True, text=True)
    assert r.returncode != 0 and "no such file" in r.stderr
