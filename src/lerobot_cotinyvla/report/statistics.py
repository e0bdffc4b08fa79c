"""Confidence intervals and exact tests for success rates, and the paper's published results to compare with.

- ``wilson_interval``: the Wilson score interval, which reproduces every LIBERO-Plus suite total the paper prints
  (Table ``tab:wilson``, all 48 entries) and the 79/80 closed-loop episodes to the printed decimal;
- ``difference_interval``: Newcombe's hybrid score interval for a margin, two rates' Wilson intervals combined;
  at the paper's counts it agrees with the unpooled normal intervals of ``tab:margins`` to 0.01 points and,
  unlike them, stays valid at 0% and 100%;
- ``mcnemar_exact``: the exact McNemar test, which reproduces the paper's paired interventions
  (``tab:interventions``).

``load_published_results`` returns the paper's tables as shipped in ``published_results.json``.
"""

from __future__ import annotations

import json
import math
import numbers
from importlib import resources
from statistics import NormalDist

from lerobot_cotinyvla.errors import InputError


def _z(confidence: float) -> float:
    """Two-sided standard-normal quantile, 1.95996 at 95%.

    The paper's printed intervals agree with both this and the rounded 1.96; the exact quantile keeps other
    confidence levels correct.
    """
    if not 0 < confidence < 1:
        raise InputError(f"confidence: expected a level strictly between 0 and 1, got {confidence!r}")
    return NormalDist().inv_cdf(0.5 + confidence / 2)


def _proportion(successes: float, trials: int, successes_name: str, trials_name: str) -> float:
    # Written as `not (...)` so that NaN, which fails every comparison, is rejected too.
    if not trials > 0:
        raise InputError(f"{trials_name}: expected a positive number of trials, got {trials!r}")
    if not 0 <= successes <= trials:
        raise InputError(
            f"{successes_name}: expected a success count between 0 and {trials_name}={trials!r}, got {successes!r}"
        )
    return successes / trials


def wilson_interval(successes: float, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial success rate, as fractions ``(low, high)``.

    Chosen over the Wald interval p +/- z*sqrt(p(1-p)/n) because success rates of a good policy sit near 1, where
    Wald collapses (20/20 gives [1, 1]) and undercovers; Wilson stays inside [0, 1] and keeps its coverage there
    (20/20 gives [0.839, 1]). It is also what the paper prints: 2181/2402 gives [89.6, 91.9] percent.
    """
    p = _proportion(successes, trials, "successes", "trials")
    z = _z(confidence)
    z2n = z * z / trials
    centre = (p + z2n / 2) / (1 + z2n)
    half = z * math.sqrt(p * (1 - p) / trials + z2n / (4 * trials)) / (1 + z2n)
    # At 0 or all successes the bound is exactly 0 or 1; rounding can carry it an ulp outside [0, 1].
    return max(0.0, centre - half), min(1.0, centre + half)


def difference_interval(s1: float, n1: int, s2: float, n2: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """Difference of two independent success rates, p1 - p2, with its interval: ``(diff, low, high)`` as fractions.

    The interval is Newcombe's hybrid score interval (Newcombe 1998, "Interval estimation for the difference
    between independent proportions", Statistics in Medicine 17:873-890, method 10), built from the Wilson interval
    (l, u) of each rate:

        low = diff - sqrt((p1 - l1)^2 + (u2 - p2)^2),  high = diff + sqrt((u1 - p1)^2 + (p2 - l2)^2).

    Chosen over the unpooled normal interval diff +/- z*sqrt(p1(1-p1)/n1 + p2(1-p2)/n2), the one the paper's margins
    print, because that one gives a rate of 0 or 1 no width of its own: 4/4 against 97% of 500 would be
    +3.00 [+1.50, +4.50], the baseline's uncertainty alone. Each Wilson bound keeps its width at 0 and n successes,
    so this interval does too, and it stays inside [-1, 1] (low >= l1 - u2). Where the normal approximation holds,
    as at the paper's LIBERO-Plus counts (thousands of episodes at 70-91%), the two agree to 0.01 points.

    It treats the two rates as independent samples: two policies run on the same episodes are paired, and
    ``mcnemar_exact`` on their per-episode outcomes is then the sharper test, but the baselines publish percentages
    only. Successes may be fractional, a published rate times its trials: the paper's margins take CoTinyVLA's
    own count against the baseline's printed percentage (2181/2402 against 0.861 * 2402: +4.70).
    """
    p1 = _proportion(s1, n1, "s1", "n1")
    p2 = _proportion(s2, n2, "s2", "n2")
    low1, high1 = wilson_interval(s1, n1, confidence)
    low2, high2 = wilson_interval(s2, n2, confidence)
    diff = p1 - p2
    return diff, diff - math.hypot(p1 - low1, high2 - p2), diff + math.hypot(high1 - p1, p2 - low2)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for paired success/failure outcomes of a reference and an intervention.

    ``b``: episodes the reference solved and the intervention failed; ``c``: the reverse. Episodes with the same
    outcome under both say nothing about a difference, so under the null each of the b + c discordant episodes
    falls either way with probability 1/2: b ~ Binomial(b + c, 1/2), and the p-value doubles the smaller tail,
    capped at 1. Exact, not the chi-square form, because intervention runs are small: 40 paired episodes in the
    paper, where one discordant episode gives p = 1 and the uncorrected chi-square form 0.32. Integer arithmetic
    keeps it exact for any count.
    """
    for name, count in (("b", b), ("c", c)):
        if not isinstance(count, numbers.Integral) or count < 0:
            raise InputError(f"{name}: expected a non-negative integer count of discordant episodes, got {count!r}")
    n = b + c
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2**n)


def load_published_results() -> dict:
    """The paper's published results, read from the package's ``published_results.json``.

    Standard LIBERO per suite (``libero``), LIBERO-Plus per suite and perturbation axis with the success counts and
    Wilson intervals of ``tab:wilson`` (``libero_plus``) and the margins (``libero_plus.margins``), the closed-loop
    episodes, the test-time interventions and the reasoning-consistency counts. Every number is as printed; each
    entry's ``source`` names its table and each baseline's ``citation`` the paper's key (null where the paper's row
    carries none). Suites use LeRobot's names: the paper's Long is ``libero_10``.
    """
    text = resources.files("lerobot_cotinyvla.report").joinpath("published_results.json").read_text(encoding="utf-8")
    return json.loads(text)
