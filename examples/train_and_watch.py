"""Train ACT on an augmented dataset and watch it in TensorBoard, then evaluate two modes.

python examples/train_and_watch.py --data data/push --steps 3000 --out models/push
tensorboard --logdir runs/        # loss/l1, loss/kl, val/l1, eval/success_rate, ensemble/*
"""

from __future__ import annotations

import argparse
from pathlib import Path

from oneact_gym.wrappers import TemporalEnsembleWrapper

import oneact_gym  # noqa: F401  (registers the OneAct envs)
from oneact_gym.evaluation import evaluate_success
from oneact_gym.experiments.run import set_torch_threads
from oneact_gym.experiments.stages import ensure_dataset
from oneact_gym.policies import ActionChunkPolicy
from oneact_gym.tasks import EVAL_SEED, TASKS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/push", help="dataset (augmented if missing)")
    parser.add_argument("--demos", type=int, default=100, help="demos to augment if missing")
    parser.add_argument("--steps", type=int, default=3000, help="training steps")
    parser.add_argument("--out", default="models/push")
    parser.add_argument("--runs", default="runs/", help="TensorBoard root")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per mode")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on episode length")
    args = parser.parse_args(argv)

    set_torch_threads(None)  # one torch thread: much faster on a small shared CPU
    ensure_dataset("push", args.data, args.demos, progress_bar=False)
    policy = ActionChunkPolicy.from_dataset(args.data, preset="cpu")
    policy.learn(
        args.data,
        total_steps=args.steps,
        progress_bar=True,
        tensorboard_log=args.runs,
        tb_log_name="act_push",
        out_dir=args.out,
    )
    saved = policy.save(Path(args.out) / "final")
    policy = ActionChunkPolicy.load(saved)
    for mode in ("none", "adaptive+reset"):
        result = evaluate_success(
            TemporalEnsembleWrapper(policy, mode=mode),
            TASKS["push"].env_id,
            args.episodes,
            seed=EVAL_SEED,  # the scenes `oneact-gym run` evaluates on
            n_envs=4,
            env_kwargs={"k_pos": 20.0},
            max_steps=args.max_steps,
            tensorboard_log=args.runs,
            tb_log_name=f"eval_{mode.replace('+', '_')}",
            tb_step=policy.num_timesteps,
        )
        print(f"{mode}: {result.summary()}")
    print(f"TensorBoard: tensorboard --logdir {args.runs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
