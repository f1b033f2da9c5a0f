"""Solutions and checkers of the exercises of tutorials 12 and 13.

Each ``check_*`` takes the reader's answer: ``None`` (not attempted) prints the reference
solution's value and returns it; anything else is compared with the reference and raises an
``AssertionError`` saying what is wrong. The ``solve_*`` functions are the solutions.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaln

__all__ = ["check_ari", "check_conjugate_mean", "check_credible_set", "check_crp_probability",
           "check_mcse", "check_self_link", "solve_ari", "solve_conjugate_mean",
           "solve_credible_set", "solve_crp_probability", "solve_mcse", "solve_self_link"]


def _report(name: str, answer, reference, close) -> object:
    if answer is None:
        print(f"{name}: not attempted; the reference answer is {reference} "
              f"(solution in tutorials/answers/bayes.py)")
        return reference
    assert close(answer, reference), f"{name}: {answer} is not the answer ({reference})"
    print(f"{name}: correct")
    return answer


# ----------------------------------------------------------------------------- tutorial 12
def solve_conjugate_mean(alpha, counts) -> np.ndarray:
    """E[pi_s | a_1..n] under Dirichlet(alpha) with action counts n: (alpha + n) / sum."""
    post = np.asarray(alpha, dtype=float) + np.asarray(counts, dtype=float)
    return post / post.sum()


def check_conjugate_mean(answer, alpha, counts):
    ref = solve_conjugate_mean(alpha, counts)
    return _report("exercise 1", answer, ref,
                   lambda a, r: np.allclose(np.asarray(a, dtype=float), r, atol=1e-9))


def solve_credible_set(marginals, level: float = 0.9) -> set[int]:
    """The fewest actions whose probabilities reach ``level`` (most probable first)."""
    p = np.asarray(marginals, dtype=float)
    order = np.argsort(-p, kind="stable")
    out, mass = set(), 0.0
    for a in order:
        if mass >= level - 1e-12:
            break
        out.add(int(a))
        mass += p[a]
    return out


def check_credible_set(answer, marginals, level: float = 0.9):
    ref = solve_credible_set(marginals, level)
    return _report("exercise 2", None if answer is None else set(int(a) for a in answer), ref,
                   lambda a, r: a == r)


def solve_mcse(draws, ess: float) -> float:
    """Monte Carlo standard error of the mean of ``draws``: sd / sqrt(ESS)."""
    return float(np.std(np.asarray(draws, dtype=float), ddof=1) / math.sqrt(ess))


def check_mcse(answer, draws, ess: float):
    ref = solve_mcse(draws, ess)
    return _report("exercise 3", answer, ref, lambda a, r: abs(float(a) - r) <= 1e-6 * (1 + r))


# ----------------------------------------------------------------------------- tutorial 13
def solve_crp_probability(labels, alpha: float) -> float:
    """The CRP (Ewens) probability of the partition the labels induce:
    alpha^K Gamma(alpha) / Gamma(alpha + n) prod_k Gamma(n_k)."""
    n_k = np.unique(np.asarray(labels), return_counts=True)[1]
    log_p = (len(n_k) * math.log(alpha) + gammaln(alpha) - gammaln(alpha + n_k.sum())
             + gammaln(n_k).sum())
    return float(math.exp(log_p))


def check_crp_probability(answer, labels, alpha: float):
    ref = solve_crp_probability(labels, alpha)
    return _report("exercise 1", answer, ref, lambda a, r: abs(float(a) - r) <= 1e-9 * (1 + r))


def solve_ari(a, b) -> float:
    """The adjusted Rand index from the contingency table of two labelings."""
    a, b = np.asarray(a), np.asarray(b)
    table = np.zeros((a.max() + 1, b.max() + 1))
    np.add.at(table, (a, b), 1)
    pairs = lambda x: (x * (x - 1) / 2).sum()  # noqa: E731
    index, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    expected = rows * cols / pairs(np.array([len(a)]))
    top = (rows + cols) / 2
    return 1.0 if top == expected else float((index - expected) / (top - expected))


def check_ari(answer, a, b):
    ref = solve_ari(a, b)
    return _report("exercise 2", answer, ref, lambda x, r: abs(float(x) - r) <= 1e-9)


def solve_self_link(ddcrp, state: int) -> float:
    """p(c_s = s) = alpha / (alpha + sum_{j != s} f(d_sj)) under a ddCRP."""
    w = np.exp(ddcrp.link_weights()[state])
    return float(w[state] / w.sum())


def check_self_link(answer, ddcrp, state: int):
    ref = solve_self_link(ddcrp, state)
    return _report("exercise 3", answer, ref, lambda a, r: abs(float(a) - r) <= 1e-9)

