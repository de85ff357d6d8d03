"""Success against training steps: how long the main job has to train.

    python benchmarks/steps_curve.py --data runs/push/data --out runs/curve
    python benchmarks/steps_curve.py --data D --out O --tag lr3e-4 --set lr=3e-4 --seeds 0 1
    python benchmarks/steps_curve.py --data DP --out O --preset cpu-pixels --obs pixels \
        --steps 3000,6000,9000 --modes none,adaptive+reset          # DP: augment --obs pixels


One training per seed (``--preset``, the ``cpu`` preset by default, with ``--set``
overrides, the main job's stage code :func:`~oneact_gym.experiments.stages.ensure_policy`),
stopped at every step count of ``--steps`` in turn: the policy saved there is evaluated, then
training resumes from its checkpoint to the next count. The ``cpu`` and ``cpu-pixels``
presets' learning rate is constant, so the policy at step ``s`` is the one ``oneact-gym run
--steps s`` trains (same data, seed and batches). ``--obs pixels`` trains and evaluates from
the two cameras (the dataset must hold images of ``--image-size``, e.g. ``oneact-gym augment
--obs pixels --image-size 64``). Each evaluation is the main job's: the ensembling modes
(``--modes``) on the same 50 seeded scenes (seeds 200000...). Resumable: a step count whose
results are in ``OUT`` is not redone.

Writes ``OUT/curve.csv`` (tag, seed, steps, mode, success, n, Wilson 95 % interval, best
val/l1, training seconds so far) and ``OUT/episodes.csv`` (the per-scene outcomes, for paired
tests), and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

from _rows import append_rows

FIELDS = ("tag", "seed", "steps", "mode", "success", "n", "lo", "hi", "val_l1", "train_s")


def _parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = json.loads(value)
    return out


def curve_point(
    dataset,
    model_dir: Path,
    steps: int,
    seed: int,
    overrides: dict,
    task: str,
    modes,
    episodes,
    preset: str = "cpu",
    env_kwargs: dict | None = None,
) -> tuple[dict, float, float]:
    """Train to ``steps`` (resuming), evaluate; ``(results, best val/l1, train seconds)``."""
    from oneact_gym.evaluation.envs import EvalEnvs, eval_env_kwargs
    from oneact_gym.experiments.stages import ensure_policy, evaluate_variants
    from oneact_gym.policies.factory import weights_key

    t0 = time.perf_counter()
    policy, _ = ensure_policy(
        dataset, model_dir, steps, preset=preset, seed=seed, device="cpu", progress_bar=False,
        dataset_key=f"{dataset.fingerprint()}:{dataset.n_episodes}", act_overrides=overrides,
    )  # fmt: skip
    train_s = time.perf_counter() - t0
    val = policy.train_result.best_val_l1 if policy.train_result else float("nan")
    with EvalEnvs(task, 4, env_kwargs or eval_env_kwargs("state", 96, None)) as envs:
        results = evaluate_variants(
            policy, {m: (m, {}) for m in modes}, envs, model_dir.parent / f"eval_{steps}",
            weights=weights_key(model_dir), episodes=episodes,
        )  # fmt: skip
    return results, val, train_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset folder (oneact-gym augment)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--task", default="push")
    parser.add_argument("--tag", default=None, help="row label (default: the preset)")
    parser.add_argument("--preset", default="cpu", help="ACT preset (cpu, cpu-pixels, paper)")
    parser.add_argument("--obs", default="state", choices=("state", "pixels"))
    parser.add_argument("--image-size", type=int, default=64, help="camera image side [px]")
    parser.add_argument("--set", nargs="*", default=[], help="ACTConfig KEY=JSON overrides")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", default="250,500,750,1000,1250,1500,2000")
    parser.add_argument("--modes", default="none,fixed,adaptive,reset,adaptive+reset")
    parser.add_argument("--episodes", type=int, default=50)
    args = parser.parse_args()

    import oneact_gym  # noqa: F401  (before torch: its OpenMP wait policy)

    # isort: split
    import torch

    from oneact_gym.envs.cameras import CAMERA_NAMES
    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.policies import ChunkDataset

    torch.set_num_threads(1)
    args.tag = args.tag or args.preset
    pixels = args.obs == "pixels"
    env_kwargs = eval_env_kwargs(args.obs, args.image_size if pixels else 96, None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    overrides = _parse_set(args.set)
    modes = args.modes.split(",")
    dataset = ChunkDataset.from_folder(args.data, cameras=CAMERA_NAMES if pixels else ())
    curve, episodes = out / "curve.csv", out / "episodes.csv"
    done = set()
    if curve.is_file():
        with curve.open() as fh:
            done = {(r["tag"], int(r["seed"]), int(r["steps"])) for r in csv.DictReader(fh)}
    for seed in args.seeds:
        model_dir = out / f"{args.tag}_s{seed}" / "model"
        train_total = 0.0
        for steps in sorted(int(s) for s in args.steps.split(",")):
            if (args.tag, seed, steps) in done:
                continue
            results, val, train_s = curve_point(
                dataset, model_dir, steps, seed, overrides, args.task, modes, args.episodes,
                args.preset, env_kwargs,
            )  # fmt: skip
            train_total += train_s
            # the per-scene outcomes first: the curve's row marks the point done
            append_rows(episodes, ("tag", "seed", "steps", "mode", "scene_seed", "success"), [
                (args.tag, seed, steps, m, s, int(ok)) for m in modes
                for s, ok in zip(results[m].seeds, results[m].successes, strict=True)
            ])  # fmt: skip
            append_rows(curve, FIELDS, [
                (args.tag, seed, steps, m, f"{results[m].success_rate:.4f}",
                 results[m].n_episodes, f"{results[m].ci95[0]:.4f}", f"{results[m].ci95[1]:.4f}",
                 f"{val:.4f}", f"{train_total:.1f}") for m in modes
            ])  # fmt: skip
            line = ", ".join(f"{m} {100 * results[m].success_rate:.0f}" for m in modes)
            print(f"{args.tag} seed {seed} steps {steps}: val/l1 {val:.4f}; {line}", flush=True)
    with curve.open() as fh:
        rows = list(csv.DictReader(fh))
    print("\n| tag | seed | steps | val/l1 | " + " | ".join(modes) + " |")
    print("|---|---|---|---|" + "---|" * len(modes))
    keys = sorted({(r["tag"], int(r["seed"]), int(r["steps"])) for r in rows})
    for key in keys:
        sel = {r["mode"]: r for r in rows if (r["tag"], int(r["seed"]), int(r["steps"])) == key}
        cells = [f"{100 * float(sel[m]['success']):.0f}" if m in sel else "-" for m in modes]
        val = next(iter(sel.values()))["val_l1"]
        print(f"| {key[0]} | {key[1]} | {key[2]} | {val} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
