"""Success rates and their 95 % intervals: one seed's (Wilson), several seeds' (pooled).

What is where:

- :func:`wilson_interval`: the Wilson score interval of ``successes / trials``;
- :class:`Rate`: ``successes / trials`` summed over some rows of one training seed, with
  its Wilson interval (every entry of the tables when a cell has one seed);
- :class:`SeedsRate`: the rates of several training seeds of one setting, their mean
  and an interval that includes the seed-to-seed spread (method below);
- :func:`pool_seeds`: a :class:`Rate` for one seed, a :class:`SeedsRate` for several;
- :func:`student_t_quantile`: the two-sided Student t quantile that interval uses;
- :func:`coefficient_of_variation`: the relative dispersion of a model's rates.

:mod:`dipole_trl.experiments.table_builders` builds the tables from these;
nothing here reads a file or prints a table.

Pooling seeds. A trained policy's success rate varies from seed to seed (its
initialization, its demonstrations, its evaluation episodes) and, for one seed, from
trial to trial (the binomial variance). With ``k >= 2`` seeds of rates
``p_i = s_i / n_i``:

- the pooled rate is the mean over seeds, ``p = (1/k) sum_i p_i`` (a seed is the unit
  that is replicated; with equal trials per seed it is ``sum s_i / sum n_i``);
- the trials' part of the interval is the Wilson interval ``[w_lo, w_hi]`` of ``p`` over
  all the trials (``n = k^2 / sum_i 1 / n_i``, which is ``sum n_i`` with equal trials);
- the seeds' part is the half-width of the t-interval of the seeds' rates,
  ``h = t(k - 1) * sd(p_i) / sqrt(k)``, with ``sd`` the sample standard deviation and
  ``t(k - 1)`` the two-sided 95 % quantile of Student's t with ``k - 1`` degrees of
  freedom (12.7 for two seeds, 4.30 for three, 2.78 for five);
- the two are added in quadrature on each side (as the MOVER method combines limits:
  Zou & Donner 2008, Newcombe 2013):
  ``[p - sqrt((p - w_lo)^2 + h^2), p + sqrt((w_hi - p)^2 + h^2)]``, clipped to [0, 1].

The interval is never narrower than the Wilson interval of all the trials nor than the
t-interval of the seeds' rates. It counts the trials' variance twice (the seeds' spread
holds it too), so it errs wide: in a simulation of 2, 3 and 5 seeds of 50 trials, rates
0.03 to 0.5 and a seed-to-seed standard deviation 0 to 0.2, it held the mean of the
seeds' population in 95 to 99.8 % of the draws (the t-interval alone: 75 to 95 %). One
seed is a :class:`Rate`: the Wilson interval, unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "Z95",
    "wilson_interval",
    "student_t_quantile",
    "Rate",
    "SeedsRate",
    "pool_seeds",
    "coefficient_of_variation",
]

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def _wilson(p: float, n: float, z: float) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``p`` observed over ``n`` trials
    (``n`` need not be an integer: an effective number of trials)."""
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # (rounding can push a bound past p at p = 0 or 1)
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default).

    Examples:
        >>> lo, hi = wilson_interval(12, 50)
        >>> round(lo, 4), round(hi, 4)
        (0.143, 0.3741)
    """
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= trials, trials > 0; got {successes}/{trials}"
        )
    return _wilson(successes / trials, trials, z)


def _t_two_sided(t: float, df: int) -> float:
    """``P(|T| < t)`` for Student's t with an integer ``df`` (Abramowitz & Stegun 26.7.3-4)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2:  # odd: (2 / pi) (theta + sin cos (1 + 2/3 cos^2 + 2*4/(3*5) cos^4 + ...))
        term, total = 1.0, 1.0 if df > 1 else 0.0
        for j in range(1, (df - 1) // 2):
            term *= (2 * j) / (2 * j + 1) * c2
            total += term
        return 2 / math.pi * (theta + (s * math.cos(theta) * total if df > 1 else 0.0))
    term = total = 1.0  # even: sin (1 + 1/2 cos^2 + 1*3/(2*4) cos^4 + ...)
    for j in range(1, df // 2):
        term *= (2 * j - 1) / (2 * j) * c2
        total += term
    return s * total


def student_t_quantile(df: int, level: float = 0.95) -> float:
    """The two-sided ``level`` quantile of Student's t with ``df`` degrees of freedom:
    ``t`` with ``P(|T| < t) = level`` (``df`` a positive integer).

    Examples:
        >>> round(student_t_quantile(2), 4), round(student_t_quantile(1000), 3)
        (4.3027, 1.962)
    """
    if not isinstance(df, int) or df < 1 or not 0 < level < 1:
        raise ValueError(f"student_t_quantile: need an integer df >= 1 and 0 < level < 1; got {df}, {level}")
    lo, hi = 0.0, 1.0
    while _t_two_sided(hi, df) < level:
        hi *= 2
    for _ in range(200):  # bisection to the last bit
        mid = (lo + hi) / 2
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if _t_two_sided(mid, df) < level else (lo, mid)
    return hi


@dataclass(frozen=True)
class Rate:
    """``successes / trials`` pooled over some rows, with its 95 % Wilson interval."""

    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)

    def __str__(self) -> str:
        lo, hi = self.interval
        return f"{self.rate:.2f} ({self.successes}/{self.trials}) [{lo:.2f}, {hi:.2f}]"


@dataclass(frozen=True)
class SeedsRate:
    """The rates of ``k >= 2`` training seeds of one setting: their mean, and a 95 %
    interval that includes the seed-to-seed spread (module docstring: the method).

    Args:
        seeds: ``(seed, Rate)`` of each seed, in seed order.

    Examples:
        >>> pooled = pool_seeds({42: (28, 50), 43: (25, 50), 44: (30, 50)})
        >>> print(pooled)
        0.55 (seeds 42/43/44: 28/50, 25/50, 30/50) [0.40, 0.70]
        >>> round(pooled.spread, 4)
        0.0503
    """

    seeds: tuple[tuple[int, Rate], ...]

    def __post_init__(self):
        if len(self.seeds) < 2:
            raise ValueError(f"SeedsRate: needs 2 or more seeds, got {len(self.seeds)} (one is a Rate)")

    @property
    def successes(self) -> int:
        return sum(r.successes for _, r in self.seeds)

    @property
    def trials(self) -> int:
        return sum(r.trials for _, r in self.seeds)

    @property
    def rate(self) -> float:
        """The mean of the seeds' rates."""
        return sum(r.rate for _, r in self.seeds) / len(self.seeds)

    @property
    def spread(self) -> float:
        """The sample standard deviation of the seeds' rates."""
        k, p = len(self.seeds), self.rate
        return math.sqrt(sum((r.rate - p) ** 2 for _, r in self.seeds) / (k - 1))

    @property
    def interval(self) -> tuple[float, float]:
        k, p = len(self.seeds), self.rate
        w_lo, w_hi = _wilson(p, k * k / sum(1 / r.trials for _, r in self.seeds), Z95)
        h = student_t_quantile(k - 1) * self.spread / math.sqrt(k)
        return max(0.0, p - math.hypot(p - w_lo, h)), min(1.0, p + math.hypot(w_hi - p, h))

    def __str__(self) -> str:
        lo, hi = self.interval
        names = "/".join(str(s) for s, _ in self.seeds)
        counts = ", ".join(f"{r.successes}/{r.trials}" for _, r in self.seeds)
        return f"{self.rate:.2f} (seeds {names}: {counts}) [{lo:.2f}, {hi:.2f}]"


def pool_seeds(counts: Mapping[int, tuple[int, int]]) -> Rate | SeedsRate | None:
    """``{seed: (successes, trials)}`` as one entry: ``None`` without trials, a
    :class:`Rate` for one seed (its Wilson interval), a :class:`SeedsRate` for several.

    A seed without trials (``(0, 0)``) is left out.

    Examples:
        >>> pool_seeds({42: (12, 50)})
        Rate(successes=12, trials=50)
        >>> pool_seeds({}) is None
        True
    """
    kept = sorted((seed, Rate(s, n)) for seed, (s, n) in counts.items() if n)
    if not kept:
        return None
    if len(kept) == 1:
        return kept[0][1]
    return SeedsRate(tuple(kept))


def coefficient_of_variation(values: Sequence[float]) -> float | None:
    """Population standard deviation / mean; ``None`` for fewer than 2 values or mean 0."""
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    if mean == 0:
        return None
    return math.sqrt(sum((v - mean) ** 2 for v in values) / len(values)) / mean
