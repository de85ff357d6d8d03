"""Is the camera encoder what separates a strong training seed from a weak one? (issue #24)

Trains a ``cpu-pixels`` policy with training seed ``--seed`` whose camera encoder (the conv
backbones and spatial-softmax keypoint heads) starts from another trained policy's
(``--encoder-from``); everything else starts as that seed's own run does, so against the
seed's plain run the encoder is the only difference. ``--freeze`` keeps the borrowed encoder
fixed (backbones and keypoint heads; ``ACTConfig.freeze_encoder``), and ``--cache-shifts N``
computes its keypoints once per frame (N versions, :mod:`oneact_gym.policies.feature_cache`)
instead of on every batch; without ``--freeze`` the encoder is fine-tuned at the preset's rate.
Then plain chunking (and adaptive+reset) on the main job's 50 scenes.

    python benchmarks/encoder_swap.py --data DP --encoder-from M0 --seed 1 --freeze --out swap_s1

``--whole`` goes on from ``--encoder-from``'s whole network (its head too) instead: with
``--freeze --cache-shifts 8`` a two-stage schedule, end to end for the source's steps and then
``--steps`` more on the frozen encoder's cached keypoints (a fresh optimiser; the preset's
learning rate is constant).

Resumable: run the same command again and training continues from ``OUT/train``'s checkpoint
(a finished run only prints its rows). Writes ``OUT/model`` (the policy at the last step),
``OUT/curve.csv`` (success per mode) and ``OUT/episodes.csv`` (per scene).
"""

# ruff: noqa: I001  (oneact_gym before torch, so that OMP_WAIT_POLICY=PASSIVE reaches libgomp)
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import oneact_gym  # noqa: F401  (registers the envs; before torch)

MODES = ("none", "adaptive+reset")


def build(ds, seed: int, source: Path, freeze: bool, cache_shifts: int = 0, overrides=None,
          whole: bool = False):  # fmt: skip
    """The seed's fresh policy with ``source``'s encoder weights (frozen with ``freeze``; then
    ``cache_shifts`` keypoint versions per frame are cached, 0: the encoder runs each batch);
    ``overrides``: ACTConfig fields changed from ``cpu-pixels`` (e.g. the donor's backbone).
    With ``whole``, ``source`` itself (encoder and the rest), to be trained on."""
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.feature_cache import copy_encoder

    frozen = {"freeze_encoder": True, "feature_cache_shifts": cache_shifts} if freeze else {}
    if whole:  # go on from the source's whole network, its own config with the freeze
        policy = ActionChunkPolicy.load(source, device="cpu")
        policy.config = replace(policy.config, **frozen)
        return policy
    policy = ActionChunkPolicy.from_dataset(ds, preset="cpu-pixels", device="cpu", seed=seed,
                                            **{**(overrides or {}), **frozen})  # fmt: skip
    copy_encoder(policy, ActionChunkPolicy.load(source, device="cpu"))
    return policy


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, help="camera dataset (oneact-gym augment)")
    parser.add_argument("--encoder-from", required=True, type=Path, help="a trained policy folder")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--seed", type=int, default=1, help="training seed")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--freeze", action="store_true", help="keep the borrowed encoder fixed")
    parser.add_argument("--cache-shifts", type=int, default=0,
                        help="with --freeze: keypoint versions cached per frame (0: no cache, "
                             "the encoder runs on every batch, as in the first swap runs)")
    parser.add_argument("--whole", action="store_true",
                        help="go on training the source's whole network (its head too), not a "
                             "fresh one with its encoder: with --freeze, a two-stage schedule")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=JSON",
                        help="ACTConfig fields changed from cpu-pixels (e.g. the donor's "
                             "backbone='\"resnet18-layer1\"')")
    args = parser.parse_args(argv)
    if not (args.encoder_from / "policy.json").is_file():
        parser.error(f"--encoder-from {args.encoder_from}: no policy folder (no policy.json)")
    if args.steps < 1 or args.episodes < 1:
        parser.error("--steps and --episodes must be >= 1")
    try:
        bad = [kv for kv in args.set if "=" not in kv]
        if bad:
            raise ValueError(f"{bad[0]!r} is not KEY=JSON")
        overrides = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    except ValueError as exc:
        parser.error(f"--set: {exc}")
    if args.whole and overrides:
        parser.error("--whole trains the source's own config: leave out --set")
    if args.cache_shifts and not args.freeze:
        parser.error("--cache-shifts caches a frozen encoder's keypoints: add --freeze")
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.policies import ActionChunkPolicy, ChunkDataset
    from oneact_gym.policies.checkpoint import checkpoint_path
    from oneact_gym.tasks import EVAL_SEED, TASKS
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    what = "whole network" if args.whole else "encoder"
    tag = f"{what} of {args.encoder_from.name}{', frozen' if args.freeze else ''}"
    tag += f", {args.cache_shifts} cached versions" if args.cache_shifts else ""
    curve = args.out / "curve.csv"
    if not curve.exists():
        model_dir = args.out / "model"
        ds = ChunkDataset.from_folder(args.data, cameras=("wrist", "iso"))
        if (model_dir / "policy.json").is_file():
            policy = ActionChunkPolicy.load(model_dir, device="cpu")
        else:
            train_dir = args.out / "train"
            policy = build(ds, args.seed, args.encoder_from, args.freeze, args.cache_shifts,
                           overrides, whole=args.whole)  # fmt: skip
            t0 = time.perf_counter()
            # the settings of steps_curve.py's runs (ensure_policy): the last weights are kept
            policy.learn(ds, args.steps, progress_bar=False, tensorboard_log=None,
                         out_dir=train_dir, resume=checkpoint_path(train_dir).exists(),
                         seed=args.seed)  # fmt: skip
            print(f"trained in {time.perf_counter() - t0:.0f} s (this call)", flush=True)
            policy.save(model_dir)
        rows, episodes = [], []
        for mode in MODES:
            result = evaluate_success(
                TemporalEnsembleWrapper(policy, mode=mode), TASKS[ds.task].env_id, args.episodes,
                seed=EVAL_SEED, n_envs=4, env_kwargs=eval_env_kwargs("pixels", args.image_size),
            )  # fmt: skip
            lo, hi = result.ci95
            rows.append({"tag": tag, "seed": args.seed, "steps": args.steps, "mode": mode,
                         "success": f"{result.success_rate:.4f}", "n": result.n_episodes,
                         "lo": f"{lo:.4f}", "hi": f"{hi:.4f}",
                         "val_l1": f"{policy.train_result.best_val_l1:.4f}"
                         if policy.train_result else ""})  # fmt: skip
            episodes += [{"tag": tag, "seed": args.seed, "mode": mode, "scene_seed": s,
                          "success": int(ok)} for s, ok in zip(result.seeds, result.successes,
                                                               strict=True)]  # fmt: skip
        args.out.mkdir(parents=True, exist_ok=True)
        for path, table in ((args.out / "episodes.csv", episodes), (curve, rows)):
            tmp = path.with_suffix(".tmp")  # whole files only; curve.csv last: the run is done
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(table[0]))
                writer.writeheader()
                writer.writerows(table)
            os.replace(tmp, path)
    with open(curve) as f:
        for row in csv.DictReader(f):
            print(f"{row['tag']} seed {row['seed']} {row['mode']}: {float(row['success']):.0%} "
                  f"[{float(row['lo']):.0%}-{float(row['hi']):.0%}] val/l1 {row['val_l1']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
