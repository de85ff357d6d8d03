"""THE execution-mode registry: every way of executing action chunks, one entry each.

An execution mode is how a chunk policy's chunks become one action per control step: plain
chunking, ACT's temporal ensembling, the paper's adaptive k and reset, the field's other rules
(``chunk_m``, ``cogact``, ``async``, ``bid``), our ``consensus``, and the named variants of the
paper's Table 1. Each is one :class:`ModeSpec` here -- its parameters, the rule class that keeps
its per-env streams and the executor that runs it -- and every entry point takes the same names,
checked by :func:`check_modes` with one message:
``TemporalEnsembleWrapper(policy, mode=...)``, ``oneact-gym run --modes``, ``eval --modes``,
``bench --variants`` and ``bench --suite execution --rules``. ``all`` means every registered
mode. A new mode is one :func:`register_mode` call (Gymnasium's ``register`` / ``EnvSpec``
habit); a new *rule* subclasses :class:`oneact_gym.execution.ChunkRule`
(``docs/architecture.md``, "Where to add").

Rules and executors are named by ``"module:attr"`` strings, imported on first use, so this
module imports neither numpy-heavy rules nor the wrappers that run them.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from oneact_gym.execution.bidirectional import BidConfig

__all__ = [
    "ENSEMBLER",
    "WRAPPER",
    "ModeError",
    "ModeSpec",
    "check_modes",
    "get_mode",
    "make_executor",
    "mode_groups",
    "parse_modes",
    "register_mode",
    "registered_modes",
    "unregister_mode",
]

ENSEMBLER = "oneact_gym.execution.ensembler:TemporalEnsembler"
"""The rule of every ensembling mode (the paper's rule, written out in its module doc)."""
WRAPPER = "oneact_gym.wrappers.temporal_ensemble:TemporalEnsembleWrapper"
"""The executor of every mode whose rule keeps per-env streams (SB3 ``predict``)."""


class ModeError(ValueError):
    """An unknown execution mode name, or a mode run without what it needs."""


def _load(ref: str | Any) -> Any:
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class ModeSpec:
    """One execution mode.

    Attributes:
        name: the name every entry point takes (``"adaptive+reset"``, ``"consensus"``).
        params: the rule's parameters (fields of the rule's config class); keyword arguments
            of the executor override them.
        rule: the per-env rule the executor drives, a class or ``"module:Class"`` (default the
            paper's :class:`~oneact_gym.execution.ensembler.TemporalEnsembler`); ``None`` when
            the executor is the whole rule (``bid``).
        executor: the SB3-``predict`` object that runs the mode, ``"module:Class"`` (default
            :class:`~oneact_gym.wrappers.TemporalEnsembleWrapper`), built as
            ``executor(policy, mode=name, **params)`` (or ``executor(policy, weak_policy,
            seed=, **params)`` when ``needs_weak_policy``).
        base: for a variant, the mode it adjusts (cached results are keyed by ``base`` plus
            ``overrides``, so a variant shares its cache with the mode it equals).
        overrides: for a variant, its parameters over ``base``'s.
        groups: named selections: ``ensembling`` (the paper's five modes, ``run``'s default),
            ``rules`` (the field's other rules and ours), ``paper`` (Table 1's columns),
            ``ours`` (our variants), ``bench`` (``bench``'s default variants).
        in_suite: whether ``bench --suite execution`` runs it by default.
        needs_weak_policy: the executor also takes a weaker policy of the same training
            (``bid``'s forward contrast).
        table1_key: for a Table 1 column, its path in ``reference/paper_table1.json["modes"]``.
        description: one line for listings and docs.
        policy_config: :class:`~oneact_gym.policies.ACTConfig` fields of the policy the mode is
            meant for (``rtc``: ``rtc_max_prefix``); ``bench --suite execution`` trains that
            policy beside the plain one and runs the mode on it. Any chunk policy runs it
            otherwise.
    """

    name: str
    params: Mapping[str, Any] = field(default_factory=dict)
    rule: str | type | None = ENSEMBLER
    executor: str | type = WRAPPER
    base: str | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict)
    groups: frozenset[str] = frozenset()
    in_suite: bool = True
    needs_weak_policy: bool = False
    table1_key: tuple[str, ...] | None = None
    description: str = ""
    policy_config: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or "," in self.name:
            raise ModeError(f"a mode name is a non-empty string without commas; got {self.name!r}")
        if self.name == "all":
            raise ModeError("'all' is not a mode name: it selects every registered mode")
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))
        object.__setattr__(self, "overrides", MappingProxyType(dict(self.overrides)))
        object.__setattr__(self, "groups", frozenset(self.groups))
        object.__setattr__(self, "policy_config", MappingProxyType(dict(self.policy_config)))

    def rule_class(self) -> Any:
        """The rule class (imported now), or ``None`` for an executor that is the whole rule."""
        return None if self.rule is None else _load(self.rule)

    def executor_class(self) -> Any:
        """The executor class (imported now)."""
        return _load(self.executor)

    def cache_key(self) -> tuple[str, dict[str, Any]]:
        """``(mode, params)`` naming this mode's results in a cache: ``(base, overrides)`` for a
        variant, ``(name, {})`` for a mode (the keys ``run`` and ``bench`` always used)."""
        if self.base is not None:
            return self.base, dict(self.overrides)
        return self.name, {}

    def variant(self, name: str, **overrides: Any) -> ModeSpec:
        """An unregistered variant of this mode with ``overrides`` on its parameters (a sweep)."""
        return ModeSpec(
            name=name, params={**self.params, **overrides}, rule=self.rule,
            executor=self.executor, base=self.base or self.name,
            overrides={**self.overrides, **overrides}, groups=frozenset(), in_suite=False,
            needs_weak_policy=self.needs_weak_policy, description=self.description,
            policy_config=self.policy_config,
        )  # fmt: skip


_REGISTRY: dict[str, ModeSpec] = {}


def register_mode(spec: ModeSpec, *, replace: bool = False) -> ModeSpec:
    """Add ``spec`` to the registry (``replace=True`` to redefine a name); returns it.

    A variant (``spec.base`` set) gets the base mode's parameters under its overrides, and the
    base's rule and executor unless it names its own.
    """
    if not isinstance(spec, ModeSpec):
        raise TypeError(f"register_mode takes a ModeSpec; got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ModeError(f"execution mode {spec.name!r} is already registered (replace=True)")
    if spec.base is not None:
        base = get_mode(spec.base)
        spec = ModeSpec(
            name=spec.name, params={**base.params, **spec.overrides}, rule=base.rule,
            executor=base.executor, base=base.name, overrides=spec.overrides,
            groups=spec.groups, in_suite=spec.in_suite,
            needs_weak_policy=base.needs_weak_policy, table1_key=spec.table1_key,
            description=spec.description, policy_config=base.policy_config,
        )  # fmt: skip
    _REGISTRY[spec.name] = spec
    return spec


def unregister_mode(name: str) -> None:
    """Remove a mode (tests and notebooks that registered one)."""
    _REGISTRY.pop(name, None)


def registered_modes(group: str | None = None) -> tuple[str, ...]:
    """Every registered name in registration order, or those of ``group``."""
    return tuple(n for n, s in _REGISTRY.items() if group is None or group in s.groups)


def _unknown(names: Sequence[str], known: Iterable[str]) -> ModeError:
    return ModeError(
        f"unknown execution mode(s) {', '.join(map(repr, names))}: use any of "
        f"{', '.join(known)}; a group ({', '.join(mode_groups())}); or 'all' (add your own "
        "with oneact_gym.execution.register_mode)"
    )


def get_mode(name: str, extra: Mapping[str, ModeSpec] | None = None) -> ModeSpec:
    """The spec of ``name`` (``extra``: unregistered specs also accepted, e.g. a sweep)."""
    if extra and name in extra:
        return extra[name]
    if name in _REGISTRY:
        return _REGISTRY[name]
    raise _unknown([name], [*_REGISTRY, *(extra or {})])


def check_modes(
    names: Sequence[str], extra: Mapping[str, ModeSpec] | None = None
) -> tuple[str, ...]:
    """``names`` if each is a registered mode (or in ``extra``); else one :class:`ModeError`
    naming every unknown one and the registered names."""
    names = tuple(names)
    if not names:
        raise ModeError("no execution mode given: name at least one, or 'all'")
    unknown = [n for n in names if n not in _REGISTRY and not (extra and n in extra)]
    if unknown:
        raise _unknown(unknown, [*_REGISTRY, *(extra or {})])
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ModeError(f"execution mode(s) named twice: {', '.join(dup)}")
    return names


def mode_groups() -> tuple[str, ...]:
    """The group names of the registered modes (``ensembling``, ``rules``, ``paper``, ...)."""
    return tuple(sorted({g for s in _REGISTRY.values() for g in s.groups}))


def parse_modes(
    text: str | Sequence[str], extra: Mapping[str, ModeSpec] | None = None
) -> tuple[str, ...]:
    """``"none,fixed"`` -> ``("none", "fixed")``, checked. ``"all"`` is every registered mode
    (then every name of ``extra``); a group name (``"ensembling"``: the paper's five modes,
    ``"rules"``, ``"paper"``, ...) stands for its modes, so ``"ensembling,consensus"`` works."""
    if isinstance(text, str):
        if text.strip() == "all":
            return (*_REGISTRY, *(n for n in (extra or {}) if n not in _REGISTRY))
        text = [m.strip() for m in text.split(",") if m.strip()]
    names: list[str] = []
    for item in text:
        if item not in _REGISTRY and item in mode_groups():
            names.extend(n for n in registered_modes(item) if n not in names)
        else:
            names.append(item)
    return check_modes(tuple(names), extra)


def make_executor(
    mode: str,
    policy: Any,
    *,
    weak_policy: Any = None,
    seed: int = 0,
    extra: Mapping[str, ModeSpec] | None = None,
    **params: Any,
) -> Any:
    """The SB3-``predict`` object that executes ``policy``'s chunks under ``mode``.

    Args:
        mode: a registered name (or one of ``extra``).
        policy: a chunk policy (``predict_chunk``; ``sample_chunks`` for ``bid``).
        weak_policy: the weaker policy of a mode that ``needs_weak_policy``.
        seed: seed of a mode that samples (``bid``).
        extra: unregistered specs accepted as well (a sweep's variants).
        **params: parameters over the mode's own.
    """
    spec = get_mode(mode, extra)
    cls = spec.executor_class()
    if spec.needs_weak_policy:
        if weak_policy is None:
            raise ModeError(
                f"execution mode {mode!r} needs a weaker policy of the same training "
                "(weak_policy=; oneact-gym eval --weak-policy DIR)"
            )
        return cls(policy, weak_policy, seed=seed, **{**spec.params, **params})
    if spec.name not in _REGISTRY:  # an unregistered variant: its base with the overrides
        return cls(policy, mode=spec.cache_key()[0], **{**spec.overrides, **params})
    return cls(policy, mode=mode, **params)


# ---------------------------------------------------------------------- the built-in modes
# Registration order is report order: run's five ensembling modes come out as none, fixed,
# adaptive, reset, adaptive+reset, and the execution suite's rules as none, chunk_m, fixed,
# adaptive, adaptive+reset, cogact, async, bid, consensus, rtc.
_PAPER = frozenset({"ensembling"})
_RULES = frozenset({"rules"})
_BUILTIN: tuple[ModeSpec, ...] = (
    # Plain action chunking: query every n_action_steps (default H), execute open-loop.
    ModeSpec("none", {"ensemble": False}, groups=_PAPER,
             description="plain action chunking (execute each chunk whole, then query)"),
    # LeRobot's n_action_steps: execute the first m actions of each chunk, then query again
    # (m = 5: 0.2 s at 25 Hz, a fifth of the chunk of 25); "none" is m = H.
    ModeSpec("chunk_m", {"ensemble": False, "n_action_steps": 5}, groups=_RULES,
             description="LeRobot's n_action_steps: the first m = 5 actions of each chunk"),
    # ACT's original temporal ensembling: fixed k = 0.01, oldest prediction weighs most.
    ModeSpec("fixed", {"ensemble": True, "adaptive": False, "reset": False, "k": 0.01,
                       "warmup_k": None}, groups=_PAPER,
             description="ACT's temporal ensembling, fixed k = 0.01"),
    # The paper's adaptive k only (published warm-up: k = 0.1 for the first 5 candidates).
    ModeSpec("adaptive", {"ensemble": True, "adaptive": True, "reset": False, "beta": 1.0,
                          "warmup_k": 0.1, "min_samples": 5}, groups=_PAPER,
             description="the paper's adaptive k (beta 1)"),
    # Fixed-k weights, but replay the chunk when the adaptive k would exceed the cutoff.
    ModeSpec("reset", {"ensemble": True, "adaptive": False, "reset": True, "k": 0.01,
                       "warmup_k": None, "beta": 1.0, "cutoff": 0.5, "min_samples": 5},
             groups=_PAPER, in_suite=False,
             description="fixed k with the paper's reset (cutoff 0.5)"),
    # The paper's combined method with the published parameters ("K and reset").
    ModeSpec("adaptive+reset", {"ensemble": True, "adaptive": True, "reset": True, "beta": 1.0,
                                "cutoff": 0.5, "warmup_k": 0.1, "min_samples": 5},
             groups=_PAPER, description="the paper's method: adaptive k and reset"),
    # CogACT's adaptive ensemble with its published alpha (rule: execution/rules.py)
    ModeSpec("cogact", {"alpha": 0.1}, rule="oneact_gym.execution.rules:CogACTEnsembler",
             groups=_RULES, description="CogACT's adaptive ensemble (alpha 0.1)"),
    # LeRobot's asynchronous inference with its defaults (chunk_size_threshold 0.5,
    # weighted_average); the inference delay is a parameter (0: the chunk arrives at once)
    ModeSpec("async", {"threshold": 0.5, "delay_steps": 0, "aggregate": "weighted_average"},
             rule="oneact_gym.execution.rules:AsyncChunkQueue", groups=_RULES,
             description="LeRobot's asynchronous inference queue"),
    # Bidirectional Decoding with its published n_samples / rho / num_mode, m = 5 as chunk_m:
    # with one action per decision (the paper's closed loop) the cpu push model reached 36 %
    # clean, closed-loop z = 0 decoding 20 % (docs/results.md); the rest are BidConfig's defaults.
    ModeSpec("bid", {"n_samples": BidConfig.n_samples, "rho": BidConfig.rho,
                     "num_mode": BidConfig.num_mode, "n_action_steps": 5},
             rule=None, executor="oneact_gym.wrappers.bidirectional:BidirectionalDecodingWrapper",
             groups=_RULES, needs_weak_policy=True,
             description="Bidirectional Decoding over sampled chunks (needs a weak policy)"),
    # Ours (issue #14): chunk_m's m = 5, averaging the overlapping chunks whose position is
    # within tol = 10 cm of the newest chunk's (rule: execution/consensus.py). m and tol were
    # chosen on scenes the suite does not report on (benchmarks/consensus_tuning.py,
    # docs/results.md): tol 1 / 2 / 5 / 10 cm / inf gave 71.9 / 71.2 / 75.4 / 75.5 / 75.6 %.
    # align = 10: each new chunk starts where it continues the previous plan (up to 10 steps
    # late), which undoes an observation delay: latency 5 steps 73 % without it, 91 with
    # align 5 or 10 (none: 91), clean and noise unchanged (same tuning scenes)
    ModeSpec("consensus", {"n_action_steps": 5, "tol": 0.1, "align": 10},
             rule="oneact_gym.execution.consensus:ConsensusEnsembler", groups=_RULES,
             description="ours: chunk_m averaging the chunks that agree with the newest"),
    # Real-time chunking for ACT (#28, execution/rtc.py): chunk_m's m = 5, the actions committed
    # during inference passed to a policy trained with them as an input (up to 10: the wall
    # clock's largest d); delay_steps is the inference time (0: at once, then it is chunk_m)
    ModeSpec("rtc", {"n_action_steps": 5, "delay_steps": 0},
             rule="oneact_gym.execution.rtc:RTCQueue", groups=_RULES,
             # half the training samples without a prefix: the plain one (docs/results.md, #28)
             policy_config={"rtc_max_prefix": 10, "rtc_prefix_dropout": 0.5},
             description="real-time chunking: the committed actions as the next chunk's prefix"),
)  # fmt: skip

_T1 = frozenset({"paper", "bench"})
# One entry per Table 1 column of the paper: name -> (mode, overrides, path in paper_table1.json)
_TABLE1: tuple[tuple[str, str, dict[str, Any], tuple[str, ...]], ...] = (
    ("baseline_fixed_k", "fixed", {}, ("baseline_fixed_k",)),
    ("only_reset", "reset", {"beta": 1.0, "cutoff": 0.5}, ("only_reset",)),
    ("only_adaptive_k_beta_0.25", "adaptive", {"beta": 0.25}, ("only_adaptive_k", "beta_0.25")),
    ("only_adaptive_k_beta_0.5", "adaptive", {"beta": 0.5}, ("only_adaptive_k", "beta_0.5")),
    ("only_adaptive_k_beta_1", "adaptive", {"beta": 1.0}, ("only_adaptive_k", "beta_1")),
    ("reset_and_adaptive_k_beta_0.25", "adaptive+reset", {"beta": 0.25},
     ("reset_and_adaptive_k", "beta_0.25")),
    ("reset_and_adaptive_k_beta_0.5", "adaptive+reset", {"beta": 0.5},
     ("reset_and_adaptive_k", "beta_0.5")),
    ("reset_and_adaptive_k_beta_1", "adaptive+reset", {"beta": 1.0},
     ("reset_and_adaptive_k", "beta_1")),
)  # fmt: skip
# Variants of ours, not in the paper: plain chunking and the paper-text (newest) weighting.
_OURS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("plain_chunking", "none", {}),
    ("reset_and_adaptive_k_beta_1_newest", "adaptive+reset", {"beta": 1.0, "weigh": "newest"}),
)


def _register_builtins() -> None:
    for spec in _BUILTIN:
        register_mode(spec)
    for name, base, over, key in _TABLE1:
        register_mode(ModeSpec(name, base=base, overrides=over, groups=_T1, in_suite=False,
                               table1_key=key, description=f"Table 1: {name}"))  # fmt: skip
    for name, base, over in _OURS:
        register_mode(ModeSpec(name, base=base, overrides=over,
                               groups=frozenset({"ours", "bench"}), in_suite=False,
                               description=f"ours: {name}"))  # fmt: skip


_register_builtins()
