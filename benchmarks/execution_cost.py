"""Cost per control step of every execution rule of the suite, against plain chunking.

Run: ``python benchmarks/execution_cost.py [--model DIR] [--steps 500] [--envs 5]`` (about a
minute on a 2-core machine). Each rule runs the same ``cpu``-preset ACT policy (state input;
``--model`` loads a saved one, e.g. ``runs/bench_execution/models/push/d100_s0``, and its
``early/`` snapshot as ``bid``'s weak policy; without it a freshly initialised network of the
same size is used: the cost does not depend on the weights) for ``--steps`` control steps of
``--envs`` envs in lockstep, on fixed random observations, with an episode start every 100 steps.

Columns: policy calls per control step (one call answers every env; ``bid`` makes two sampling
calls, strong and weak, each of ``N`` chunks per env), milliseconds of policy time per step,
microseconds of rule time per step (the wrapper's time outside the policy: ensembling, queues,
selection), the total, and the ratios of rule time and total against ``none`` measured in the
same run. Best of ``--repeats`` runs per rule. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from oneact_gym.experiments.bench.execution_suite import RULES, rule_table


class _Timed:
    """A policy proxy that times ``predict_chunk`` and ``sample_chunks``."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.action_stats = policy.action_stats
        self.observation_space = policy.observation_space
        self.seconds = 0.0
        self.calls = 0

    def predict_chunk(self, obs):
        t0 = time.perf_counter()
        out = self.policy.predict_chunk(obs)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out

    def sample_chunks(self, obs, n, rng=None):
        t0 = time.perf_counter()
        out = self.policy.sample_chunks(obs, n, rng)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out


def _policies(model: str | None):
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    if model:
        strong = ActionChunkPolicy.load(model, device="cpu")
        weak_dir = Path(model) / "early"
        weak = ActionChunkPolicy.load(weak_dir if weak_dir.is_dir() else model, device="cpu")
        return strong, weak, f"saved model {model}"
    tmp = Path(tempfile.mkdtemp())
    ds = write_synthetic_dataset(tmp / "ds", n_episodes=4, length=30)
    pols = []
    for seed in (0, 1):
        p = ActionChunkPolicy.from_dataset(ds, preset="cpu", device="cpu", seed=seed)
        if p.stats is None:
            p.set_stats(p._training_data(ds, False).compute_stats())
        pols.append(p)
    return pols[0], pols[1], "fresh cpu-preset network (synthetic push-like stats)"


def _run(rule, strong, weak, obs, steps, n_envs):
    from oneact_gym.experiments.bench.execution_suite import _executor

    mode, params = rule_table()[rule]
    s, w = _Timed(strong), _Timed(weak)
    ex = _executor(rule, mode, params, s, w, seed=0)
    t0 = time.perf_counter()
    for t in range(steps):
        ex.predict(obs, episode_start=np.full(n_envs, t % 100 == 0))
    total = time.perf_counter() - t0
    pol = s.seconds + w.seconds
    return (s.calls + w.calls) / steps, pol / steps, (total - pol) / steps, total / steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="a saved policy folder (default: fresh)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--envs", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    strong, weak, what = _policies(args.model)
    rng = np.random.default_rng(0)
    obs = {k: np.stack([sp.sample() for _ in range(args.envs)]).astype(sp.dtype)
           for k, sp in strong.observation_space.spaces.items()}  # fmt: skip
    obs["state"] = rng.uniform(-0.1, 0.2, obs["state"].shape).astype(np.float32)
    results = {}
    for rule in RULES:
        runs = [_run(rule, strong, weak, obs, args.steps, args.envs) for _ in range(args.repeats)]
        results[rule] = min(runs, key=lambda r: r[3])
    base = results["none"]
    print(f"# Execution cost per control step ({args.envs} envs, {args.steps} steps, best of "
          f"{args.repeats})\n")  # fmt: skip
    print(f"Policy: {what}; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, torch {torch.__version__}, 1 thread, Python "
          f"{sys.version.split()[0]}.\n")  # fmt: skip
    print(
        "| rule | policy calls / step | policy ms / step | rule us / step | total ms / step "
        "| rule time vs none | total vs none |"
    )
    print("|---|---|---|---|---|---|---|")
    for rule, (calls, pol, own, total) in results.items():
        print(f"| {rule} | {calls:.3f} | {1e3 * pol:.3f} | {1e6 * own:.1f} | {1e3 * total:.3f} | "
              f"{own / base[2]:.2f} | {total / base[3]:.2f} |")  # fmt: skip
    bid = results["bid"]
    n = rule_table()["bid"][1]["n_samples"]
    print(
        f"\nbid: {bid[0]:.2f} sampling calls per step ({n} chunks per env each, strong and "
        f"weak): {1e3 * bid[1]:.2f} ms of sampling per step, {bid[3] / base[3]:.1f}x the "
        "total of plain chunking."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
