"""Make the figures of docs/ensembling.md.

Run: ``python docs/scripts/plot_ensembling.py`` (a few seconds; writes
``docs/img/ensembling_weights.png`` and ``docs/img/ensembling_k_trace.png``).

The k trace comes from a closed loop with a scripted chunking policy that changes its mind:
the hand moves toward the point the policy believes in, the belief jumps twice (as when a grasp
turns out to have failed), and each chunk carries 1 cm of noise; the std is taken on actions
normalized by a dataset-like scale (0.1 m for positions, 2 cm for the gripper). It is an
illustration of the rule, not a measurement of a trained policy.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from oneact_gym.execution.ensembler import TemporalEnsembler, ensemble_weights
from oneact_gym.execution.presets import mode_params

IMG = Path(__file__).resolve().parents[1] / "img"


def plot_weights(path: Path, n: int = 25) -> None:
    """Normalized weights of n candidates against their age, for both weighting conventions."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    age = np.arange(n)  # 0 = the chunk predicted at this step
    for ax, weigh in zip(axes, ("oldest", "newest"), strict=True):
        for k in (0.0, 0.01, 0.1, 0.5):
            w = ensemble_weights(n, k, weigh)[::-1]  # reorder newest -> oldest to plot by age
            ax.plot(age, w, marker=".", label=f"k = {k:g}")
        ax.set_title(f'weigh="{weigh}" (i = 0 for the {weigh})')
        ax.set_xlabel("candidate age (steps since it was predicted)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("normalized weight")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def closed_loop_episode(steps: int = 150, chunk_size: int = 25, seed: int = 0) -> dict:
    """One episode of a mind-changing scripted chunker under the published adaptive+reset rule."""
    rng = np.random.default_rng(seed)
    # std on normalized actions, as with a dataset's statistics (0.1 m position, 2 cm gripper)
    scale = [0.1, 0.1, 0.1, 0.02]
    ens = TemporalEnsembler(chunk_size, 4, **mode_params("adaptive+reset", action_scale=scale))
    beliefs = {0: np.array([0.3, 0.0, 0.1]), 40: np.array([-0.2, 0.2, 0.1]), 90: [0.1, -0.3, 0.2]}
    state = np.zeros(3)
    goal = beliefs[0]
    reach = 1 - 0.85 ** np.arange(1, chunk_size + 1)
    rec = {"x": [], "first": [], "k_adaptive": [], "k": [], "triggered": [], "active": []}
    for t in range(steps):
        goal = np.asarray(beliefs.get(t, goal), dtype=float)
        pos = state + (goal - state) * reach[:, None]
        chunk = np.concatenate([pos, np.full((chunk_size, 1), 0.04)], axis=1)
        chunk += 0.01 * rng.standard_normal(chunk.shape)
        action = ens.update(chunk[None])[0]
        state = state + 0.3 * (action[:3] - state)  # a proportional controller follows it
        d = ens.diagnostics
        rec["x"].append(action[0])
        rec["first"].append(chunk[0, 0])
        rec["k_adaptive"].append(d["k_adaptive"][0, 0])
        rec["k"].append(d["k"][0, 0])
        rec["triggered"].append(bool(d["reset_triggered"][0]))
        rec["active"].append(bool(d["reset_active"][0]))
    return {key: np.array(value) for key, value in rec.items()}


def plot_k_trace(path: Path, rec: dict, cutoff: float = 0.5) -> list[int]:
    """Executed x, the adaptive position k and the k in use, with reset steps marked."""
    t = np.arange(len(rec["x"]))
    resets = np.flatnonzero(rec["triggered"]).tolist()
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ax0.plot(t, rec["first"], color="0.6", lw=1, label="c_t[0] (newest prediction)")
    ax0.plot(t, rec["x"], color="C0", label="executed action")
    ax0.set_ylabel("x (m)")
    ax1.plot(t, rec["k_adaptive"], color="C1", label="beta * ||std(position)||_inf")
    ax1.plot(t, rec["k"], color="C2", lw=1, label="k used for the weights")
    ax1.axhline(cutoff, color="k", ls=":", label=f"cutoff {cutoff}")
    ax1.set_yscale("log")
    ax1.set_ylim(1e-3, 10)
    ax1.set_ylabel("position k")
    ax1.set_xlabel("step")
    for ax in (ax0, ax1):
        ax.fill_between(
            t,
            0,
            1,
            where=rec["active"],
            transform=ax.get_xaxis_transform(),
            color="C3",
            alpha=0.12,
            step="mid",
            lw=0,
        )
        for r in resets:
            ax.axvline(r, color="C3", lw=1)
        ax.grid(alpha=0.3)
    ax0.legend(loc="upper right", fontsize=8)
    ax1.legend(loc="upper right", fontsize=8)
    ax0.set_title(
        "adaptive+reset (published parameters), H = 25: red lines = reset, shaded = replay"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return resets


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=IMG, help="folder for the PNG files")
    args = parser.parse_args(argv)
    plt.switch_backend("agg")  # files only, no display needed
    args.out.mkdir(parents=True, exist_ok=True)
    plot_weights(args.out / "ensembling_weights.png")
    rec = closed_loop_episode()
    resets = plot_k_trace(args.out / "ensembling_k_trace.png", rec)
    print(
        f"wrote {args.out}/ensembling_weights.png and ensembling_k_trace.png; resets at steps "
        f"{resets}, {int(rec['active'].sum())} replayed steps of {len(rec['x'])}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
