"""The ``rtc`` rule's training options side by side in the execution suite (issue #28).

    python benchmarks/rtc_variants.py --out runs/suite -- --tasks push --demos 100 --seeds 0,1 \
        --episodes 50 --perturbations clean,latency,wallclock

Registers one execution mode per variant below: the ``rtc`` rule on a policy trained with
``rtc_max_prefix=10`` and the variant's :class:`~oneact_gym.policies.ACTConfig` options
(``rtc_prefix_dropout``, ``rtc_prefix_noise``, ``rtc_mask_prefix_loss``), then runs ``oneact-gym
bench --suite execution --budget cpu`` with rules ``none``, ``rtc`` and the variants (``--rules``
after ``--`` replaces them) and the arguments after ``--``. The suite trains each variant's
model beside the plain one (``models/<task>/d<N>_s<seed>+rtc_...``, the same data, steps and
seed) and prints its report: success, the paired test against each condition's best rule, and
smoothness. Resumable as the suite is: models and cells already in ``--out`` are reused.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

#: variant -> ACTConfig options over ``rtc``'s ``rtc_max_prefix=10``
VARIANTS: dict[str, dict[str, object]] = {
    "rtc_mask": {"rtc_mask_prefix_loss": True},
    "rtc_drop50": {"rtc_prefix_dropout": 0.5},
    "rtc_drop50_mask": {"rtc_prefix_dropout": 0.5, "rtc_mask_prefix_loss": True},
    "rtc_drop50_noise": {"rtc_prefix_dropout": 0.5, "rtc_prefix_noise": 0.3},
}


def register_variants(names: list[str]) -> None:
    """Register ``names`` of :data:`VARIANTS` as modes copying ``rtc``'s rule and parameters."""
    from oneact_gym.execution.registry import get_mode, register_mode

    rtc = get_mode("rtc")
    for name in names:
        conf = {**dict(rtc.policy_config), **VARIANTS[name]}
        spec = dataclasses.replace(
            rtc, name=name, policy_config=conf, groups=frozenset(), in_suite=False,
            description=f"rtc on a policy trained with {VARIANTS[name]}",
        )  # fmt: skip
        register_mode(spec, replace=True)


def main() -> int:
    argv = sys.argv[1:]
    rest = argv[argv.index("--") + 1 :] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="suite folder (resumed)")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="names of VARIANTS")
    args = parser.parse_args(own)
    names = [v for v in args.variants.split(",") if v]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; known: {sorted(VARIANTS)}")
    register_variants(names)
    from oneact_gym.cli import main as cli

    rules = ["--rules", ",".join(["none", "rtc", *names])] if "--rules" not in rest else []
    return cli(["bench", "--suite", "execution", "--budget", "cpu", "--out", args.out,
                *rules, *rest])  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
