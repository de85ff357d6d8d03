"""Takeover distillation (issue #24): a state policy finishes scenes a camera policy starts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oneact_gym.augment import takeover_dataset
from oneact_gym.data.episodes import DatasetError, list_episodes, read_episode, read_meta
from oneact_gym.policies import ActionChunkPolicy, ChunkDataset

SMALL = dict(hidden_dim=32, n_heads=2, dim_feedforward=64, chunk_size=8, n_encoder_layers=1,
             n_vae_encoder_layers=1, n_keypoints=4)  # fmt: skip


@pytest.fixture(scope="module")
def pair(push_dataset):
    """(student, teacher): a camera policy and a state policy, both barely trained."""
    cams = ChunkDataset.from_folder(push_dataset, cameras=("wrist", "iso"))
    student = ActionChunkPolicy.from_dataset(cams, preset="cpu-pixels", **SMALL)
    student.learn(cams, 2, progress_bar=False, tensorboard_log=None)
    state = ChunkDataset.from_folder(push_dataset, cameras=())
    teacher = ActionChunkPolicy.from_dataset(state, preset="cpu", **SMALL)
    teacher.learn(state, 2, progress_bar=False, tensorboard_log=None)
    return student, teacher


def test_takeover_episodes_follow_the_source_ones_and_resume(push_dataset, pair, tmp_path):
    student, teacher = pair
    out = tmp_path / "tk"
    # a 1 m threshold: every tick is a success, so each scene is kept after hold_steps ticks
    kw = dict(seed=0, max_takeover_tick=6, hold_steps=3, env_kwargs={"success_threshold": 1.0})
    report = takeover_dataset(push_dataset, out, student, teacher, 2, **kw)
    n_src = read_meta(push_dataset)["n_episodes"]
    assert (report.n_source, report.n_takeover, report.new, report.attempts) == (n_src, 2, 2, 2)
    files = list_episodes(out)
    assert len(files) == n_src + 2 and read_meta(out)["n_episodes"] == n_src + 2
    # the source episodes are the same files (hard links), unchanged
    for i in range(n_src):
        assert files[i].stat().st_ino == (push_dataset / files[i].name).stat().st_ino
    for f in files[n_src:]:
        ep = read_episode(f)
        assert ep.attrs["source"] == "takeover" and 0 <= ep.attrs["takeover_tick"] <= 6
        assert len(ep) == 4  # success on its first tick, then hold_steps more
        assert set(ep.images) == {"wrist", "iso"} and ep.images["iso"].shape[1:] == (32, 32, 3)
        assert np.isfinite(ep.action).all()
    # the folder trains a camera policy like any dataset
    ds = ChunkDataset.from_folder(out, cameras=("wrist", "iso"))
    assert ds.n_episodes == n_src + 2
    # resumed: one more scene only; another setting is refused, nothing written
    again = takeover_dataset(push_dataset, out, student, teacher, 3, **kw)
    assert (again.n_takeover, again.new, again.attempts) == (3, 1, 1)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(DatasetError, match="holds another dataset"):
        takeover_dataset(push_dataset, out, student, teacher, 3, **{**kw, "seed": 1})
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_failed_takeover_keeps_nothing_and_a_state_dataset_is_refused(
    push_dataset, pair, tmp_path
):
    student, teacher = pair
    out = tmp_path / "none"
    # a 0.1 mm threshold: the barely trained teacher never succeeds
    report = takeover_dataset(push_dataset, out, student, teacher, 1, max_attempts=2, seed=0,
                              env_kwargs={"success_threshold": 1e-4})  # fmt: skip
    assert (report.new, report.attempts) == (0, 2)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["takeover"]["attempts"] == 2 and meta["n_episodes"] == report.n_source
    state_only = tmp_path / "state"
    state_only.mkdir()
    (state_only / "meta.json").write_text(json.dumps({**read_meta(push_dataset), "cameras": []}))
    with pytest.raises(DatasetError, match="needs camera images"):
        takeover_dataset(state_only, tmp_path / "x", student, teacher, 1)
