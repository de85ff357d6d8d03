"""Throughput on 2 CPUs: serial vs the local process pool vs Ray, measured in one run.

    flock -x /tmp/oneact_cpu.lock python benchmarks/scale_throughput.py --out /tmp/scale

1. Augmentation of ``--demos`` push demos (state input, seed 0): one process (``workers=1``),
   the local replay pool (``workers=2``) and 2 Ray replay actors on a local 2-CPU Ray instance
   (``ray.init(num_cpus=2)``, started before the clock runs; its start-up is reported apart).
   Accepted demos/s = accepted episodes / wall time of ``generate`` (worker start-up included).
   The three datasets are checked byte-identical.
2. A small bench grid (push, ``--grid-demos`` demos, ``--grid-seeds`` models, 3 variants,
   ``--grid-episodes`` episodes, ``--grid-steps`` training steps) on a ready dataset: one
   driver (the local bench, one model after the other), two local bench processes splitting
   the seeds (the local way to use two cores for a grid), and ``bench --backend ray`` (one Ray
   task per model). Cells/min = cells / wall minutes. The results are checked equal.
3. Ray's overhead per task: the mean wall time of a no-op task (submitted 200 at a time), and
   of creating one replay actor (env build included).

Prints a Markdown table and writes ``<out>/scale_throughput.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

VARIANTS = ("plain_chunking", "baseline_fixed_k", "reset_and_adaptive_k_beta_1")


def _augment(out: Path, demos: int, workers: int) -> float:
    """Wall seconds of one augmentation of ``demos`` push demos into a fresh ``out``."""
    from oneact_gym.experiments.stages import _augmenter

    shutil.rmtree(out, ignore_errors=True)
    aug = _augmenter("push", None, "state", 96)
    try:
        t0 = time.perf_counter()
        report = aug.generate(demos, out, seed=0, workers=workers, progress_bar=False)
        wall = time.perf_counter() - t0
    finally:
        aug.close()
    assert report.n_episodes == demos, report.summary()
    return wall


def _same_files(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.glob("episode_*.hdf5"))
    return names == sorted(p.name for p in b.glob("episode_*.hdf5")) and all(
        (a / n).read_bytes() == (b / n).read_bytes() for n in names
    )


def _grid_config(args: argparse.Namespace, seeds: tuple[int, ...]) -> object:
    from oneact_gym.experiments.bench.grid import BUDGETS

    return replace(
        BUDGETS["smoke"],
        demos=(args.grid_demos,),
        seeds=seeds,
        episodes=args.grid_episodes,
        steps={"push": args.grid_steps},
        variants=VARIANTS,
        n_envs=min(5, args.grid_episodes),
        max_steps=args.grid_max_steps,
    )


def _fresh_grid(out: Path, data: Path) -> Path:
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(data, out / "data" / "push")
    return out


def _grid_two_processes(args: argparse.Namespace, out: Path, data: Path) -> float:
    """Two local ``oneact-gym bench`` processes, each on half of the seeds, at once."""
    seeds = list(range(args.grid_seeds))
    halves = [seeds[0::2], seeds[1::2]]
    t0 = time.perf_counter()
    procs = []
    for i, half in enumerate(halves):
        folder = _fresh_grid(out / f"half{i}", data)
        cmd = [sys.executable, "-m", "oneact_gym", "bench", "--tasks", "push",
               "--demos", str(args.grid_demos), "--seeds", ",".join(map(str, half)),
               "--episodes", str(args.grid_episodes), "--steps", str(args.grid_steps),
               "--envs", str(min(5, args.grid_episodes)), "--max-steps",
               str(args.grid_max_steps), "--variants", ",".join(VARIANTS), "--quiet",
               "--out", str(folder)]  # fmt: skip
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
    for p in procs:
        assert p.wait() == 0
    return time.perf_counter() - t0


def _per_seed_rows(folder: Path) -> set[tuple[str, ...]]:
    import csv

    rows = set()
    for path in folder.rglob("results_per_seed.csv"):
        with open(path, newline="") as f:
            rows |= {tuple(r.values()) for r in csv.DictReader(f)}
    return rows


def _ray_overheads(ray: object, env_spec: object) -> dict[str, float]:
    from oneact_gym.augment.ray_replays import _ReplayActor

    @ray.remote(num_cpus=1)
    def noop(i: int) -> int:
        return i

    ray.get([noop.remote(i) for i in range(20)])  # warm the workers
    t0 = time.perf_counter()
    ray.get([noop.remote(i) for i in range(200)])
    per_task = (time.perf_counter() - t0) / 200
    t0 = time.perf_counter()
    actor = _ReplayActor.remote(env_spec)
    ray.get(actor.replay.remote(0))
    ray.kill(actor)
    return {"noop_task_s": per_task, "actor_start_and_first_replay_s": time.perf_counter() - t0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/scale", help="scratch folder")
    parser.add_argument("--demos", type=int, default=40, help="augmented demos per backend")
    parser.add_argument("--grid-demos", type=int, default=10)
    parser.add_argument("--grid-seeds", type=int, default=4, help="models in the small grid")
    parser.add_argument("--grid-steps", type=int, default=150)
    parser.add_argument("--grid-episodes", type=int, default=6)
    parser.add_argument("--grid-max-steps", type=int, default=80)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import ray
    import torch

    from oneact_gym.experiments.bench.grid import run_benchmark
    from oneact_gym.experiments.bench.ray_bench import fill_grid
    from oneact_gym.experiments.stages import _augmenter
    from oneact_gym.parallel.backend import use_backend

    torch.set_num_threads(1)
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    res: dict[str, object] = {"load_before": load_before, "args": vars(args)}
    aug_wall = {
        "serial": _augment(out / "aug_serial", args.demos, 1),
        "pool": _augment(out / "aug_pool", args.demos, 2),
    }
    t0 = time.perf_counter()
    with use_backend("ray", num_cpus=2):
        res["ray_start_s"] = time.perf_counter() - t0
        aug_wall["ray"] = _augment(out / "aug_ray", args.demos, 2)
        assert _same_files(out / "aug_serial", out / "aug_pool")
        assert _same_files(out / "aug_serial", out / "aug_ray")
        aug = _augmenter("push", None, "state", 96)
        res["ray_overhead"] = _ray_overheads(ray, aug.worker_env_spec())
        aug.close()

        data = out / "grid_data"
        shutil.rmtree(data, ignore_errors=True)
        shutil.copytree(out / "aug_serial", data)  # more episodes than the grid needs
        cfg = _grid_config(args, tuple(range(args.grid_seeds)))
        grid_wall = {}
        folder = _fresh_grid(out / "grid_ray", data)
        t0 = time.perf_counter()
        fill_grid(cfg, folder, progress_bar=False, say=lambda m: None)
        cells = run_benchmark(cfg, folder, progress_bar=False)["cells"]
        grid_wall["ray"] = time.perf_counter() - t0
    folder = _fresh_grid(out / "grid_serial", data)
    t0 = time.perf_counter()
    run_benchmark(cfg, folder, progress_bar=False)
    grid_wall["serial"] = time.perf_counter() - t0
    grid_wall["pool"] = _grid_two_processes(args, out / "grid_two", data)
    same = _per_seed_rows(out / "grid_serial") == _per_seed_rows(out / "grid_ray")
    same_two = _per_seed_rows(out / "grid_serial") == _per_seed_rows(out / "grid_two")
    n_cells = args.grid_seeds * len(VARIANTS)  # (model, variant) evaluations
    res.update(
        aug_wall_s=aug_wall,
        demos_per_s={k: args.demos / v for k, v in aug_wall.items()},
        grid_wall_s=grid_wall,
        cells_per_min={k: 60 * n_cells / v for k, v in grid_wall.items()},
        grid_cells=n_cells,
        table_cells=len(cells),
        grid_results_equal={"ray": same, "two_processes": same_two},
        load_after=Path("/proc/loadavg").read_text().split()[:3],
    )
    (out / "scale_throughput.json").write_text(json.dumps(res, indent=2) + "\n")
    d, c = res["demos_per_s"], res["cells_per_min"]
    print(
        "| backend (2 CPUs) | augmentation [demos/s] | vs serial | grid [cells/min] | vs serial |"
    )
    print("|---|---|---|---|---|")
    for k, name in (("serial", "serial (1 process)"), ("pool", "local: 2 processes"),
                    ("ray", "Ray: 2 CPUs")):  # fmt: skip
        print(f"| {name} | {d[k]:.2f} | {d[k] / d['serial']:.2f}x | {c[k]:.1f} | "
              f"{c[k] / c['serial']:.2f}x |")  # fmt: skip
    o = res["ray_overhead"]
    print(
        f"\nRay vs local 2 processes: augmentation {d['ray'] / d['pool']:.2f}x, grid "
        f"{c['ray'] / c['pool']:.2f}x. Ray start {res['ray_start_s']:.1f} s (not in the "
        f"rates); no-op task {1000 * o['noop_task_s']:.2f} ms; replay actor start + first "
        f"replay {o['actor_start_and_first_replay_s']:.2f} s. Results equal: "
        f"{res['grid_results_equal']}; load {load_before} -> {res['load_after']}"
    )


if __name__ == "__main__":
    main()
