"""Issue #24's distillation lever: fine-tune a camera policy on takeover episodes.

    python benchmarks/takeover_lever.py --data DP --student S --out O --seed 0 \
        --steps 3000 --episodes-takeover 100

``DP``: the camera dataset the student was trained on (``oneact-gym augment --obs pixels
--image-size 64``); ``S``: the student policy folder (e.g. the 6000-step ``cpu-pixels`` model
of ``benchmarks/steps_curve.py``). Each round:

1. the teacher -- a ``cpu`` state policy trained on the same episodes' state and scene
   (``O/teacher``, ``--teacher-steps`` 750, trained once) -- takes over scenes the current
   student starts (:func:`oneact_gym.augment.takeover_dataset`, ``--episodes-takeover`` kept
   per round, plain chunking for both); the round's dataset is the source's episodes plus
   every round's takeover episodes so far;
2. the student is fine-tuned from its weights for ``--steps`` on that dataset (a fresh Adam,
   the preset's constant learning rate, the same seed);
3. it is evaluated as the main job evaluates (plain chunking and the paper's rule on the 50
   scenes from 200000, four envs).

Compare round 1 (student steps + ``--steps``) with the plain continuation to the same step
count on the source data (the curve's next point). Resumable: a round whose model and results
are in ``O`` is not redone. Writes ``O/takeover.csv`` and ``O/episodes.csv`` and prints them.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

from _rows import append_rows

FIELDS = ("seed", "round", "steps", "n_takeover", "mode", "success", "n", "lo", "hi", "val_l1",
          "takeover_s", "train_s")  # fmt: skip


def _teacher(data: Path, out: Path, steps: int = 750):
    from oneact_gym.experiments.stages import ensure_policy
    from oneact_gym.policies import ChunkDataset

    ds = ChunkDataset.from_folder(data, cameras=())
    key = f"{ds.fingerprint()}:{ds.n_episodes}:state"
    policy, _ = ensure_policy(ds, out / "teacher", steps, preset="cpu", seed=0, device="cpu",
                              progress_bar=False, dataset_key=key)  # fmt: skip
    return policy


def _fine_tune(student_dir: Path, data: Path, model: Path, steps: int, seed: int):
    import torch

    from oneact_gym.policies import ActionChunkPolicy, ChunkDataset

    if (model / "policy.json").is_file():
        return ActionChunkPolicy.load(model, device="cpu"), 0.0
    t0 = time.perf_counter()
    train_dir = model.with_name(model.name + "_train")
    ckpt = train_dir / "checkpoints" / "last.pt"
    if ckpt.is_file():
        policy = ActionChunkPolicy.from_checkpoint(train_dir, device="cpu")
    else:
        policy = ActionChunkPolicy.load(student_dir, device="cpu")
    torch.set_num_threads(1)
    ds = ChunkDataset.from_folder(data, cameras=tuple(policy.config.cameras))
    policy.learn(ds, steps, progress_bar=False, tensorboard_log=None, out_dir=train_dir,
                 resume=ckpt.is_file(), seed=seed)  # fmt: skip
    policy.save(model)
    return policy, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="the student's camera dataset folder")
    parser.add_argument("--student", required=True, help="the student policy folder")
    parser.add_argument("--out", required=True)
    parser.add_argument("--seed", type=int, default=0, help="fine-tuning and takeover seed")
    parser.add_argument("--student-steps", type=int, default=6000, help="the student's steps")
    parser.add_argument("--steps", type=int, default=3000, help="fine-tuning steps per round")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--teacher-steps", type=int, default=750, help="the teacher's (cpu)")
    parser.add_argument("--episodes-takeover", type=int, default=100, help="kept per round")
    parser.add_argument("--modes", default="none,adaptive+reset")
    parser.add_argument("--episodes", type=int, default=50)
    args = parser.parse_args()

    import oneact_gym  # noqa: F401  (before torch: its OpenMP wait policy)

    # isort: split
    import torch

    from oneact_gym.augment import takeover_dataset
    from oneact_gym.data.episodes import read_meta
    from oneact_gym.evaluation.envs import EvalEnvs, eval_env_kwargs
    from oneact_gym.experiments.stages import evaluate_variants
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.factory import weights_key

    torch.set_num_threads(1)
    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    teacher = _teacher(data, out, args.teacher_steps)
    meta = read_meta(data)
    size, task = int(meta["image_size"]), str(meta["task"])
    modes = args.modes.split(",")
    table, episodes = out / "takeover.csv", out / "episodes.csv"
    done = set()
    if table.is_file():
        with table.open() as fh:
            done = {(int(r["seed"]), int(r["round"])) for r in csv.DictReader(fh)}
    student_dir, base = Path(args.student), out / f"s{args.seed}"
    for r in range(1, args.rounds + 1):
        model = base / f"round{r}_model"
        if (args.seed, r) in done:
            student_dir = model
            continue
        student = ActionChunkPolicy.load(student_dir, device="cpu")
        t0 = time.perf_counter()
        rep = takeover_dataset(data if r == 1 else base / f"round{r - 1}_data",
                               base / f"round{r}_data", student, teacher,
                               args.episodes_takeover,
                               seed=args.seed + 1000 * (r - 1))  # fmt: skip
        takeover_s = time.perf_counter() - t0
        print(f"seed {args.seed} round {r}: {rep.n_takeover} takeover episodes "
              f"({rep.attempts} scenes tried, mean takeover tick {rep.mean_takeover_tick:.1f}, "
              f"{takeover_s:.0f} s)", flush=True)  # fmt: skip
        policy, train_s = _fine_tune(student_dir, base / f"round{r}_data", model, args.steps,
                                     args.seed)  # fmt: skip
        val = policy.train_result.best_val_l1 if policy.train_result else float("nan")
        with EvalEnvs(task, 4, eval_env_kwargs("pixels", size, None)) as envs:
            results = evaluate_variants(
                policy, {m: (m, {}) for m in modes}, envs, base / f"round{r}_eval",
                weights=weights_key(model), episodes=args.episodes,
            )  # fmt: skip
        steps = args.student_steps + r * args.steps
        # the per-scene outcomes first: the table's row marks the round done
        append_rows(episodes, ("seed", "round", "mode", "scene_seed", "success"), [
            (args.seed, r, m, s, int(ok)) for m in modes
            for s, ok in zip(results[m].seeds, results[m].successes, strict=True)
        ])  # fmt: skip
        append_rows(table, FIELDS, [
            (args.seed, r, steps, rep.n_takeover, m, f"{results[m].success_rate:.4f}",
             results[m].n_episodes, f"{results[m].ci95[0]:.4f}", f"{results[m].ci95[1]:.4f}",
             f"{val:.4f}", f"{takeover_s:.1f}", f"{train_s:.1f}") for m in modes
        ])  # fmt: skip
        line = ", ".join(f"{m} {100 * results[m].success_rate:.0f}" for m in modes)
        print(f"seed {args.seed} round {r} ({steps} steps): val/l1 {val:.4f}; {line}", flush=True)
        student_dir = model
    with table.open() as fh:
        print(json.dumps(list(csv.DictReader(fh)), indent=1))


if __name__ == "__main__":
    main()
