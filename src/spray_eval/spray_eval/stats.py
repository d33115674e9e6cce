"""Intervals for the benchmark's rates: Wilson's score interval for a rate, and the paired difference of two methods
judged on the same leaves (same rows, seeds and jolts). No ROS."""

from __future__ import annotations

import math
from dataclasses import dataclass

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval of a binomial rate (better than the normal one near 0 and 1; (0, 1) when n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be within 0..n, got {successes} of {n}")
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class PairedDifference:
    """rate(A) − rate(B) over the same n leaves: `a_only` effective for A alone, `b_only` for B alone."""

    n: int
    a_only: int
    b_only: int

    @property
    def difference(self) -> float:
        return (self.a_only - self.b_only) / self.n if self.n else 0.0

    def interval(self, z: float = Z95) -> tuple[float, float]:
        """The Wald interval of a difference of paired proportions (Agresti & Min's +1 adjustment for small
        counts: one pseudo-pair of each discordant kind and n + 2)."""
        if self.n <= 0:
            return -1.0, 1.0
        n, b, c = self.n + 2, self.a_only + 1, self.b_only + 1
        d = (b - c) / n
        se = math.sqrt(max(0.0, (b + c) - (b - c) ** 2 / n)) / n
        return max(-1.0, d - z * se), min(1.0, d + z * se)


def paired_difference(effective_a: dict, effective_b: dict) -> PairedDifference:
    """From {leaf key: effective?} of two methods; only the leaves both saw count."""
    keys = effective_a.keys() & effective_b.keys()
    a_only = sum(1 for k in keys if effective_a[k] and not effective_b[k])
    b_only = sum(1 for k in keys if effective_b[k] and not effective_a[k])
    return PairedDifference(len(keys), a_only, b_only)
