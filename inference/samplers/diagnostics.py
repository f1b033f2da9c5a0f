"""Convergence diagnostics of MCMC chains: rank-normalised split R-hat and bulk ESS.

The definitions of Vehtari, Gelman, Simpson, Carpenter and Bürkner (2021), as ArviZ computes
them (``method="rank"`` and ``"bulk"``), so that the library needs no ArviZ to check itself:

* split every chain in two halves (C chains of N draws -> 2C of N // 2);
* rank-normalise: pool the draws, give tied draws their average rank r, and map to
  ``z = Phi^-1((r - 3/8) / (n + 1/4))``;
* R-hat = max of the classic sqrt(((N-1)/N W + B/N) / W) on z and on the z of the folded
  draws |x - median|;
* ESS = C N / tau, with tau = -1 + 2 sum of Geyer's initial monotone sequence of paired
  autocorrelations (computed by FFT), on z.

Discrete (tied) draws are handled by the average ranks. Where every draw of a quantity is the
same, both are undefined: NaN.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri
from scipy.stats import rankdata

__all__ = ["ess", "rhat"]


def _split(x: np.ndarray) -> np.ndarray:
    """(C, N, ...) -> (2C, N // 2, ...)."""
    half = x.shape[1] // 2
    return np.concatenate([x[:, :half], x[:, x.shape[1] - half:]], axis=0)


def _z(x: np.ndarray) -> np.ndarray:
    """Rank-normalised draws, pooled over chains and draws (axis 0 and 1)."""
    C, N = x.shape[:2]
    flat = x.reshape(C * N, -1)
    r = rankdata(flat, axis=0, method="average")
    return ndtri((r - 0.375) / (C * N + 0.25)).reshape(x.shape)


def _constant(x: np.ndarray) -> np.ndarray:
    flat = x.reshape(x.shape[0] * x.shape[1], -1)
    return (flat == flat[:1]).all(0).reshape(x.shape[2:])


def _rhat_classic(x: np.ndarray) -> np.ndarray:
    C, N = x.shape[:2]
    means = x.mean(1)
    within = x.var(1, ddof=1).mean(0)
    between = N * means.var(0, ddof=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(((N - 1) / N * within + between / N) / within)


def rhat(draws) -> np.ndarray:
    """Rank-normalised split R-hat of (C, N, ...) draws, per trailing entry (NaN if constant;
    needs N >= 4)."""
    x = np.asarray(draws, dtype=np.float64)
    if x.ndim < 2 or x.shape[1] < 4:
        raise ValueError(f"R-hat needs (chains, draws >= 4, ...) draws, got shape {x.shape}")
    split = _split(x)
    folded = np.abs(split - np.median(split.reshape(-1, *split.shape[2:]), axis=0))
    out = np.maximum(_rhat_classic(_z(split)), _rhat_classic(_z(folded)))
    return np.where(_constant(x), np.nan, out)


def _autocov(x: np.ndarray) -> np.ndarray:
    """(C, N, M) -> (C, N, M) autocovariance per chain by FFT (biased, lag 0..N-1)."""
    N = x.shape[1]
    centred = x - x.mean(1, keepdims=True)
    size = 1 << int(np.ceil(np.log2(2 * N)))
    f = np.fft.rfft(centred, n=size, axis=1)
    return np.fft.irfft(f * np.conj(f), n=size, axis=1)[:, :N] / N


def _tau(rho: np.ndarray) -> float:
    """Integrated autocorrelation time from autocorrelations ``rho`` (N,), rho[0] = 1: Geyer's
    initial positive then monotone sequence, as ArviZ truncates and averages them."""
    N = len(rho)
    r = np.zeros(N)
    r[0], r[1] = 1.0, rho[1]
    even, odd, t = 1.0, rho[1], 1
    while t < N - 3 and even + odd > 0.0:
        even, odd = rho[t + 1], rho[t + 2]
        if even + odd >= 0:
            r[t + 1], r[t + 2] = even, odd
        t += 2
    max_t = t - 2
    if even > 0:
        r[max_t + 1] = even
    t = 1
    while t <= max_t - 2:
        if r[t + 1] + r[t + 2] > r[t - 1] + r[t]:
            r[t + 1] = r[t + 2] = (r[t - 1] + r[t]) / 2.0
        t += 2
    return -1.0 + 2.0 * r[: max_t + 1].sum() + r[max_t + 1: max_t + 2].sum()


def _ess_one(z: np.ndarray) -> np.ndarray:
    """ESS of (C, N, M) draws per column m."""
    C, N, M = z.shape
    acov = _autocov(z)
    mean_var = acov[:, 0].mean(0) * N / (N - 1)
    var_plus = mean_var * (N - 1) / N + (z.mean(1).var(0, ddof=1) if C > 1 else 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = 1 - (mean_var - acov.mean(0)) / var_plus  # (N, M)
    return np.array([C * N / max(_tau(rho[:, m]), 1 / np.log10(C * N)) for m in range(M)])


def ess(draws) -> np.ndarray:
    """Bulk effective sample size of (C, N, ...) draws per trailing entry (NaN if constant)."""
    x = np.asarray(draws, dtype=np.float64)
    if x.ndim < 2 or x.shape[1] < 4:
        raise ValueError(f"ESS needs (chains, draws >= 4, ...) draws, got shape {x.shape}")
    z = _z(_split(x))
    flat = z.reshape(z.shape[0], z.shape[1], -1)
    out = _ess_one(flat).reshape(x.shape[2:])
    return np.where(_constant(x), np.nan, out)
