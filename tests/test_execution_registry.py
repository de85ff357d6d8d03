"""The one execution-mode registry: one place to add a mode, the same names everywhere.

A mode registered here (with a rule of its own, subclassing the public ``ChunkRule``) runs
through ``TemporalEnsembleWrapper``, ``oneact-gym run --modes``, ``oneact-gym eval --modes`` and
``bench --suite execution --rules``, without touching any other table.
"""

from __future__ import annotations

import csv
import importlib
import json
import sys
import warnings
from dataclasses import dataclass, fields

import numpy as np
import pytest

from oneact_gym.execution import (
    ChunkRule,
    ModeError,
    ModeSpec,
    get_mode,
    make_executor,
    parse_modes,
    register_mode,
    registered_modes,
    unregister_mode,
)


@dataclass(frozen=True)
class HoldFirstConfig:
    """Parameters of :class:`HoldFirst`: re-plan every ``every`` steps."""

    every: int = 3

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


class HoldFirst(ChunkRule):
    """A rule of a user's own: execute a chunk's first ``every`` actions, then query again."""

    config_class = HoldFirstConfig

    def __init__(self, chunk_size: int, action_dim: int, n_envs: int, **params) -> None:
        super().__init__(chunk_size, action_dim, n_envs)
        self.config = HoldFirstConfig(**{k: v for k, v in params.items() if k == "every"})
        self._chunk = np.zeros((n_envs, chunk_size, action_dim))
        self._i = np.full(n_envs, self.config.every, dtype=np.intp)

    def _clear(self, idx: np.ndarray) -> None:
        self._i[idx] = self.config.every

    def needs_chunk(self) -> np.ndarray:
        return self._i >= self.config.every

    def update(self, chunks):
        need = self.needs_chunk()
        if need.any():
            x = self._check_chunks(chunks)
            self._chunk[need] = x[need]
            self._i[need] = 0
            self._queries[need] += 1
        out = self._chunk[np.arange(self.n_envs), self._i].copy()
        self._i += 1
        self._t += 1
        return out


@pytest.fixture
def hold_first():
    spec = register_mode(ModeSpec("hold_first", {"every": 3}, rule=HoldFirst))
    yield spec
    unregister_mode("hold_first")


def _policy(H: int = 6, A: int = 4):
    def chunk(obs):
        state = np.asarray(obs["state"] if isinstance(obs, dict) else obs, dtype=np.float64)
        base = np.atleast_2d(state)[:, :A]
        return base[:, None, :] + np.arange(H)[None, :, None] * 0.01

    return chunk


def test_a_registered_mode_runs_in_the_wrapper(hold_first):
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    wrapper = TemporalEnsembleWrapper(_policy(), mode="hold_first")
    obs = np.zeros((2, 4))
    actions = [wrapper.predict(obs, episode_start=np.array([i == 0] * 2))[0] for i in range(7)]
    # queries at steps 0, 3, 6: entry 0, 1, 2 of each chunk in between
    assert wrapper.n_policy_calls == 3
    assert np.allclose([a[0, 0] for a in actions], [0, 0.01, 0.02, 0, 0.01, 0.02, 0])
    assert isinstance(make_executor("hold_first", _policy()), TemporalEnsembleWrapper)
    with pytest.raises(TypeError, match="unknown hold_first parameter"):
        TemporalEnsembleWrapper(_policy(), mode="hold_first", k=0.1)


def test_every_entry_point_takes_the_same_names_with_one_message():
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    from oneact_gym.experiments.bench.execution_suite import ExecutionSuite
    from oneact_gym.experiments.bench.grid import BUDGETS, BenchConfig
    from oneact_gym.experiments.run import RunConfig

    smoke = BUDGETS["smoke"]
    attempts = [
        lambda: TemporalEnsembleWrapper(_policy(), mode="nope"),
        lambda: RunConfig(modes=("none", "nope")),
        lambda: BenchConfig(tasks=smoke.tasks, demos=smoke.demos, variants=("nope",)),
        lambda: ExecutionSuite(bench=smoke, rules=("nope",)),
        lambda: parse_modes("none,nope"),
    ]
    messages = set()
    for attempt in attempts:
        with pytest.raises(ModeError) as err:
            attempt()
        messages.add(str(err.value))
    # one message from one function; the bench adds its cutoff sweep's names to the known ones
    assert all(m.startswith("unknown execution mode(s) 'nope': use any of none,") for m in messages)
    assert all("consensus" in m and m.endswith("register_mode)") for m in messages), messages


def test_all_means_all_and_groups_expand():
    assert parse_modes("all") == registered_modes()
    assert {"bid", "consensus", "baseline_fixed_k", "chunk_m"} <= set(parse_modes("all"))
    assert parse_modes("ensembling") == ("none", "fixed", "adaptive", "reset", "adaptive+reset")
    assert parse_modes("ensembling,consensus")[-1] == "consensus"
    with pytest.raises(ModeError, match="named twice"):
        parse_modes("none,none")


def test_the_presets_of_earlier_releases_are_views_of_the_registry():
    from oneact_gym.execution.bidirectional import BidConfig
    from oneact_gym.execution.presets import ENSEMBLE_MODES, EXECUTION_MODES, PAPER_VARIANTS

    assert list(ENSEMBLE_MODES) == ["none", "fixed", "adaptive", "reset", "adaptive+reset"]
    assert list(EXECUTION_MODES) == ["chunk_m", "cogact", "async", "consensus", "rtc"]
    assert PAPER_VARIANTS["only_reset"] == ("reset", {"beta": 1.0, "cutoff": 0.5})
    bid = get_mode("bid")
    assert bid.params["n_samples"] == BidConfig().n_samples and bid.needs_weak_policy
    with pytest.raises(ModeError, match="weak_policy"):
        make_executor("bid", _policy())
    with pytest.raises(ModeError, match="make_executor"):
        from oneact_gym.wrappers import TemporalEnsembleWrapper

        TemporalEnsembleWrapper(_policy(), mode="bid")


def test_old_import_paths_warn_and_give_the_same_module():
    from oneact_gym._moved import MOVED_MODULES

    for old, new in MOVED_MODULES.items():
        if old.endswith(("ray_replays", "ray_eval", "ray_bench")):
            continue  # they import Ray at import time (the [ray] extra; tested in test_ray)
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(old)
        assert module is importlib.import_module(new), old
        assert any(
            issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught
        ), old
    with pytest.warns(DeprecationWarning, match="oneact_gym.execution"):
        from oneact_gym.wrappers import TemporalEnsembler  # noqa: F401
    with pytest.warns(DeprecationWarning, match="oneact_gym.augment"):
        from oneact_gym.data import generate_dataset  # noqa: F401


TINY_RUN = ["--task", "push", "--demos", "3", "--steps", "3", "--episodes", "2", "--envs", "2",
            "--videos", "0", "--max-steps", "12", "--no-progress"]  # fmt: skip


def test_a_registered_mode_reaches_run_eval_and_the_suite(hold_first, tmp_path, capsys):
    """One register_mode call; run --modes all, eval --modes and the suite take it."""
    from oneact_gym.cli import main

    out = tmp_path / "run"
    assert main(["run", *TINY_RUN, "--modes", "all", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["modes"]) == set(registered_modes())
    assert "hold_first" in results["modes"] and "bid" in results["modes"]
    assert (out / "model_early" / "policy.json").is_file()  # bid's weak policy
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == len(registered_modes())

    ev = tmp_path / "eval"
    args = ["eval", str(out / "model"), "--task", "push", "--episodes", "2", "--envs", "2",
            "--max-steps", "12", "--out", str(ev)]  # fmt: skip
    assert main([*args, "--modes", "hold_first,none"]) == 0
    assert "hold_first" in capsys.readouterr().out
    assert main([*args, "--modes", "bid"]) == 2  # needs --weak-policy: one line
    assert "--weak-policy" in capsys.readouterr().err
    assert main([*args, "--modes", "bid", "--weak-policy", str(out / "model_early")]) == 0

    suite = tmp_path / "suite"
    assert main(["bench", "--suite", "execution", "--budget", "smoke", "--demos", "3",
                 "--episodes", "2", "--steps", "2", "--envs", "2", "--max-steps", "10",
                 "--rules", "none,hold_first", "--perturbations", "clean", "--no-progress",
                 "--out", str(suite)]) == 0  # fmt: skip
    rows = list(csv.DictReader(open(suite / "execution_results.csv")))
    assert {r["rule"] for r in rows} == {"none", "hold_first"}
