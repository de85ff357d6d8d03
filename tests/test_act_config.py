"""ACTConfig validation, presets and serialisation."""

from __future__ import annotations

import pytest

from oneact_gym.policies import PRESETS, ACTConfig, make_config


def test_presets_have_the_documented_values():
    paper = make_config("paper")
    assert (paper.hidden_dim, paper.dim_feedforward, paper.n_heads) == (512, 3200, 8)
    assert (paper.chunk_size, paper.kl_weight, paper.lr, paper.batch_size) == (25, 10.0, 1e-5, 8)
    assert paper.n_encoder_layers == 4 and paper.n_decoder_layers == 1
    cpu = make_config("cpu")
    assert (cpu.hidden_dim, cpu.n_heads, cpu.n_encoder_layers, cpu.n_decoder_layers) == (
        128,
        4,
        2,
        1,
    )
    assert cpu.chunk_size == 25 and cpu.latent_dim == 32
    assert set(PRESETS) == {"paper", "cpu", "cpu-pixels"}


def test_use_scene_defaults_follow_cameras():
    assert make_config("cpu").use_scene is True
    assert make_config("cpu", cameras=("wrist",)).use_scene is False
    assert make_config("cpu", cameras=("wrist",), use_scene=True).use_scene is True
    assert make_config("cpu").replace(cameras=("iso",)).use_scene is False


@pytest.mark.parametrize(
    ("kwargs", "fix"),
    [
        (dict(hidden_dim=100, n_heads=8), "pick n_heads from"),
        (dict(hidden_dim=126, n_heads=2, cameras=("wrist",)), "use 128"),
        (dict(chunk_size=0), "positive integer"),
        (dict(dropout=1.0), "dropout"),
        (dict(lr=0.0), "lr must be > 0"),
        (dict(lr_backbone=-1.0), "0 freezes"),
        (dict(cameras="wrist"), "cameras=('wrist',)"),
        (dict(cameras=("a", "a")), "duplicates"),
        (dict(cameras=("a",), image_size=16), "at least 32"),
        (dict(lr_schedule="linear"), "lr_schedule"),
        (dict(grad_clip_norm=0.0), "grad_clip_norm"),
        (dict(dropout="x"), "dropout must be a number"),
        (dict(grad_clip_norm="a"), "grad_clip_norm must be a number"),
        (dict(lr=True), "lr must be a number"),
        (dict(pretrained_backbone="maybe"), "pretrained_backbone must be true or false"),
        (dict(use_scene=1), "use_scene must be true or false"),
    ],
)
def test_invalid_combinations_fail_with_the_fix(kwargs, fix):
    with pytest.raises(ValueError) as info:
        make_config("cpu", **kwargs)
    assert fix in str(info.value)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="choose one of"):
        make_config("gpu")
    with pytest.raises(ValueError, match="unknown ACTConfig fields"):
        make_config("cpu", hiden_dim=3)


def test_dict_round_trip():
    cfg = make_config("paper", cameras=("wrist", "iso"), image_size=(96, 128))
    d = cfg.to_dict()
    assert d["cameras"] == ["wrist", "iso"] and d["image_size"] == [96, 128]
    assert ACTConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown ACTConfig fields"):
        ACTConfig.from_dict({**d, "bogus": 1})
