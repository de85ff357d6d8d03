"""Are two runs' outputs identical? Datasets episode by episode, policies tensor by tensor.

Used to show that a refactor changed no behaviour: run the same commands with the old and the
new code into two folders, then

    python benchmarks/same_outputs.py OLD_ROOT NEW_ROOT

compares every dataset folder (a folder with ``meta.json`` and ``episode_*.hdf5``) and every
policy folder (``policy.json`` + ``weights.pt``), every cached evaluation (a JSON file with
``key`` and ``result``) and every ``results.csv`` found under OLD_ROOT with the same relative path
under NEW_ROOT. Episode arrays must be equal bit for bit, and their attributes equal except
those that name the code version; weights must be equal bit for bit (``torch.equal``); a cached
evaluation must have the same cache key and the same result except its wall time; a
``results.csv`` the same rows except columns that hold times. Prints one table row per compared
item and exits 1 on any difference. ``benchmarks/same_outputs.sh produce`` writes such a folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

# attributes that legitimately differ between two code versions writing the same data
_IGNORED_ATTRS = {"oneact_gym_version", "checksums", "sha256"}


def _arrays(path: Path) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: (
                out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None
            )
        )
    return out


def _attrs(path: Path) -> dict[str, object]:
    with h5py.File(path, "r") as f:
        return {
            k: (v.tolist() if isinstance(v, np.ndarray) else v)
            for k, v in f.attrs.items()
            if k not in _IGNORED_ATTRS and not k.startswith("sha256")
        }


def compare_dataset(old: Path, new: Path) -> list[str]:
    """Differences between two dataset folders (empty: identical episodes)."""
    problems = []
    old_eps = sorted(old.glob("episode_*.hdf5"))
    new_eps = sorted(new.glob("episode_*.hdf5"))
    if [p.name for p in old_eps] != [p.name for p in new_eps]:
        return [f"episode files differ: {len(old_eps)} vs {len(new_eps)}"]
    for a, b in zip(old_eps, new_eps, strict=True):
        xa, xb = _arrays(a), _arrays(b)
        if sorted(xa) != sorted(xb):
            problems.append(f"{a.name}: datasets {sorted(xa)} vs {sorted(xb)}")
            continue
        for key in xa:
            if xa[key].dtype != xb[key].dtype or not np.array_equal(xa[key], xb[key]):
                problems.append(f"{a.name}:{key} differs")
        if _attrs(a) != _attrs(b):
            problems.append(f"{a.name}: attributes differ: {_attrs(a)} vs {_attrs(b)}")
    return problems


def compare_policy(old: Path, new: Path) -> list[str]:
    """Differences between two saved policies' weights (empty: identical tensors)."""
    import torch

    wa = torch.load(old / "weights.pt", map_location="cpu", weights_only=True)
    wb = torch.load(new / "weights.pt", map_location="cpu", weights_only=True)
    if sorted(wa) != sorted(wb):
        return [f"parameter names differ: {sorted(set(wa) ^ set(wb))}"]
    return [f"tensor {k} differs" for k in wa if not torch.equal(wa[k], wb[k])]


def _no_times(value: object) -> object:
    if isinstance(value, dict):
        return {k: _no_times(v) for k, v in value.items() if "wall_time" not in k}
    return value


def compare_cached(old: Path, new: Path) -> list[str]:
    """Differences between two cached evaluations (key, settings, result less its wall time)."""
    import json

    if not new.is_file():
        return ["missing in the new outputs"]
    a, b = json.loads(old.read_text()), json.loads(new.read_text())
    if a.get("key") != b.get("key"):
        return [f"cache key {a.get('key')} vs {b.get('key')}"]
    return [] if _no_times(a) == _no_times(b) else ["result differs"]


def compare_csv(old: Path, new: Path) -> list[str]:
    """Differences between two ``results.csv`` (columns holding times left out)."""
    import csv

    if not new.is_file():
        return ["missing in the new outputs"]

    def rows(p: Path) -> list[dict[str, str]]:
        with open(p, newline="") as fh:
            return [{k: v for k, v in r.items() if "time" not in k} for r in csv.DictReader(fh)]

    return [] if rows(old) == rows(new) else ["rows differ"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("old", type=Path, help="outputs of the reference code")
    parser.add_argument("new", type=Path, help="outputs of the code under test")
    args = parser.parse_args(argv)
    rows, failed = [], False
    for meta in sorted(args.old.rglob("meta.json")):
        rel = meta.parent.relative_to(args.old)
        probs = compare_dataset(meta.parent, args.new / rel)
        n = len(list(meta.parent.glob("episode_*.hdf5")))
        rows.append((f"dataset {rel}", f"{n} episodes", "identical" if not probs else probs[0]))
        failed |= bool(probs)
    for rec in sorted(args.old.rglob("policy.json")):
        rel = rec.parent.relative_to(args.old)
        probs = compare_policy(rec.parent, args.new / rel)
        rows.append((f"policy {rel}", "weights.pt", "identical" if not probs else probs[0]))
        failed |= bool(probs)
    for path in sorted(args.old.rglob("*.json")):
        try:
            import json

            record = json.loads(path.read_text())
        except ValueError:
            continue
        if not (isinstance(record, dict) and "key" in record and "result" in record):
            continue
        rel = path.relative_to(args.old)
        probs = compare_cached(path, args.new / rel)
        verdict = "identical" if not probs else probs[0]
        rows.append((f"cached evaluation {rel}", "key + result", verdict))
        failed |= bool(probs)
    for path in sorted(args.old.rglob("results.csv")):
        rel = path.relative_to(args.old)
        probs = compare_csv(path, args.new / rel)
        rows.append((f"table {rel}", "rows", "identical" if not probs else probs[0]))
        failed |= bool(probs)
    if not rows:
        print(f"nothing to compare under {args.old}", file=sys.stderr)
        return 1
    print("| item | what | result |\n|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
