"""Do the camera keypoints see the scene? A linear probe of the cpu-pixels encoder (issue #24).

For each encoder -- freshly initialised, after ``--steps`` of the spatial autoencoder
(:mod:`oneact_gym.policies.pretrain`, each ``--decoder``), or a trained policy's (``--policy``)
-- the keypoints of every frame (both cameras, no shift) are regressed linearly (ridge) onto the
scene vector: object and goal positions [m]. Fitted on the training split's frames, scored on
the validation split's (the split ``train`` draws with ``--seed``). R^2 per scene coordinate;
1 = the keypoints hold that position linearly, 0 = no better than its mean. The scene is used
here to measure the encoder only; nothing is trained on it.

    python benchmarks/pretrain_probe.py --data DP --steps 0,500,2000 --decoder linear,blobs \\
        --policy seed0=runs/curve_s0/model
"""

# ruff: noqa: I001  (oneact_gym before torch, so that OMP_WAIT_POLICY=PASSIVE reaches libgomp)
from __future__ import annotations

import argparse
import sys
import time

import oneact_gym  # noqa: F401
import torch
from _policies import load_policy, policy_specs

from oneact_gym.policies import ActionChunkPolicy, ChunkDataset
from oneact_gym.policies.pretrain import DECODERS, pretrain_keypoints

RIDGE = 1e-3


def keypoints(policy: ActionChunkPolicy, ds: ChunkDataset, batch: int = 256) -> torch.Tensor:
    """(N, n_cams * K * 2) keypoints of every frame, in eval mode (no shift)."""
    model = policy.model.eval()
    with torch.no_grad():
        return torch.cat([model.camera_points(ds.images[lo : lo + batch]).flatten(1)
                          for lo in range(0, ds.n_steps, batch)])  # fmt: skip


def probe(feats: torch.Tensor, ds: ChunkDataset, train_ids, val_ids) -> list[tuple[float, float]]:
    """``(R^2, RMSE [mm])`` on the validation frames of a ridge regression feats -> scene, one
    per scene coordinate (R^2 nan where the coordinate does not vary)."""

    tr, va = ds.frame_rows(train_ids), ds.frame_rows(val_ids)
    x = torch.cat((feats, torch.ones(len(feats), 1)), dim=1).double()
    y = ds.scene.double()
    a = x[tr]
    w = torch.linalg.solve(a.T @ a + RIDGE * torch.eye(a.shape[1], dtype=a.dtype), a.T @ y[tr])
    err = ((x[va] @ w - y[va]) ** 2).mean(0)
    var = ((y[va] - y[va].mean(0)) ** 2).mean(0)
    r2 = torch.where(var > 1e-10, 1.0 - err / var.clamp_min(1e-12), torch.nan)
    return list(zip(r2.tolist(), (1000.0 * err.sqrt()).tolist(), strict=True))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, help="a camera dataset (oneact-gym augment)")
    parser.add_argument("--steps", default="0,500,2000", help="pretraining steps, comma list")
    parser.add_argument("--decoder", default="linear", help=f"comma list of {DECODERS}")
    parser.add_argument("--policy", action="append", default=[], metavar="NAME=DIR[:CKPT]",
                        help="also probe a trained policy's encoder (repeatable)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], help="ACTConfig KEY=JSON overrides")
    args = parser.parse_args(argv)
    try:
        steps = [int(s) for s in args.steps.split(",")]
        decoders = args.decoder.split(",")
        bad = [d for d in decoders if d not in DECODERS]
        if bad or any(s < 0 for s in steps):
            raise ValueError(f"decoders must be among {DECODERS} and steps >= 0")
        import json

        overrides = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    except ValueError as exc:
        parser.error(str(exc))
    policies = policy_specs(parser, args.policy)
    torch.set_num_threads(1)
    ds = ChunkDataset.from_folder(args.data, cameras=("wrist", "iso"))
    train_ids, val_ids = ds.split(0.1, seed=args.seed)
    rows = []

    def report(label: str, policy: ActionChunkPolicy, mse: float, secs: float) -> None:
        r2 = probe(keypoints(policy, ds), ds, train_ids, val_ids)
        rows.append((label, mse, secs, r2))
        print(f"{label:<28} mse {mse:8.5f}  {secs:6.0f} s  R2 / mm "
              + " ".join(f"{v:5.2f}/{e:4.1f}" for v, e in r2), flush=True)  # fmt: skip

    for decoder in decoders:
        for n in steps:
            if n == 0 and decoder != decoders[0]:
                continue
            policy = ActionChunkPolicy.from_dataset(ds, preset="cpu-pixels", device="cpu",
                                                    seed=args.seed, **overrides)  # fmt: skip
            torch.manual_seed(args.seed)
            t0 = time.perf_counter()
            mse = float("nan")
            if n:
                res = pretrain_keypoints(
                    policy.model, ds, train_ids, n, batch_size=policy.config.batch_size,
                    lr=policy.config.lr, generator=torch.Generator().manual_seed(args.seed),
                    decoder=decoder,
                )  # fmt: skip
                mse = res.last_loss
            report("random init" if n == 0 else f"{decoder}, {n} steps", policy, mse,
                   time.perf_counter() - t0)  # fmt: skip
    for name, folder, ckpt in policies:
        report(f"trained: {name}", load_policy(folder, ckpt)[0], float("nan"), 0)
    print("\ncolumns: the scene vector's coordinates, x, y, z per body in the task's order "
          "(push: object, goal); each cell R^2 / RMSE [mm] on the validation frames "
          "(R^2 nan: a coordinate that does not vary)")
    head = " | ".join(f"scene[{i}]" for i in range(ds.scene_dim))
    print(f"| encoder | recon MSE | s | {head} |")
    print("|---|---|---|" + "---|" * ds.scene_dim)
    for label, mse, secs, r2 in rows:
        cells = " | ".join(f"{v:.2f} / {e:.1f}" for v, e in r2)
        print(f"| {label} | {mse:.5f} | {secs:.0f} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
