"""Run a small benchmark grid (push, two demo counts, a few ensembling variants) in Python.

    python examples/small_benchmark.py --out bench_small      # ~10-20 min on 2 CPU cores

The same grid from the shell: ``oneact-gym bench --budget cpu --tasks push --demos 25,100
--seeds 0 --variants baseline_fixed_k,reset_and_adaptive_k_beta_1,plain_chunking``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from oneact_gym.experiments.bench.grid import BUDGETS, run_benchmark
from oneact_gym.experiments.run import set_torch_threads


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench_small")
    parser.add_argument("--tiny", action="store_true", help="seconds-sized grid (for the tests)")
    args = parser.parse_args(argv)

    config = replace(
        BUDGETS["cpu"],
        tasks=("push",),
        demos=(25, 100),
        seeds=(0,),
        episodes=20,
        variants=("baseline_fixed_k", "reset_and_adaptive_k_beta_1", "plain_chunking"),
    )
    if args.tiny:
        config = replace(config, demos=(2,), episodes=2, steps={"push": 2}, n_envs=2, max_steps=5)
    set_torch_threads(None)
    result = run_benchmark(config, args.out, progress_bar=False)
    print(Path(result["files"]["md"]).read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
