"""ONNX against torch for saved policies: the same chunks, the latency per chunk, the same success.

For each ``--policy`` folder (ours; state or cameras) the script exports it to ONNX
(``oneact_gym.policies.onnx_policy.export_onnx``) and prints one table row:

- the largest absolute difference of the chunks [m] on 1000 observations (the states, scenes and
  images of the dataset the policy names in its record where ``--data`` is given, else draws
  around the policy's own normalisation statistics);
- the median latency of one chunk for one observation [ms], torch and onnxruntime, each on one
  thread, measured in this run one after the other (200 calls after 20 warm-up calls);
- success in plain chunking on ``--episodes`` scenes (seeds 200000..), torch and onnxruntime,
  and how many scenes' outcomes differ.

Run: ``python benchmarks/onnx_parity.py --policy runs/push/model --policy runs/px/model``
(about a minute per state policy; a camera policy's 50 scenes take a few minutes on a CPU).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _observations(policy: Any, n: int, data: Path | None, seed: int = 0) -> dict:
    """``n`` observations: the dataset's steps when given, else draws around the statistics."""
    rng = np.random.default_rng(seed)
    cfg, proc = policy.config, policy.processor
    if data is not None:
        from oneact_gym.data.episodes import read_episode

        files = sorted(Path(data).glob("episode_*.hdf5"))[:50]
        loaded = [read_episode(f, load_images=bool(cfg.cameras)) for f in files]
        eps = [loaded[i % len(loaded)] for i in range(n)]
        pick = [(e, int(rng.integers(len(e.action)))) for e in eps]
        obs: dict[str, Any] = {"state": np.stack([e.qpos[t] for e, t in pick])}
        if cfg.use_scene:
            obs["scene"] = np.stack([e.scene[t] for e, t in pick])
        if cfg.cameras:
            obs["pixels"] = {c: np.stack([e.images[c][t] for e, t in pick]) for c in cfg.cameras}
        return {k: v.astype(np.float32) if k != "pixels" else v for k, v in obs.items()}
    obs = {}
    for key in ("state", "scene") if cfg.use_scene else ("state",):
        mean, std = (t.cpu().numpy() for t in proc._tensors[key])
        obs[key] = (mean + std * rng.normal(size=(n, mean.shape[-1]))).astype(np.float32)
    if cfg.cameras:
        h, w = cfg.image_size
        obs["pixels"] = {c: rng.integers(0, 256, (n, h, w, 3), np.uint8) for c in cfg.cameras}
    return obs


def _one(obs: dict, i: int) -> dict:
    return {k: (v[i] if not isinstance(v, dict) else {c: x[i] for c, x in v.items()})
            for k, v in obs.items()}  # fmt: skip


def _latency_ms(fn: Any, obs: dict, calls: int = 200, warmup: int = 20) -> float:
    for i in range(warmup):
        fn(_one(obs, i))
    times = []
    for i in range(calls):
        single = _one(obs, i)
        t = time.perf_counter()
        fn(single)
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def row(folder: Path, episodes: int, data: Path | None) -> list[str]:
    import torch
    from oneact_gym.wrappers import TemporalEnsembleWrapper

    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.evaluation.envs import eval_env_kwargs
    from oneact_gym.policies import ActionChunkPolicy
    from oneact_gym.policies.factory import load_chunk_policy
    from oneact_gym.policies.onnx_policy import OnnxChunkPolicy, export_onnx
    from oneact_gym.tasks import get_task

    torch.set_num_threads(1)
    policy = ActionChunkPolicy.load(folder, device="cpu")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        onnx = OnnxChunkPolicy(export_onnx(policy, Path(tmp) / "p.onnx"), threads=1)
        export_s = time.perf_counter() - t
    obs = _observations(policy, 1000, data)
    diff = float(np.max(np.abs(policy.predict_chunk(obs) - onnx.predict_chunk(obs))))
    torch_ms = _latency_ms(policy.predict_chunk, obs)
    onnx_ms = _latency_ms(onnx.predict_chunk, obs)
    cfg = policy.config
    kw = eval_env_kwargs(**load_chunk_policy(folder, "cpu")[1])  # the env `oneact-gym eval` builds
    env_id = get_task(policy.task).env_id
    results = [
        evaluate_success(TemporalEnsembleWrapper(p, mode="none"), env_id, n_episodes=episodes,
                         seed=200_000, env_kwargs={"terminate_on_success": True, **kw})
        for p in (policy, onnx)
    ]  # fmt: skip
    differ = sum(a != b for a, b in zip(results[0].successes, results[1].successes, strict=True))
    inputs = "cameras " + "+".join(cfg.cameras) if cfg.cameras else "state+scene"
    return [
        f"{folder} ({policy.task}, {inputs})",
        f"{diff:.1e}",
        f"{torch_ms:.2f}",
        f"{onnx_ms:.2f}",
        f"{torch_ms / onnx_ms:.2f}",
        f"{100 * results[0].success_rate:.0f}",
        f"{100 * results[1].success_rate:.0f}",
        str(differ),
        f"{export_s:.0f}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", action="append", required=True, type=Path,
                        help="a saved policy folder (repeatable)")  # fmt: skip
    parser.add_argument("--data", action="append", type=Path, default=None,
                        help="the dataset of each --policy, in order (optional)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=50, help="scenes per policy and backend")
    parser.add_argument("--import", dest="imports", action="append", default=[],
                        help="a module or .py file with the policies' tasks")  # fmt: skip
    args = parser.parse_args()
    from oneact_gym.tasks import load_user_tasks

    load_user_tasks(args.imports)
    header = ["policy", "max abs chunk diff [m] (1000 obs)", "torch ms/chunk", "onnxruntime "
              "ms/chunk", "speed-up", "success torch %", "success onnx %", "scenes that differ",
              "export s"]  # fmt: skip
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    datas = args.data or [None] * len(args.policy)
    for folder, data in zip(args.policy, datas, strict=True):
        print("| " + " | ".join(row(folder, args.episodes, data)) + " |", flush=True)


if __name__ == "__main__":
    main()
