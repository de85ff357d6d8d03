"""Where does an ensembling variant lose scenes that another variant solves?

Reads a finished bench folder, picks the scenes that variant A failed and variant B solved for one
trained model, replays them with both variants and prints, per episode, where the end effector
was relative to the block when the gripper was first commanded to close, and how high the block
got. Made to explain why fixed-k ensembling loses pick-and-place scenes that plain chunking
solves (docs/results.md)::

    python benchmarks/grasp_failures.py --bench bench_cpu --task pick_and_place --model d100_s0

Rollouts use the bench's evaluation env (state input, K_pos 20) and the scene seeds stored in the
bench's cell files, so they replay the bench's episodes exactly.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from oneact_gym.wrappers import TemporalEnsembleWrapper

import oneact_gym  # noqa: F401  (registers the envs)
from oneact_gym.experiments.bench.grid import BUDGETS, all_variants
from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.tasks import TASKS, task_names

CLOSE_BELOW = 0.03
"""Commanded finger width [m] under which the gripper counts as commanded to close."""


def rollout(policy: ActionChunkPolicy, env: gym.Env, mode: str, params: dict, seed: int) -> dict:
    """One episode; returns success, length [steps], EE - block at the first close command [m]
    (``None`` if it never closed) and the block's highest z [m]."""
    wrapper = TemporalEnsembleWrapper(policy, mode=mode, **params)
    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    offset, max_z, info, t = None, -np.inf, {}, 0
    for t in range(1, 10_000):
        action, _ = wrapper.predict(obs, episode_start=t == 1)
        obs, _, terminated, truncated, info = env.step(action)
        block = np.asarray(u.sim.get_base_position("object"))
        max_z = max(max_z, float(block[2]))
        if offset is None and float(action[-1]) < CLOSE_BELOW:
            offset = np.asarray(u.robot.get_ee_position()) - block
        if terminated or truncated:
            break
    return {"success": bool(info.get("is_success")), "steps": t, "offset": offset, "max_z": max_z}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bench", required=True, help="a finished bench folder")
    parser.add_argument("--task", default="pick_and_place", choices=task_names())
    parser.add_argument("--model", default="d100_s0", help="model tag, d<demos>_s<seed>")
    parser.add_argument("--a", default="baseline_fixed_k", help="the variant that failed")
    parser.add_argument("--b", default="plain_chunking", help="the variant that succeeded")
    parser.add_argument("--episodes", type=int, default=6, help="scenes to replay")
    args = parser.parse_args()
    torch.set_num_threads(1)

    bench = Path(args.bench)
    variants = all_variants()
    cells = {}
    for v in (args.a, args.b):
        if v not in variants:
            raise SystemExit(f"unknown variant {v!r}; see `oneact-gym bench --list-variants`")
        path = bench / "cells" / args.task / args.model / f"{v}.json"
        if not path.is_file():
            raise SystemExit(f"{path}: no such cell; run the bench for this model first")
        cells[v] = json.loads(path.read_text())["result"]
    a, b = cells[args.a], cells[args.b]
    if a["seeds"] != b["seeds"]:
        raise SystemExit("the two cells were not evaluated on the same scenes")
    flags = zip(a["seeds"], a["successes"], b["successes"], strict=True)
    scenes = [s for s, ok_a, ok_b in flags if ok_b and not ok_a]
    print(f"{args.task} {args.model}: {len(scenes)} scenes {args.a} failed and {args.b} solved")
    policy = ActionChunkPolicy.load(bench / "models" / args.task / args.model)
    env = gym.make(TASKS[args.task].env_id, **BUDGETS["cpu"].env_kwargs())
    print("| variant | scene | success | steps | EE - block at close [mm] | block max z [mm] |")
    print("|---|---|---|---|---|---|")
    for variant in (args.a, args.b):
        mode, params = variants[variant]
        for seed in scenes[: args.episodes]:
            r = rollout(policy, env, mode, params, seed)
            off = (
                "never closed"
                if r["offset"] is None
                else ", ".join(f"{1000 * x:+.0f}" for x in r["offset"])
            )
            row = [variant, seed, r["success"], r["steps"], off, f"{1000 * r['max_z']:.0f}"]
            print("| " + " | ".join(map(str, row)) + " |")
    env.close()


if __name__ == "__main__":
    main()
