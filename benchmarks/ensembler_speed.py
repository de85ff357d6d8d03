"""Speed and memory of TemporalEnsembler, every mode, against ACT's T x (T + H) buffer.

Run: ``python benchmarks/ensembler_speed.py`` (about 40 s on a 2-core machine). Prints a Markdown
table: CPU microseconds per ``update`` call (all envs together, best of 5 runs), the same for the
reference buffer at the same episode length, their ratio, the reference's first run (which also
pays for touching its freshly allocated buffer, as a per-episode buffer does), resets seen, and
peak traced memory (tracemalloc) at episode lengths 400 and 4000.

The reference is ACT's evaluation loop, vectorized over envs: a zero-initialised buffer of shape
``(n_envs, T, T + H, A)``; at step t row t gets the new chunk, the column of step t is scanned
for populated (non-zero) rows, and those are averaged with weights ``exp(-k i)``, oldest first.
Its work per step grows with t and its memory with T^2; it is written here, not imported from
the tests, so this file stands alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import tracemalloc

import numpy as np

from oneact_gym.execution.ensembler import TemporalEnsembler
from oneact_gym.execution.presets import ENSEMBLE_MODES

ACTION_DIM = 4


class ActBufferReference:
    """ACT's original temporal ensembling buffer (fixed k, oldest first), batched over envs."""

    def __init__(self, episode_len: int, chunk_size: int, action_dim: int, n_envs: int, k=0.01):
        self.buf = np.zeros((n_envs, episode_len, episode_len + chunk_size, action_dim))
        self.chunk_size = chunk_size
        self.k = k
        self.t = 0

    def update(self, chunks: np.ndarray) -> np.ndarray:
        t, H = self.t, self.chunk_size
        self.buf[:, t, t : t + H] = chunks
        column = self.buf[:, :, t]  # (n_envs, T, A): every row's prediction for step t
        populated = np.all(column[0] != 0, axis=1)  # same pattern for all envs (no resets)
        cands = column[:, populated]
        w = np.exp(-self.k * np.arange(cands.shape[1]))
        self.t += 1
        return np.einsum("h,eha->ea", w / w.sum(), cands)

    @staticmethod
    def nbytes(episode_len: int, chunk_size: int, action_dim: int, n_envs: int) -> int:
        """Bytes of the buffer (float64)."""
        return 8 * n_envs * episode_len * (episode_len + chunk_size) * action_dim


def chunk_pool(rng: np.random.Generator, steps: int, n_envs: int, chunk_size: int) -> np.ndarray:
    """(steps, n_envs, H, A) predictions of a policy that changes its mind now and then.

    The chunk of step s reaches from the current state toward the goal known at s; the goal
    jumps every 60 steps, so chunks made before and after a jump disagree (the adaptive rules see
    real spread and resets trigger), plus 2 % noise on normalized actions.
    """
    goals = rng.normal(size=(steps // 60 + 1, n_envs, ACTION_DIM))[np.arange(steps) // 60]
    state = np.zeros((steps, n_envs, ACTION_DIM))
    for t in range(1, steps):
        state[t] = state[t - 1] + 0.1 * (goals[t - 1] - state[t - 1])
    reach = 1 - 0.9 ** np.arange(1, chunk_size + 1)  # fraction of the way after j + 1 steps
    pool = state[:, :, None] + (goals - state)[:, :, None] * reach[None, None, :, None]
    return np.ascontiguousarray(pool + 0.02 * rng.standard_normal(pool.shape))


def time_updates(make, pool: np.ndarray, steps: int, repeat: int) -> tuple[float, float, object]:
    """CPU microseconds per update over ``steps`` updates of a fresh object: best and first run.

    CPU time of this process (``time.process_time``), not wall time, so that other work on a
    shared machine does not count; the best of several runs is kept for the same reason. The
    first run also pays for touching freshly allocated memory (page faults).
    """
    times, last = [], None
    for _ in range(repeat):
        obj = make()
        start = time.process_time()
        for s in range(steps):
            obj.update(pool[s % len(pool)])
        times.append((time.process_time() - start) / steps * 1e6)
        last = obj
    return min(times), times[0], last


def peak_bytes(make, pool: np.ndarray, steps: int) -> int:
    """Peak traced bytes while building the object and running ``steps`` updates."""
    tracemalloc.start()
    obj = make()
    for s in range(steps):
        obj.update(pool[s % len(pool)])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    del obj
    return peak


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400, help="episode length for timing")
    parser.add_argument("--long", type=int, default=4000, help="long episode for memory")
    parser.add_argument("--repeat", type=int, default=5, help="timing repeats (best is kept)")
    parser.add_argument("--chunk-sizes", type=int, nargs="+", default=[25, 100])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 16])
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    print(
        f"TemporalEnsembler speed: {platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}, numpy {np.__version__}; A = {ACTION_DIM}, "
        f"CPU time over {args.steps} steps (best of {args.repeat}), memory at {args.steps} and "
        f"{args.long} steps\n"
    )
    header = (
        "| H | n_envs | mode | us/step | ref us/step | ref / ours | ref us/step, first run | "
        "resets | peak KiB "
        f"T={args.steps} | peak KiB T={args.long} | ref peak KiB T={args.steps} | "
        f"ref KiB T={args.long} (computed) |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    summary = {}
    for H in args.chunk_sizes:
        for E in args.n_envs:
            pool = chunk_pool(rng, min(args.steps, 400), E, H)

            def make_ref(H=H, E=E):
                return ActBufferReference(args.steps, H, ACTION_DIM, E)

            ref_us, ref_first_us, _ = time_updates(make_ref, pool, args.steps, args.repeat)
            ref_peak = peak_bytes(make_ref, pool, args.steps)
            ref_long = ActBufferReference.nbytes(args.long, H, ACTION_DIM, E)
            for mode in ENSEMBLE_MODES:

                def make(mode=mode, H=H, E=E):
                    return TemporalEnsembler.from_mode(mode, H, ACTION_DIM, n_envs=E)

                us, _, ens = time_updates(make, pool, args.steps, args.repeat)
                resets = int(ens.episode_stats["resets"].sum())
                peak_short = peak_bytes(make, pool, args.steps)
                peak_long = peak_bytes(make, pool, args.long)
                summary[(H, E, mode)] = (us, peak_short, peak_long)
                print(
                    f"| {H} | {E} | {mode} | {us:.1f} | {ref_us:.1f} | {ref_us / us:.1f} | "
                    f"{ref_first_us:.1f} | {resets} | {peak_short / 1024:.0f} | "
                    f"{peak_long / 1024:.0f} | {ref_peak / 1024:.0f} | {ref_long / 1024:.0f} |",
                    flush=True,
                )
    key = (100, 1, "adaptive+reset")
    if key in summary:
        us, short, long = summary[key]
        print(
            f"\nadaptive+reset, H = 100, n_envs = 1: {us:.1f} us/step (aim < 30); peak memory "
            f"at T = {args.long} / T = {args.steps}: {long / short:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
