"""Which scenes does a policy fail on, and is it the weights' selection or the scene?

Evaluates saved policies with plain chunking on the main job's scenes (``EVAL_SEED`` onwards,
the evaluation env of ``run``/``bench`` for the given input) and prints, per policy, its success
and, for every object, how the scenes it failed differ from those it solved: the push distance
from the object's start to its goal [m] and the direction of that push [deg], with the
Mann-Whitney p of solved against failed. Then, for each pair of policies, the scenes only one of
them solved (the paired picture behind two success rates)::

    python benchmarks/scene_failures.py --task push --obs pixels --image-size 64 \\
        --policy s0=M0 --policy s1=M1 --policy s1_step6000=M1:M1/train/checkpoints/prev.pt

``NAME=DIR`` loads a policy folder (the weights training restored: the best ``val/l1``);
``NAME=DIR:CKPT`` loads the same folder with the model weights of a training checkpoint instead
(the raw weights at that checkpoint's step), so the restored best can be told from the last.
Writes nothing; prints a table (``--json FILE`` also keeps the per-scene successes).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
from _policies import load_policy, policy_specs


def _scenes(task: str, n: int) -> np.ndarray:
    """The ``scene`` vectors of the first ``n`` evaluation scenes, ``(n, scene_dim)`` [m]."""
    import gymnasium as gym

    from oneact_gym.tasks import EVAL_SEED, TASKS

    env = gym.make(TASKS[task].env_id, obs_mode="state")
    try:
        return np.array([env.reset(seed=EVAL_SEED + i)[0]["scene"] for i in range(n)])
    finally:
        env.close()


def _features(task: str, scenes: np.ndarray) -> dict[str, np.ndarray]:
    """Per object: the push distance [m] and direction [deg] from its start to its goal."""
    from oneact_gym.tasks import TASKS

    spec = TASKS[task]
    where = {body: scenes[:, 3 * i : 3 * i + 3] for i, body in enumerate(spec.bodies)}
    out = {}
    for obj, goal in zip(spec.objects, spec.goals, strict=True):
        delta = where[goal][:, :2] - where[obj][:, :2]
        out[f"{obj} distance [m]"] = np.linalg.norm(delta, axis=1)
        out[f"{obj} direction [deg]"] = np.degrees(np.arctan2(delta[:, 1], delta[:, 0]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="push")
    parser.add_argument("--obs", default="state", choices=("state", "pixels", "both"))
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--policy", action="append", required=True, metavar="NAME=DIR[:CKPT]")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--json", type=Path, default=None, help="also write per-scene successes")
    args = parser.parse_args()
    specs = policy_specs(parser, args.policy)  # every spec checked before the first evaluation

    from oneact_gym.wrappers import TemporalEnsembleWrapper
    from scipy.stats import mannwhitneyu

    import oneact_gym  # noqa: F401  (before torch: the thread policy; registers the envs)
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.tasks import EVAL_SEED, TASKS

    features = _features(args.task, _scenes(args.task, args.episodes))
    solved: dict[str, np.ndarray] = {}
    last = EVAL_SEED + args.episodes - 1
    print(f"{args.task}, {args.obs}, plain chunking, scenes {EVAL_SEED}..{last}")
    heads = " | ".join(f"{k}: solved / failed (p)" for k in features)
    print(f"| policy | weights | success | {heads} |")
    print("|---" * (3 + len(features)) + "|")
    for name, folder, ckpt in specs:
        policy, step = load_policy(folder, ckpt)
        result = evaluate_success(
            TemporalEnsembleWrapper(policy, mode="none"), TASKS[args.task].env_id, args.episodes,
            seed=EVAL_SEED, n_envs=args.envs, env_kwargs=eval_env_kwargs(args.obs, args.image_size),
        )  # fmt: skip
        ok = np.array([bool(s) for s in result.successes])
        solved[name] = ok
        cells = []
        for values in features.values():
            if ok.all() or not ok.any():
                cells.append(f"{values.mean():.3f} (all alike)")
                continue
            p = mannwhitneyu(values[ok], values[~ok]).pvalue
            cells.append(f"{values[ok].mean():.3f} / {values[~ok].mean():.3f} (p = {p:.2g})")
        print(f"| {name} | {step} | {ok.mean():.0%} | " + " | ".join(cells) + " |")
    for a, b in itertools.combinations(solved, 2):
        x, y = solved[a], solved[b]
        print(
            f"{a} vs {b}: both {int((x & y).sum())}, only {a} {int((x & ~y).sum())}, "
            f"only {b} {int((~x & y).sum())}, neither {int((~x & ~y).sum())}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps({k: v.tolist() for k, v in solved.items()}, indent=1))


if __name__ == "__main__":
    main()
