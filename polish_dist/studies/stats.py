"""Comparisons over seeds, and the words a claim may use.

Each comparison is between the final evaluations of two methods' seeds: the difference of the
means, its 95% interval and the two-sided p of Welch's t-test (unequal variances, the
Welch-Satterthwaite degrees of freedom). A claim says "established" only at p < 0.05;
otherwise "not established (p = ...)", however large the difference looks. With fewer than
two seeds on a side there is no spread to test against: "not tested (n = ...)".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ALPHA = 0.05


@dataclass(frozen=True)
class Comparison:
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    diff: float  # mean_a - mean_b
    low: float  # 95% interval of diff
    high: float
    p: float  # two-sided Welch; nan when untestable

    @property
    def testable(self) -> bool:
        return np.isfinite(self.p)

    @property
    def established(self) -> bool:
        return self.testable and self.p < ALPHA

    def verdict(self) -> str:
        if not self.testable:
            return f"not tested (n = {self.n_a}, {self.n_b})"
        p = f"p = {self.p:.3f}" if self.p >= 0.001 else "p < 0.001"
        return f"established ({p})" if self.established else f"not established ({p})"

    def interval(self) -> str:
        if not self.testable:
            return f"{self.diff:+.1f}"
        return f"{self.diff:+.1f} [{self.low:+.1f}, {self.high:+.1f}]"


def welch(a, b) -> Comparison:
    """Method a against method b, each a list of per-seed values."""
    from scipy import stats

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    diff = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        return Comparison(len(a), len(b), float(a.mean()), float(b.mean()), diff, np.nan,
                          np.nan, np.nan)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = float(np.sqrt(va + vb))
    if se == 0.0:  # identical constants on both sides: no spread to test against
        p = 1.0 if diff == 0 else 0.0
        return Comparison(len(a), len(b), float(a.mean()), float(b.mean()), diff, diff, diff, p)
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    half = float(stats.t.ppf(1 - ALPHA / 2, dof)) * se
    p = float(2 * stats.t.sf(abs(diff) / se, dof))
    return Comparison(len(a), len(b), float(a.mean()), float(b.mean()), diff, diff - half,
                      diff + half, p)


def subject(methods, labels: dict) -> str:
    """The method a comparison sets against the others: the first of ``methods`` in
    ``labels``' order (POLISH where it ran, else e.g. DAgger in ``--methods dagger ppo_gated``)."""
    present = set(methods)
    return next((m for m in labels if m in present), next(iter(labels)))


def comparison_lines(finals: dict, labels: dict, against: str, heading: str) -> list[str]:
    """``against`` beside every other method of the same env (``finals``: (env, method) ->
    {seed: value}; ``labels``' order), as a markdown table under ``heading``: the means,
    the difference with its 95% interval, and the words a claim may use."""
    lines = [heading, "", f"| env | {labels[against]} (seeds) | against (seeds) | difference "
             "[95% interval] | claim: it is higher |", "| --- | --- | --- | ---: | --- |"]
    for env_id in sorted({e for e, _ in finals}):
        ours = finals.get((env_id, against))
        if not ours:
            continue
        for method in labels:
            theirs = finals.get((env_id, method))
            if method == against or not theirs:
                continue
            c = welch(list(ours.values()), list(theirs.values()))
            lines.append(f"| {env_id} | {c.mean_a:.1f} ({c.n_a}) | {labels[method]}: "
                         f"{c.mean_b:.1f} ({c.n_b}) | {c.interval()} | {c.verdict()} |")
    return lines
