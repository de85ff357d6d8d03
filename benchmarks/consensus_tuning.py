"""Tune ``consensus`` (m, tol) on scenes the execution suite does not report on.

The suite reports on scene seeds 200000.. (``BenchConfig.eval_seed``); this script evaluates on
``--eval-seed`` (default 300000: other scenes) and other perturbation draws
(``--perturbation-seed``, default 1; the suite's is 0), with the suite's trained models, so the
values it picks are not tuned on the reported episodes. Prints one table: success [%] per
(m, tol) and condition, pooled over the given models, with ``chunk_m`` at the same m and
``none`` beside them for reference. Nothing is cached or written.

    python benchmarks/consensus_tuning.py --suite-out runs/bench_execution \\
        --models push/d100_s0,pick_and_place/d100_s0 --m 3,5 --tol 0.005,0.01,0.02
    python benchmarks/consensus_tuning.py ... --m 5 --tol 0.1 --align 0,5,10 \\
        --conditions clean,latency:2,latency:5 --no-chunk-m
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

CONDITIONS = ("clean", "obs_noise:0.005", "action_noise:0.01", "displace:0.04")


def _floats(text: str) -> list[float]:
    return [float(t) for t in text.split(",") if t]


def main(argv: list[str] | None = None) -> None:
    """Run the sweep and print the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--suite-out", type=Path, required=True, help="an execution-suite folder")
    ap.add_argument("--models", required=True, help="<task>/<d..._s...>, comma separated")
    ap.add_argument("--m", default="3,5", help="n_action_steps values")
    ap.add_argument("--tol", default="0.005,0.01,0.02", help="tol values [m]")
    ap.add_argument("--align", default="0", help="align values [control steps] (0: off)")
    ap.add_argument("--no-chunk-m", action="store_true", help="leave chunk_m out of the table")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="name:size, comma sep.")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=300000)
    ap.add_argument("--perturbation-seed", type=int, default=1)
    ap.add_argument("--envs", type=int, default=5)
    args = ap.parse_args(argv)

    import torch
    from oneact_gym.wrappers.perturbations import make_perturbation
    from oneact_gym.wrappers.temporal_ensemble import TemporalEnsembleWrapper

    from oneact_gym.envs.controller import EVAL_K_POS
    from oneact_gym.evaluation import evaluate_success
    from oneact_gym.experiments.stages import EvalEnvs
    from oneact_gym.policies import ActionChunkPolicy

    torch.set_num_threads(1)
    ms = [int(v) for v in _floats(args.m)]
    tols = _floats(args.tol)
    conds = [(c.split(":")[0], float(c.split(":")[1]) if ":" in c else 0.0)
             for c in args.conditions.split(",")]  # fmt: skip
    rules: list[tuple[str, str, dict]] = [("none", "none", {})]
    aligns = [int(v) for v in _floats(args.align)]
    for m in ms:
        if not args.no_chunk_m:
            rules.append((f"chunk_m m={m}", "chunk_m", {"n_action_steps": m}))
        for t in tols:
            for a in aligns:
                name = f"consensus m={m} tol={t:g}" + (f" align={a}" if a else "")
                rules.append((name, "consensus", {"n_action_steps": m, "tol": t, "align": a}))
    wins: dict[tuple[str, str], list[int]] = {}
    t0 = time.perf_counter()
    for model in args.models.split(","):
        task = model.split("/")[0]
        policy = ActionChunkPolicy.load(args.suite_out / "models" / model, device="cpu")
        kw = {"obs_mode": "state", "k_pos": EVAL_K_POS}
        with EvalEnvs(task, min(args.envs, args.episodes), kw) as envs:
            for pert, size in conds:
                for name, mode, params in rules:
                    wrapped = [make_perturbation(e, pert, size, seed=args.perturbation_seed)
                               for e in envs.get()]  # fmt: skip
                    res = evaluate_success(
                        TemporalEnsembleWrapper(policy, mode=mode, **params), wrapped,
                        args.episodes, seed=args.eval_seed, progress_bar=False,
                    )  # fmt: skip
                    key = (name, f"{pert}_{size:g}" if pert != "clean" else "clean")
                    acc = wins.setdefault(key, [0, 0])
                    acc[0] += round(res.success_rate * res.n_episodes)
                    acc[1] += res.n_episodes
        print(f"# {model} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    names = [r[0] for r in rules]
    cols = list(dict.fromkeys(c for _, c in wins))
    print(f"\nsuccess [%] on scene seeds {args.eval_seed}.. (perturbation seed "
          f"{args.perturbation_seed}), pooled over {args.models}\n")  # fmt: skip
    print("| rule | " + " | ".join(cols) + " | mean |")
    print("|---|" + "---|" * (len(cols) + 1))
    for n in names:
        vals = [100.0 * wins[(n, c)][0] / wins[(n, c)][1] for c in cols]
        cells = " | ".join(f"{v:.0f}" for v in vals)
        print(f"| {n} | {cells} | {sum(vals) / len(vals):.1f} |")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
