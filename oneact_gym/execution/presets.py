"""The presets as the tables of earlier releases, read off :mod:`oneact_gym.execution.registry`.

The registry is the one place where modes and their parameters are written down; these dicts
are views of it, kept for code that reads them (``ENSEMBLE_MODES["fixed"]``). They hold the
built-in modes as registered at import; a mode registered later is in the registry only.
"""

from __future__ import annotations

from typing import Any

from oneact_gym.execution.registry import get_mode, registered_modes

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


def _params(group: str) -> dict[str, dict[str, Any]]:
    return {n: dict(get_mode(n).params) for n in registered_modes(group)}


def _variants(group: str) -> dict[str, tuple[str, dict[str, Any]]]:
    return {n: get_mode(n).cache_key() for n in registered_modes(group)}


ENSEMBLE_MODES: dict[str, dict[str, Any]] = _params("ensembling")
"""The paper's five modes (``none``, ``fixed``, ``adaptive``, ``reset``, ``adaptive+reset``):
name -> :class:`~oneact_gym.execution.ensembler.EnsembleConfig` parameters."""

EXECUTION_MODES: dict[str, dict[str, Any]] = {
    n: p for n, p in _params("rules").items() if not get_mode(n).needs_weak_policy
}
"""The field's other rules that ``TemporalEnsembleWrapper`` runs, and our ``consensus``."""

PAPER_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = _variants("paper")
"""One entry per Table 1 column of the paper: name -> (mode, parameter overrides)."""

TABLE1_KEYS: dict[str, tuple[str, ...]] = {
    n: get_mode(n).table1_key for n in registered_modes("paper")  # type: ignore[misc]
}
"""Path of each :data:`PAPER_VARIANTS` entry inside ``reference/paper_table1.json["modes"]``."""

EXTRA_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = _variants("ours")
"""Variants of ours, not in the paper: plain chunking and the paper-text (newest) weighting."""

ENSEMBLE_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {**PAPER_VARIANTS, **EXTRA_VARIANTS}
"""All named variants: :data:`PAPER_VARIANTS` plus :data:`EXTRA_VARIANTS`."""


def mode_params(mode: str, **overrides: Any) -> dict[str, Any]:
    """Parameters of the ensembling preset ``mode`` with ``overrides`` on top."""
    if mode not in ENSEMBLE_MODES:
        raise ValueError(f"mode must be one of {sorted(ENSEMBLE_MODES)}; got {mode!r}")
    return {**ENSEMBLE_MODES[mode], **overrides}


def execution_params(mode: str, **overrides: Any) -> dict[str, Any]:
    """Parameters of any registered ``mode`` with ``overrides`` on top."""
    return {**get_mode(mode).params, **overrides}
