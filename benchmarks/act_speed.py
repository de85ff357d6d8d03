"""ACT speed: training samples/s and ``predict_chunk`` latency (batch 1) per preset.

    python benchmarks/act_speed.py                 # every case, markdown table on stdout
    python benchmarks/act_speed.py --case state-cpu --device cuda
    python benchmarks/act_speed.py --threads 1 --case cpu-pixels --set image_tokens='"keypoints"'

Cases: ``state-cpu`` (state + scene input, ``cpu`` preset), ``pixel-paper`` (2 cameras at
96 px + state, ``paper`` preset, randomly initialised ResNet18s: the speed does not depend on the
weights), ``pixel-cpu-resnet18`` (the ``cpu`` transformer on two full ResNet18 trunks at 64 px)
and ``cpu-pixels`` (the CPU camera preset at 64 px; ``-resnet18-layer1``: on ResNet18 cut
after its first stage; ``-frozen``: with its camera encoder frozen
and the keypoints cached, ``-frozen-nocache``: frozen, run on every batch). ``--set KEY=JSON``
and ``--image-size`` change the camera cases' config (the candidate sweep of docs/act.md). Data
are synthetic episodes held in memory (:mod:`oneact_gym.policies.synthetic`), so the figures
time the real training loop (:meth:`ActionChunkPolicy.learn`: batch gather, forward, backward,
AdamW) without disk reads. Targets: pixel-paper inference under 40 ms (one 25 Hz control
tick), state-cpu under 5 ms, cpu-pixels under 10 ms. The load average is printed because other
processes on the machine slow every figure down.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

_CAMS = ("wrist", "iso")
CASES = {
    "state-cpu": dict(preset="cpu", cameras=(), n_episodes=100, train_steps=60, predict_calls=200),
    "pixel-paper": dict(
        preset="paper", cameras=_CAMS, image_size=96, n_episodes=10, train_steps=8,
        predict_calls=30,
    ),
    # the starting point: the cpu transformer on two full ResNet18 trunks at 64 px
    "pixel-cpu-resnet18": dict(
        preset="cpu", cameras=_CAMS, image_size=64, n_episodes=20, train_steps=4,
        predict_calls=30,
    ),
    "cpu-pixels": dict(
        preset="cpu-pixels", cameras=_CAMS, image_size=64, n_episodes=40, train_steps=20,
        predict_calls=100,
    ),
    # issue #24: the same transformer on ResNet18 cut after layer1 (keypoints, random init)
    "cpu-pixels-resnet18-layer1": dict(
        preset="cpu-pixels", cameras=_CAMS, image_size=64, n_episodes=40, train_steps=10,
        predict_calls=100, act={"backbone": "resnet18-layer1"},
    ),
    # issue #24: the same with a frozen encoder, its keypoints cached (8 versions a frame) or
    # computed on every batch
    "cpu-pixels-frozen": dict(
        preset="cpu-pixels", cameras=_CAMS, image_size=64, n_episodes=40, train_steps=60,
        predict_calls=100, act={"freeze_encoder": True, "feature_cache_shifts": 8},
    ),
    "cpu-pixels-frozen-nocache": dict(
        preset="cpu-pixels", cameras=_CAMS, image_size=64, n_episodes=40, train_steps=20,
        predict_calls=100, act={"freeze_encoder": True, "feature_cache_shifts": 0},
    ),
}  # fmt: skip
TARGET_MS = {"state-cpu": 5.0, "pixel-paper": 40.0, "pixel-cpu-resnet18": 40.0, "cpu-pixels": 10.0,
             "cpu-pixels-frozen": 10.0, "cpu-pixels-frozen-nocache": 10.0,
             "cpu-pixels-resnet18-layer1": 10.0}  # fmt: skip


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def bench_case(
    name: str,
    device: str,
    image_size: int | None = None,
    threads: int | None = None,
    overrides: dict | None = None,
) -> dict:
    """Measure one case; returns a dict of figures.

    ``image_size`` (px) and ``overrides`` (ACTConfig fields) change the case's settings.
    """
    import numpy as np
    import torch

    from oneact_gym.policies import ActionChunkPolicy, ChunkDataset
    from oneact_gym.policies.synthetic import write_synthetic_dataset

    spec = CASES[name]
    image_size = image_size or spec.get("image_size", 96)
    with tempfile.TemporaryDirectory() as tmp:
        d = write_synthetic_dataset(
            tmp,
            n_episodes=spec["n_episodes"],
            length=50,
            cameras=spec["cameras"],
            image_size=image_size,
        )
        ds = ChunkDataset.from_folder(d)
    overrides = {"pretrained_backbone": False, **spec.get("act", {}), **(overrides or {})} \
        if spec["cameras"] else {}  # fmt: skip
    policy = ActionChunkPolicy.from_dataset(ds, preset=spec["preset"], device=device, **overrides)
    cfg = policy.config
    n_params = sum(p.numel() for p in policy.model.parameters())

    # training: time the steps after a short warm-up, through the real learn() loop
    warmup, steps = 3, spec["train_steps"]
    stamps: list[float] = []

    def clock(state: dict) -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        stamps.append(time.perf_counter())

    from oneact_gym.policies.action_chunk_policy import torch_threads

    # the library's own thread choice ("auto": 1 on CPU for state input and the conv camera
    # net) unless --threads
    train_threads = threads if threads is not None else "auto"
    small = (not cfg.cameras or cfg.backbone == "conv") and device == "cpu"
    train_threads_used = threads or (1 if small else torch.get_num_threads())
    policy.learn(
        ds,
        warmup + steps,
        progress_bar=False,
        tensorboard_log=None,
        val_fraction=0.0,
        callback=clock,
        torch_threads=train_threads,
    )
    train_s = stamps[-1] - stamps[warmup - 1]
    samples_per_s = steps * cfg.batch_size / train_s

    # inference: batch 1, median over calls after warm-up
    rows = [0]
    obs = {"state": ds.state[rows].numpy()[0], "scene": ds.scene[rows].numpy()[0]}
    if cfg.cameras:
        obs["pixels"] = {c: ds.images[0, j].numpy() for j, c in enumerate(ds.cameras)}
    lat = []
    with torch_threads(threads):
        predict_threads = policy._inference_threads() or torch.get_num_threads()
        for _ in range(5):
            policy.predict_chunk(obs)
        for _ in range(spec["predict_calls"]):
            t = time.perf_counter()
            policy.predict_chunk(obs)
            lat.append((time.perf_counter() - t) * 1000)
    lat_ms = float(np.median(lat))
    return {
        "case": name,
        "preset": spec["preset"],
        "inputs": f"{len(cfg.cameras)} cam x {image_size} px + state"
        if cfg.cameras
        else "state + scene",
        "hidden": cfg.hidden_dim,
        "params_M": n_params / 1e6,
        "batch": cfg.batch_size,
        "threads": f"{train_threads_used}/{predict_threads}",
        "train_ms_per_step": 1000 * train_s / steps,
        "train_samples_per_s": samples_per_s,
        "predict_ms_median": lat_ms,
        "predict_ms_p90": float(np.percentile(lat, 90)),
        "target_ms": TARGET_MS[name],
        "overrides": {k: v for k, v in overrides.items() if k != "pretrained_backbone"},
        "meets_target": lat_ms < TARGET_MS[name],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=sorted(CASES), action="append")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", help="also write the results here")
    parser.add_argument(
        "--threads", type=int, default=None, help="force torch threads (default: the library's)"
    )
    parser.add_argument("--image-size", type=int, default=None, help="camera side [px]")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=JSON",
        help="ACTConfig field changed in the camera cases (candidate sweeps), e.g. "
        "--set backbone='\"resnet18-layer2\"'",
    )  # fmt: skip
    args = parser.parse_args()
    import torch

    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value)
    cases = args.case or list(CASES)
    load0 = os.getloadavg()[0]
    results = [bench_case(c, args.device, args.image_size, args.threads, overrides) for c in cases]
    load1 = os.getloadavg()[0]
    machine = (
        f"{_cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads by default), device {args.device}, "
        f"load average {load0:.1f} -> {load1:.1f}"
    )
    print(f"machine: {machine}\n")
    print(
        "| case | preset | inputs | params | batch | threads train/predict | train ms/step "
        "| train samples/s | predict_chunk ms (median / p90, batch 1) | target |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        ok = "met" if r["meets_target"] else "MISSED"
        changed = " ".join(f"{k}={v}" for k, v in r["overrides"].items())
        print(
            f"| {r['case']}{' ' + changed if changed else ''} | {r['preset']} | {r['inputs']} "
            f"| {r['params_M']:.2f} M | "
            f"{r['batch']} | {r['threads']} | {r['train_ms_per_step']:.0f} | "
            f"{r['train_samples_per_s']:.0f} | "
            f"{r['predict_ms_median']:.1f} / {r['predict_ms_p90']:.1f} | "
            f"< {r['target_ms']:.0f} ms {ok} |"
        )
    summary = ", ".join(
        f"{r['case']}: {r['train_samples_per_s']:.0f} samples/s, {r['predict_ms_median']:.1f} ms"
        for r in results
    )
    print(f"\nact_speed: {summary}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine, "results": results}, fh, indent=2)


if __name__ == "__main__":
    main()
