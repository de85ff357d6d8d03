"""Named presets of the temporal ensembler: the five modes, the paper's Table 1 variants, ours.

A mode (:data:`ENSEMBLE_MODES`) is a dict of :class:`oneact_gym.wrappers.ensembler.EnsembleConfig`
parameters; a variant (:data:`ENSEMBLE_VARIANTS`) is a mode plus parameter overrides, one per
column of the benchmark. The rule the parameters steer is written out in
:mod:`oneact_gym.wrappers.ensembler`; ``docs/ensembling.md`` tabulates the presets.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ENSEMBLE_MODES",
    "ENSEMBLE_VARIANTS",
    "EXECUTION_MODES",
    "EXTRA_VARIANTS",
    "PAPER_VARIANTS",
    "TABLE1_KEYS",
    "execution_params",
    "mode_params",
]

ENSEMBLE_MODES: dict[str, dict[str, Any]] = {
    # Plain action chunking: query every n_action_steps (default H), execute open-loop.
    "none": {"ensemble": False},
    # ACT's original temporal ensembling: fixed k = 0.01, oldest prediction weighs most.
    "fixed": {"ensemble": True, "adaptive": False, "reset": False, "k": 0.01, "warmup_k": None},
    # The paper's adaptive k only (published warm-up: k = 0.1 for the first 5 candidates).
    "adaptive": {
        "ensemble": True,
        "adaptive": True,
        "reset": False,
        "beta": 1.0,
        "warmup_k": 0.1,
        "min_samples": 5,
    },
    # Fixed-k weights, but replay the chunk when the adaptive k would exceed the cutoff.
    "reset": {
        "ensemble": True,
        "adaptive": False,
        "reset": True,
        "k": 0.01,
        "warmup_k": None,
        "beta": 1.0,
        "cutoff": 0.5,
        "min_samples": 5,
    },
    # The paper's combined method with the published parameters ("K and reset").
    "adaptive+reset": {
        "ensemble": True,
        "adaptive": True,
        "reset": True,
        "beta": 1.0,
        "cutoff": 0.5,
        "warmup_k": 0.1,
        "min_samples": 5,
    },
}
"""Presets over the :class:`~oneact_gym.wrappers.ensembler.EnsembleConfig` parameters; keyword
arguments override them."""

PAPER_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "baseline_fixed_k": ("fixed", {}),
    "only_reset": ("reset", {"beta": 1.0, "cutoff": 0.5}),
    "only_adaptive_k_beta_0.25": ("adaptive", {"beta": 0.25}),
    "only_adaptive_k_beta_0.5": ("adaptive", {"beta": 0.5}),
    "only_adaptive_k_beta_1": ("adaptive", {"beta": 1.0}),
    "reset_and_adaptive_k_beta_0.25": ("adaptive+reset", {"beta": 0.25}),
    "reset_and_adaptive_k_beta_0.5": ("adaptive+reset", {"beta": 0.5}),
    "reset_and_adaptive_k_beta_1": ("adaptive+reset", {"beta": 1.0}),
}
"""One entry per Table 1 column of the paper: name -> (mode, parameter overrides)."""

TABLE1_KEYS: dict[str, tuple[str, ...]] = {
    "baseline_fixed_k": ("baseline_fixed_k",),
    "only_reset": ("only_reset",),
    "only_adaptive_k_beta_0.25": ("only_adaptive_k", "beta_0.25"),
    "only_adaptive_k_beta_0.5": ("only_adaptive_k", "beta_0.5"),
    "only_adaptive_k_beta_1": ("only_adaptive_k", "beta_1"),
    "reset_and_adaptive_k_beta_0.25": ("reset_and_adaptive_k", "beta_0.25"),
    "reset_and_adaptive_k_beta_0.5": ("reset_and_adaptive_k", "beta_0.5"),
    "reset_and_adaptive_k_beta_1": ("reset_and_adaptive_k", "beta_1"),
}
"""Path of each :data:`PAPER_VARIANTS` entry inside ``reference/paper_table1.json["modes"]``."""

EXTRA_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "plain_chunking": ("none", {}),
    "reset_and_adaptive_k_beta_1_newest": ("adaptive+reset", {"beta": 1.0, "weigh": "newest"}),
}
"""Variants of ours, not in the paper: plain chunking and the paper-text (newest) weighting."""

EXECUTION_MODES: dict[str, dict[str, Any]] = {
    # LeRobot's n_action_steps: execute the first m actions of each chunk, then query again
    # (m = 5: 0.2 s at 25 Hz, a fifth of the chunk of 25); "none" is m = H.
    "chunk_m": {"ensemble": False, "n_action_steps": 5},
    # CogACT's adaptive ensemble with its published alpha (rule: wrappers/execution_rules.py)
    "cogact": {"alpha": 0.1},
    # LeRobot's asynchronous inference with its defaults (chunk_size_threshold 0.5,
    # weighted_average); the inference delay is a parameter (0: the chunk arrives at once)
    "async": {"threshold": 0.5, "delay_steps": 0, "aggregate": "weighted_average"},
    # Ours (issue #14): chunk_m's m = 5, averaging the overlapping chunks whose position is
    # within tol = 10 cm of the newest chunk's (rule: wrappers/consensus.py). m and tol were
    # chosen on scenes the suite does not report on (benchmarks/consensus_tuning.py,
    # docs/results.md): tol 1 / 2 / 5 / 10 cm / inf gave 71.9 / 71.2 / 75.4 / 75.5 / 75.6 %.
    # align = 10: each new chunk starts where it continues the previous plan (up to 10 steps
    # late), which undoes an observation delay: latency 5 steps 73 % without it, 91 with
    # align 5 or 10 (none: 91), clean and noise unchanged (same tuning scenes)
    "consensus": {"n_action_steps": 5, "tol": 0.1, "align": 10},
}
"""The field's other execution rules (not ensembler presets), and our ``consensus``:
``TemporalEnsembleWrapper`` runs them by name; ``bid`` (sampled chunks) is
:class:`oneact_gym.wrappers.bidirectional.BidirectionalDecodingWrapper`."""

ENSEMBLE_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {**PAPER_VARIANTS, **EXTRA_VARIANTS}
"""All named variants: :data:`PAPER_VARIANTS` plus :data:`EXTRA_VARIANTS`."""


def mode_params(mode: str, **overrides: Any) -> dict[str, Any]:
    """Parameters of preset ``mode`` (a key of :data:`ENSEMBLE_MODES`) with ``overrides`` on top."""
    if mode not in ENSEMBLE_MODES:
        raise ValueError(f"mode must be one of {sorted(ENSEMBLE_MODES)}; got {mode!r}")
    return {**ENSEMBLE_MODES[mode], **overrides}


def execution_params(mode: str, **overrides: Any) -> dict[str, Any]:
    """Parameters of ``mode`` (a key of :data:`ENSEMBLE_MODES` or :data:`EXECUTION_MODES`)."""
    if mode in EXECUTION_MODES:
        return {**EXECUTION_MODES[mode], **overrides}
    if mode not in ENSEMBLE_MODES:
        known = sorted([*ENSEMBLE_MODES, *EXECUTION_MODES])
        raise ValueError(f"mode must be one of {known}; got {mode!r}")
    return mode_params(mode, **overrides)
