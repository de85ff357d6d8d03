"""How does a policy fail a push? The object's path in the failed episodes (issue #24).

Evaluates saved policies with plain chunking on the main job's scenes (``EVAL_SEED`` onwards),
one env at a time, and follows the object, its goal and the end effector at every control step
(the env runs with ``obs_mode="both"`` so that the scene vector can be logged; the policy
reads what it was trained on, cameras + joints for a camera policy, and ignores the rest).
Each failed episode falls in one class, by where things are when it ends:

* ``untouched``: the object never moved 1 cm from its start;
* ``left behind``: it moved, and the hand ended more than ``--lost-m`` (6 cm) from it in xy;
* ``still pushing``: the hand is still at the object when the episode ends.

It prints, per policy and class, the count, the push distance (start to goal [m]), how much of
it was covered (1 - end distance / start distance) and the step at which the object moved
last; and the same for the solved episodes::

    python benchmarks/failure_modes.py --image-size 64 --policy s0=M0 --policy s1=M1

Writes nothing unless ``--csv FILE`` (one row per policy and episode).
"""

# ruff: noqa: I001  (oneact_gym before torch, so that OMP_WAIT_POLICY=PASSIVE reaches libgomp)
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from _policies import load_policy, policy_specs

import oneact_gym  # noqa: F401  (registers the envs; before torch)

MOVED_M = 0.01  # the object counts as moved beyond this displacement [m]
CLASSES = ("solved", "untouched", "left behind", "still pushing")


def episode_path(policy, env, seed: int) -> dict[str, np.ndarray | bool | int]:
    """One plain-chunking episode from reset seed ``seed``: per step EE, object and goal xy
    [m] (``(T + 1, 2)`` each, the reset included) and the success flag."""
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    wrapper = TemporalEnsembleWrapper(policy, mode="none")
    obs, info = env.reset(seed=seed)
    ee, obj, goal = [obs["state"][:2]], [obs["scene"][:2]], obs["scene"][3:5]
    done, success, state, start = False, False, None, np.ones(1, dtype=bool)
    while not done:
        action, state = wrapper.predict(obs, state=state, episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        ee.append(obs["state"][:2])
        obj.append(obs["scene"][:2])
        success = bool(info.get("is_success", False))
        done = terminated or truncated
    return {"ee": np.array(ee), "object": np.array(obj), "goal": np.asarray(goal),
            "success": success, "steps": len(ee) - 1}  # fmt: skip


def classify(path: dict, lost_m: float) -> dict[str, float | str]:
    """The episode's class (see the module docstring) and its measures."""
    obj, goal, ee = path["object"], path["goal"], path["ee"]
    d0 = float(np.linalg.norm(obj[0] - goal))
    d_end = float(np.linalg.norm(obj[-1] - goal))
    shift = np.linalg.norm(obj - obj[0], axis=1)
    step_moves = np.linalg.norm(np.diff(obj, axis=0), axis=1)
    moving = np.nonzero(step_moves > 1e-3)[0]
    hand_gap = float(np.linalg.norm(ee[-1] - obj[-1]))
    if path["success"]:
        kind = "solved"
    elif shift.max() < MOVED_M:
        kind = "untouched"
    elif hand_gap > lost_m:
        kind = "left behind"
    else:
        kind = "still pushing"
    return {"class": kind, "push_m": d0, "end_m": d_end, "covered": 1.0 - d_end / max(d0, 1e-9),
            "last_move_step": int(moving[-1] + 1) if moving.size else 0, "hand_gap_m": hand_gap,
            "steps": int(path["steps"])}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="push", choices=("push",), help="push only (one object)")
    parser.add_argument("--image-size", type=int, default=64, help="camera image side [px]")
    parser.add_argument("--policy", action="append", required=True, metavar="NAME=DIR[:CKPT]")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--lost-m", type=float, default=0.06,
                        help="hand-object xy gap [m] beyond which the object was left behind")
    parser.add_argument("--csv", type=Path, default=None, help="also write one row per episode")
    args = parser.parse_args(argv)
    specs = policy_specs(parser, args.policy)
    if args.episodes < 1 or not args.lost_m > 0:
        parser.error("--episodes must be >= 1 and --lost-m > 0")

    import gymnasium as gym

    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.tasks import EVAL_SEED, TASKS

    env = gym.make(TASKS[args.task].env_id, terminate_on_success=True,
                   **eval_env_kwargs("both", args.image_size))  # fmt: skip
    rows = []
    try:
        for name, folder, ckpt in specs:
            policy, _ = load_policy(folder, ckpt)
            for i in range(args.episodes):
                rows.append({"policy": name, "scene_seed": EVAL_SEED + i,
                             **classify(episode_path(policy, env, EVAL_SEED + i), args.lost_m)})
    finally:
        env.close()
    last = EVAL_SEED + args.episodes - 1
    print(f"{args.task}, plain chunking, scenes {EVAL_SEED}..{last}; per class: episodes, mean "
          "push distance [m], share of it covered, last step the object moved")
    print("| policy | " + " | ".join(CLASSES) + " |")
    print("|---" * (1 + len(CLASSES)) + "|")
    for name, _, _ in specs:
        cells = []
        for kind in CLASSES:
            sel = [r for r in rows if r["policy"] == name and r["class"] == kind]
            if not sel:
                cells.append("0")
                continue
            cells.append(f"{len(sel)}: {np.mean([r['push_m'] for r in sel]):.3f} m, "
                         f"{np.mean([r['covered'] for r in sel]):.0%}, "
                         f"step {np.mean([r['last_move_step'] for r in sel]):.0f}")  # fmt: skip
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.csv is not None:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
