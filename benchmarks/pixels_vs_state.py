"""Camera-input grid beside the state-input grid: one Markdown table from two bench CSVs.

Run: ``python benchmarks/pixels_vs_state.py [--pixels runs/bench_pixels/results.csv]
[--state docs/data/bench_cpu_results.csv]`` (instant; reads the ``results.csv`` that
``oneact-gym bench`` writes). One row per (task, demos, variant) found in **both** files:
success [%] over the pooled episodes of every training seed with its 95 % Wilson interval, the
number of seeds, and pixels minus state in points. The two inputs train different models (other
presets, steps and observations) on the same augmented scenes and are evaluated on the same scene
seeds, so the rows are comparable cell by cell but not paired: the paired tests within each input
are in each bench's own ``results.md``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

_KEY = ("task", "n_demos", "variant")


def read_cells(path: Path) -> dict[tuple[str, int, str], dict[str, str]]:
    """``results.csv`` of a bench -> {(task, demos, variant): row}."""
    if not path.is_file():
        raise SystemExit(f"no such file: {path} (a bench's results.csv)")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [
        c
        for c in (*_KEY, "success_rate", "ci95_lo", "ci95_hi", "n_seeds")
        if rows and c not in rows[0]
    ]
    if missing:
        raise SystemExit(f"{path}: not a bench results.csv (no column {', '.join(missing)})")
    return {(r["task"], int(r["n_demos"]), r["variant"]): r for r in rows}


def _cell(row: dict[str, str]) -> str:
    pct = [100 * float(row[c]) for c in ("success_rate", "ci95_lo", "ci95_hi")]
    return f"{pct[0]:.0f} [{pct[1]:.0f}-{pct[2]:.0f}] ({row['n_seeds']} seeds)"


def table(pixels: dict, state: dict, variants: Sequence[str] | None = None) -> list[str]:
    """The Markdown lines of the side-by-side table (by task, demos, then ``variants``' order)."""
    lines = [
        "| task | demos | variant | pixels [%] [95 % Wilson] | state [%] [95 % Wilson] "
        "| pixels - state [points] |",
        "|---|---|---|---|---|---|",
    ]
    order = {v: i for i, v in enumerate(variants or ())}
    keys = sorted(
        (k for k in pixels if k in state and (variants is None or k[2] in variants)),
        key=lambda k: (k[0], k[1], order.get(k[2], len(order)), k[2]),
    )
    for key in keys:
        p, s = pixels[key], state[key]
        diff = 100 * (float(p["success_rate"]) - float(s["success_rate"]))
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {_cell(p)} | {_cell(s)} | {diff:+.0f} |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pixels", type=Path, default=Path("runs/bench_pixels/results.csv"))
    parser.add_argument("--state", type=Path, default=Path("docs/data/bench_cpu_results.csv"))
    parser.add_argument(
        "--variants",
        default="plain_chunking,baseline_fixed_k,only_adaptive_k_beta_1,reset_and_adaptive_k_beta_1",
        help="comma-separated variants, in table order ('' for every shared one)",
    )
    args = parser.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v] or None
    lines = table(read_cells(args.pixels), read_cells(args.state), variants)
    if len(lines) == 2:
        print("no (task, demos, variant) cell in both files", file=sys.stderr)
        return 1
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
