"""Executing action chunks: the one mode registry, the paper's rule and the field's other rules.

* :mod:`~oneact_gym.execution.registry` -- THE registry: every execution mode (``none``,
  ``fixed``, ``adaptive``, ``reset``, ``adaptive+reset``, ``chunk_m``, ``cogact``, ``async``,
  ``bid``, ``consensus``, the Table 1 variants) is one :class:`ModeSpec`;
  :func:`register_mode` adds one, :func:`parse_modes` / :func:`check_modes` read names with one
  message, :func:`make_executor` builds the SB3-``predict`` object that runs one;
* :mod:`~oneact_gym.execution.base` -- :class:`ChunkRule`, the public base class of a rule;
* :mod:`~oneact_gym.execution.ensembler` -- :class:`TemporalEnsembler`, the paper's rule written
  out in its docstring (fixed k, adaptive k, reset, plain chunking);
* :mod:`~oneact_gym.execution.rules` -- CogACT's adaptive ensemble, LeRobot's async queue;
* :mod:`~oneact_gym.execution.consensus` -- ours; :mod:`~oneact_gym.execution.bidirectional` --
  Bidirectional Decoding's selection rule;
* :mod:`~oneact_gym.execution.presets` -- the registry's modes as the dicts of earlier releases.

The wrappers that run them around a policy are in :mod:`oneact_gym.wrappers`
(:class:`~oneact_gym.wrappers.TemporalEnsembleWrapper`,
:class:`~oneact_gym.wrappers.BidirectionalDecodingWrapper`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from oneact_gym._lazy import lazy_exports
from oneact_gym.execution.registry import (
    ModeError,
    ModeSpec,
    check_modes,
    get_mode,
    make_executor,
    parse_modes,
    register_mode,
    registered_modes,
    unregister_mode,
)

__all__ = [
    "AsyncChunkQueue",
    "BidConfig",
    "ChunkRule",
    "CogACTEnsembler",
    "ConsensusEnsembler",
    "EnsembleConfig",
    "ModeError",
    "ModeSpec",
    "TemporalEnsembler",
    "check_modes",
    "get_mode",
    "make_executor",
    "parse_modes",
    "register_mode",
    "registered_modes",
    "unregister_mode",
]

_WHERE = {
    "AsyncChunkQueue": "oneact_gym.execution.rules",
    "BidConfig": "oneact_gym.execution.bidirectional",
    "ChunkRule": "oneact_gym.execution.base",
    "CogACTEnsembler": "oneact_gym.execution.rules",
    "ConsensusEnsembler": "oneact_gym.execution.consensus",
    "EnsembleConfig": "oneact_gym.execution.ensembler",
    "TemporalEnsembler": "oneact_gym.execution.ensembler",
}

if TYPE_CHECKING:
    from oneact_gym.execution.base import ChunkRule
    from oneact_gym.execution.bidirectional import BidConfig
    from oneact_gym.execution.consensus import ConsensusEnsembler
    from oneact_gym.execution.ensembler import EnsembleConfig, TemporalEnsembler
    from oneact_gym.execution.rules import AsyncChunkQueue, CogACTEnsembler

__getattr__, __dir__ = lazy_exports(__name__, _WHERE, __all__)
