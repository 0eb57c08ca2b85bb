"""Statistics of the report: Welch's t-test between methods over training runs, and whether
the paper's ordering of the methods on unseen tasks holds."""

from __future__ import annotations

import numpy as np
from scipy.stats import t as student_t

PAPER_ORDERING = ("mcrr", "no_role", "mattar")  # the paper's claim on unseen tasks: >= in this order


def welch_test(a: list[float], b: list[float]) -> tuple[float, float, float] | None:
    """Welch's two-sample t-test of mean(a) - mean(b) over training runs (unequal variances):
    (difference, t, two-sided p), or None with fewer than 2 runs a side or no spread at all."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 2 or len(b) < 2:
        return None
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)  # squared standard errors
    if va + vb == 0:
        return None
    diff = float(a.mean() - b.mean())
    t = diff / np.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))  # Welch-Satterthwaite
    return diff, float(t), float(2 * student_t.sf(abs(t), dof))


def ordering_verdict(by_method: dict[str, list[float]], budgets: set) -> str | None:
    """Whether the paper's ordering holds on the methods' mean unseen win rates, with caveats."""
    present = [m for m in PAPER_ORDERING if m in by_method]
    if len(present) < 2:
        return None
    means = [float(np.mean(by_method[m])) for m in present]
    verdict = "holds" if all(a >= b for a, b in zip(means, means[1:])) else "does not hold"
    caveats = []
    fewest = min(len(by_method[m]) for m in present)
    if fewest < 3:
        caveats.append(f"only {fewest} training run(s) for some method; the check needs 3 seeds each")
    if len(budgets) > 1 and None not in budgets and max(budgets) > 1.05 * min(budgets):
        caveats.append(f"unequal budgets ({min(budgets):,} to {max(budgets):,} env steps)")
    chain = (
        f"{present[0]} {means[0]:.3f}"
        + "".join(  # the relation as measured, link by link
            f" {'>=' if a >= b else '<'} {m} {b:.3f}" for m, a, b in zip(present[1:], means, means[1:])
        )
    )
    tests = []  # is each difference more than seed noise?
    pairs = list(zip(present, present[1:])) + ([(present[0], present[-1])] if len(present) > 2 else [])
    for m_a, m_b in pairs:  # each link, and the two ends (mcrr - mattar)
        result = welch_test(by_method[m_a], by_method[m_b])
        if result:
            diff, t, p = result
            tests.append(
                f"{m_a} - {m_b} = {diff:+.3f} (Welch t = {t:.2f}, p = {p:.2f}, "
                f"{len(by_method[m_a])} vs {len(by_method[m_b])} runs"
                + ("; not significant at 0.05" if p >= 0.05 else "")
                + ")"
            )
    return (
        f"Paper's ordering on unseen tasks ({' >= '.join(present)}): **{verdict}** here "
        f"({chain}"
        + "".join("; " + c for c in caveats)
        + ").\n"
        + (f"Differences over training runs: {'; '.join(tests)}.\n" if tests else "")
    )
