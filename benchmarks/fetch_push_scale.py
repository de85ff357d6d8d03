"""Where FetchPush replays fail: acceptance of the bundled demo's warps by push length.

With the paper's uniform warp, a push warped with scale ``s = |live push| / |recorded push|``
stops ``(1 - s) * 5.5 cm`` off the goal; fetch_push's push warp (``TaskSpec.push_segments``,
docs/augmentation.md) keeps the contact offset. Replays ``--scenes`` seeded scenes and prints
acceptance by push length, with the block's final error along the push (negative: short) and
across it::

    python benchmarks/fetch_push_scale.py --scenes 40
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from oneact_gym.wrappers import DemoAugmentationEnv

import oneact_gym  # noqa: F401 - registers the envs
from oneact_gym.demo.value import bundled_demo

BINS_M = (0.0, 0.13, 0.18, 0.22, 0.27, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--first-seed", type=int, default=1000)
    args = parser.parse_args()
    env = gym.make("OneAct/FetchPush-v0", terminate_on_success=False)
    aug = DemoAugmentationEnv(env, bundled_demo("fetch_push"))
    rows = []
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        aug.reset(seed=seed)
        p = env.unwrapped.body_positions()
        length = float(np.linalg.norm(p["object"][:2] - p["target"][:2]))
        kept, error, _ = aug.replay(seed)
        # the block's final offset from the goal, along and across the push direction [m]
        d = (p["target"][:2] - p["object"][:2]) / length
        e = env.unwrapped.body_positions()["object"][:2] - p["target"][:2]
        rows.append((length, kept, error, e @ d, abs(e[0] * -d[1] + e[1] * d[0])))
    aug.close()
    r = np.array(rows)
    print(
        f"{args.scenes} scenes (seeds {args.first_seed}..): kept (2 cm) "
        f"{100 * r[:, 1].mean():.0f} %, within 5 cm {100 * (r[:, 2] < 0.05).mean():.0f} %\n"
    )
    print(
        "| push length [cm] | scenes | kept (< 2 cm) [%] | within 5 cm [%] | median error [cm] |"
        " median along [cm] | median across [cm] |"
    )
    print("|---|---|---|---|---|---|---|")
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:], strict=True):
        sel = r[(r[:, 0] >= lo) & (r[:, 0] < hi)]
        if len(sel):
            print(
                f"| {100 * lo:.0f}-{100 * hi:.0f} | {len(sel)} | {100 * sel[:, 1].mean():.0f} | "
                f"{100 * (sel[:, 2] < 0.05).mean():.0f} | {100 * np.median(sel[:, 2]):.1f} | "
                f"{100 * np.median(sel[:, 3]):+.1f} | {100 * np.median(sel[:, 4]):.1f} |"
            )


if __name__ == "__main__":
    main()
