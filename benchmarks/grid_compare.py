"""Two `oneact-gym bench` grids side by side, cell by cell: is any cell of the new one worse?

    python benchmarks/grid_compare.py OLD/results.csv NEW/results.csv [--demos 100,400]

Both files are `bench`'s `results.csv` (one row per task x demos x variant, success pooled over
the training seeds). Per cell: old and new success [%], the difference [points] and Fisher's
exact two-sided p on the pooled episodes (the two grids share the scenes and the demos but not
the models, so an episode is not paired with one of the other grid). Then the cells as pairs:
how many are up, down and level, with the exact two-sided sign test over the cells (each cell is
one pair: same task, demos, variant and scenes, only the recipe differs). Prints Markdown.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from oneact_gym.evaluation import mcnemar_exact


def fisher_exact(a_ok: int, a_n: int, b_ok: int, b_n: int) -> float:
    """Two-sided Fisher exact p of the 2x2 table (successes / failures of two samples): the sum
    of the hypergeometric probabilities no larger than the observed one's."""
    total_ok, n = a_ok + b_ok, a_n + b_n

    def prob(k: int) -> float:
        return math.comb(a_n, k) * math.comb(b_n, total_ok - k) / math.comb(n, total_ok)

    lo, hi = max(0, total_ok - b_n), min(a_n, total_ok)
    p_obs = prob(a_ok)
    return min(1.0, sum(p for k in range(lo, hi + 1) if (p := prob(k)) <= p_obs * (1 + 1e-9)))


def read(path: Path) -> dict[tuple[str, int, str], tuple[int, int]]:
    """``(task, demos, variant) -> (successes, episodes)`` of a bench ``results.csv``."""
    out = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            n = int(r["n_episodes"])
            out[(r["task"], int(r["n_demos"]), r["variant"])] = (
                round(float(r["success_rate"]) * n), n)  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--demos", default=None, help="comma-separated demo counts to compare")
    args = ap.parse_args(argv)
    old, new = read(args.old), read(args.new)
    keys = sorted(old.keys() & new.keys())
    if args.demos:
        want = {int(x) for x in args.demos.split(",")}
        keys = [k for k in keys if k[1] in want]
    if not keys:
        print("no cells in common", file=sys.stderr)
        return 1
    print("| task | demos | variant | old [%] | new [%] | new - old [points] | Fisher p |")
    print("|---|---|---|---|---|---|---|")
    up = down = level = worse = 0
    for k in keys:
        (ao, an), (bo, bn) = old[k], new[k]
        d = 100 * (bo / bn - ao / an)
        p = fisher_exact(bo, bn, ao, an)
        up, down, level = up + (d > 0), down + (d < 0), level + (d == 0)
        worse += d < 0 and p < 0.05
        flag = " **worse**" if d < 0 and p < 0.05 else (" **better**" if p < 0.05 else "")
        print(f"| {k[0]} | {k[1]} | {k[2]} | {100 * ao / an:.0f} | {100 * bo / bn:.0f} | "
              f"{d:+.0f}{flag} | {p:.3g} |")  # fmt: skip
    print()
    print(f"{len(keys)} cells: {up} up, {down} down, {level} level; sign test over the cells "
          f"p = {mcnemar_exact(up, down):.3g}; cells worse at Fisher p < 0.05: {worse}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
