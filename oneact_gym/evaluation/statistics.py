"""The statistics every report uses: Wilson intervals of a success rate, exact McNemar tests of
two rules on the same scenes."""

from __future__ import annotations

import math

__all__ = ["mcnemar_exact", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``).

    Returns ``(lo, hi)`` in ``[0, 1]``; ``(0.0, 1.0)`` when ``n == 0``.
    """
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # the exact ends at k = 0 and k = n (rounding would leave 1e-16 off)
    lo = 0.0 if successes == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if successes == n else max(p, min(1.0, centre + half))
    return lo, hi


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value for paired success flags.

    ``only_a``: pairs (same scene, same model) where only A succeeded; ``only_b``: only B. The
    pairs where both or neither succeeded carry no information. Under "A and B are equally
    good" the ``only_a + only_b`` discordant pairs split like fair coin flips, so the p-value is
    the two-sided binomial tail ``min(1, 2 P[X <= min(only_a, only_b)])``, X ~ Bin(n, 1/2).
    Returns 1.0 with no discordant pair.
    """
    if only_a < 0 or only_b < 0:
        raise ValueError(f"counts must be >= 0, got {only_a}, {only_b}")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2**n
    return min(1.0, 2.0 * tail)
