"""Evaluation speed of the main job: envs in lockstep, videos, threads.

    python benchmarks/eval_speed.py --policy runs/push/model
    python benchmarks/eval_speed.py --policy P --case envs4 --case envs4-video

Each case evaluates the policy under ``--mode`` (default the paper's ``adaptive+reset``) on
the main job's 50 seeded push scenes (:func:`~oneact_gym.evaluation.evaluate_success`, the
evaluation env of ``oneact-gym run``) and reports the wall time, the mean episode length and
the success rate (which must not change between cases: they differ in speed only). Cases:
``envsN``, N envs stepped in lockstep in this process (one batched ``predict_chunk`` per step;
``run`` uses 4); ``-video``: the first episode filmed (both cameras, as ``run --videos 1``
does per mode); ``-t2``: two torch threads for inference. ``--repeats`` runs are taken in
turns and the median printed. Time it on an otherwise idle machine (the load average is
printed).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

CASES: dict[str, dict] = {
    "envs1": dict(n_envs=1),
    "envs4": dict(n_envs=4),
    "envs8": dict(n_envs=8),
    "envs4-video": dict(n_envs=4, videos=1),
    "envs4-t2": dict(n_envs=4, threads=2),
}


def time_case(policy, task: str, mode: str, episodes: int, case: dict) -> tuple[float, object]:
    """``(seconds, EvalResult)`` of one evaluation under ``case``."""
    import gymnasium as gym
    import torch

    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.execution.registry import make_executor
    from oneact_gym.tasks import EVAL_SEED, get_task

    torch.set_num_threads(case.get("threads", 1))
    spec = get_task(task)
    kw = dict(eval_env_kwargs("state"), terminate_on_success=True)  # frames: render_cameras()
    envs = [gym.make(spec.env_id, **kw) for _ in range(case["n_envs"])]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = evaluate_success(
                make_executor(mode, policy), envs, n_episodes=episodes, seed=EVAL_SEED,
                n_envs=case["n_envs"], video_dir=tmp, n_video_episodes=case.get("videos", 0),
            )  # fmt: skip
            return time.perf_counter() - t0, res
    finally:
        for env in envs:
            env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a saved state policy folder")
    parser.add_argument("--task", default="push")
    parser.add_argument("--mode", default="adaptive+reset")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--case", choices=sorted(CASES), action="append")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from oneact_gym.policies import ActionChunkPolicy

    policy = ActionChunkPolicy.load(args.policy, device="cpu")
    names = args.case or list(CASES)
    times: dict[str, list[float]] = {n: [] for n in names}
    results: dict[str, object] = {}
    for _ in range(args.repeats):
        for name in names:
            dt, results[name] = time_case(policy, args.task, args.mode, args.episodes, CASES[name])
            times[name].append(dt)
    print(
        f"policy {args.policy}, mode {args.mode}, {args.episodes} episodes; load average "
        f"{os.getloadavg()[0]:.2f}; median of {args.repeats}\n"
    )
    print("| case | wall s | x envs1... | ms per env step | success | mean length |")
    print("|---|---|---|---|---|---|")
    base = statistics.median(times[names[0]])
    for name in names:
        t, r = statistics.median(times[name]), results[name]
        steps = sum(r.episode_lengths)
        print(
            f"| {name} | {t:.1f} | {base / t:.2f}x | {t / steps * 1e3:.2f} | "
            f"{100 * r.success_rate:.0f} % | {r.mean_episode_length:.1f} |"
        )


if __name__ == "__main__":
    main()
