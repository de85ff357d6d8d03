"""Training speed of the ``cpu`` preset on a real dataset: the levers of the main job's recipe.

    python benchmarks/train_speed.py --data runs/push/data            # every case
    python benchmarks/train_speed.py --data D --case b64-t1 --case b64-t2

Each case trains a fresh policy (the ``cpu`` preset, seed 0) with
:meth:`ActionChunkPolicy.learn` on the dataset folder (the real loop: batch gather from the
tensors in memory, forward, backward, AdamW; no TensorBoard, no checkpoints) twice, for
``--warmup`` and for ``--warmup + --steps`` steps, and reports the difference, so model
construction and the first slow steps are not counted: samples/s = steps x batch / seconds.
``--repeats`` runs of each case are taken in turns (case A, B, C, A, B, C...) and the median
is printed, so a slow moment of the machine hits every case alike. Cases change one thing:
the batch size, torch's intra-op threads (``learn(torch_threads=)``), its inter-op threads
(``torch.set_num_interop_threads``, settable once per process, hence ``--interop``), and
``torch.compile`` of the network, and ACT config fields (``-rtc10``: ``rtc_max_prefix=10``,
the committed-prefix input of issue #28). The gather's share of a step is timed alone (``gather``).
Figures depend on what else runs: the load average is printed; time on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

CASES: dict[str, dict] = {
    "b64-t1": dict(batch_size=64, threads=1),
    "b64-t2": dict(batch_size=64, threads=2),
    "b32-t1": dict(batch_size=32, threads=1),
    "b128-t1": dict(batch_size=128, threads=1),
    "b128-t2": dict(batch_size=128, threads=2),
    "b64-t1-compile": dict(batch_size=64, threads=1, compile=True),
    # issue #28: the committed-prefix input of rtc against plain ACT, the main job's recipe
    "b128-t1-rtc10": dict(batch_size=128, threads=1, act={"rtc_max_prefix": 10}),
    "b128-t2-rtc10": dict(batch_size=128, threads=2, act={"rtc_max_prefix": 10}),
}


def _train_seconds(dataset, case: dict, steps: int) -> float:
    import torch

    from oneact_gym.policies import ActionChunkPolicy

    policy = ActionChunkPolicy.from_dataset(
        dataset, preset="cpu", seed=0, device="cpu", batch_size=case["batch_size"],
        **case.get("act", {}),
    )  # fmt: skip
    if case.get("compile"):
        policy.model = torch.compile(policy.model)
    t0 = time.perf_counter()
    policy.learn(
        dataset, steps, progress_bar=False, tensorboard_log=None, out_dir=None, seed=0,
        torch_threads=case["threads"],
    )  # fmt: skip
    return time.perf_counter() - t0


def gather_ms(dataset, batch_size: int, chunk_size: int = 25, n: int = 200) -> float:
    """Milliseconds of one ``dataset.sample`` (the batch gather) at ``batch_size``."""
    import torch

    gen = torch.Generator().manual_seed(0)
    ids = torch.arange(dataset.n_episodes)
    dataset.sample(batch_size, chunk_size, gen, ids)
    t0 = time.perf_counter()
    for _ in range(n):
        dataset.sample(batch_size, chunk_size, gen, ids)
    return (time.perf_counter() - t0) / n * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a state dataset folder (augment output)")
    parser.add_argument("--case", choices=sorted(CASES), action="append")
    parser.add_argument("--steps", type=int, default=150, help="timed steps per run")
    parser.add_argument("--warmup", type=int, default=20, help="untimed first steps")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--interop", type=int, default=None, help="torch inter-op threads")
    args = parser.parse_args()

    import torch

    from oneact_gym.policies import ChunkDataset

    if args.interop is not None:
        torch.set_num_interop_threads(args.interop)
    dataset = ChunkDataset.from_folder(args.data, cameras=())
    names = args.case or list(CASES)
    rates: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(args.repeats):
        for name in names:
            case = CASES[name]
            dt = _train_seconds(dataset, case, args.warmup + args.steps)
            dt -= _train_seconds(dataset, case, args.warmup)
            rates[name].append(args.steps * case["batch_size"] / dt)
    print(
        f"dataset {args.data}: {dataset.n_episodes} episodes; torch {torch.__version__}; "
        f"inter-op threads {torch.get_num_interop_threads()}; load average "
        f"{os.getloadavg()[0]:.2f}; {args.steps} timed steps, median of {args.repeats}\n"
    )
    print("| case | batch | intra-op threads | compile | samples/s | ms/step | gather ms |")
    print("|---|---|---|---|---|---|---|")
    base = statistics.median(rates[names[0]])
    for name in names:
        case = CASES[name]
        r = statistics.median(rates[name])
        torch.set_num_threads(case["threads"])
        g = gather_ms(dataset, case["batch_size"])
        print(
            f"| {name} | {case['batch_size']} | {case['threads']} | "
            f"{'yes' if case.get('compile') else 'no'} | {r:.0f} ({r / base:.2f}x) | "
            f"{case['batch_size'] / r * 1e3:.0f} | {g:.2f} |"
        )


if __name__ == "__main__":
    main()
