"""The result of :func:`inference.log_evidence`, and the small statistics its estimators share."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..results.codec import Reader, plain
from ..results.kinds import register_result

__all__ = ["Evidence", "batch_means_log", "log_mean_exp"]


@dataclass(frozen=True)
class Evidence:
    """``log p(y | model, prior)`` with the policy (and every latent variable) integrated out.

    Attributes:
        log_evidence: the (estimated) log evidence in nats.
        stderr: its standard error (0 when exact, and for the ELBO, a bound).
        method: ``"exact"``, ``"chib"``, ``"ais"``, ``"importance"`` or ``"elbo"``.
        diagnostics: method-specific numbers (ESS, number of policies, ...);
            ``diagnostics["bound"]`` is True for a lower bound (the ELBO).
        normaliser_estimated: whether a prior normaliser inside it was only estimated (Potts'
            log Z by AIS on large graphs); its standard error is in ``stderr`` as well.
        seconds: wall time.

    Saved and loaded by :func:`inference.save` / :func:`inference.load` (result kind
    ``"evidence"``).
    """

    log_evidence: float
    stderr: float
    method: str
    diagnostics: dict = field(default_factory=dict)
    normaliser_estimated: bool = False
    seconds: float = 0.0

    @property
    def bound(self) -> bool:
        """Whether :attr:`log_evidence` is only a lower bound (the ELBO)."""
        return bool(self.diagnostics.get("bound", False))

    def describe(self) -> dict:
        """A JSON-able dict of every field (numbers in diagnostics as Python floats/ints)."""
        def plain(v):
            if isinstance(v, np.generic):
                return v.item()
            return v
        return {"log_evidence": float(self.log_evidence), "stderr": float(self.stderr),
                "method": self.method, "normaliser_estimated": bool(self.normaliser_estimated),
                "seconds": float(self.seconds),
                "diagnostics": {k: plain(v) for k, v in self.diagnostics.items()}}

    def __str__(self) -> str:
        kind = " (lower bound)" if self.bound else ""
        est = ", normaliser estimated" if self.normaliser_estimated else ""
        return (f"log evidence {self.log_evidence:.4f} ± {self.stderr:.4f} nats "
                f"[{self.method}{kind}{est}]")


def log_mean_exp(log_w) -> tuple[float, float, float]:
    """(log mean exp(log_w), its delta-method standard error, effective sample size) of
    importance log-weights (N,): ``se = sd(w) / (sqrt(N) mean(w))``, ESS = (sum w)^2 / sum w^2.
    """
    log_w = np.asarray(log_w, dtype=np.float64)
    top = log_w.max()
    if not np.isfinite(top):
        return -math.inf, math.inf, 0.0
    w = np.exp(log_w - top)
    n = len(w)
    mean = w.mean()
    se = float(w.std(ddof=1) / (math.sqrt(n) * mean)) if n > 1 else math.inf
    return float(top + math.log(mean)), se, float(w.sum() ** 2 / (w**2).sum())


def batch_means_log(values, n_batches: int = 10) -> tuple[float, float]:
    """(log of the mean, its standard error) of (C, N) MCMC values by batch means: each chain's
    draws are cut into ``n_batches`` batches; ``se(log m) = sd(batch means) / (sqrt(n) m)``."""
    v = np.asarray(values, dtype=np.float64)
    m = float(v.mean())
    if m <= 0:
        return -math.inf, math.inf
    C, N = v.shape
    nb = max(1, min(n_batches, N))
    size = N // nb
    batches = v[:, :nb * size].reshape(C, nb, size).mean(-1).reshape(-1)
    se = float(batches.std(ddof=1) / math.sqrt(len(batches))) if len(batches) > 1 else 0.0
    return math.log(m), se / m


def _encode(result: Evidence, prior) -> dict:
    return {"log_evidence": plain(result.log_evidence, "result.log_evidence"),
            "stderr": plain(result.stderr, "result.stderr"), "method": result.method,
            "diagnostics": plain(result.diagnostics, "result.diagnostics"),
            "normaliser_estimated": bool(result.normaliser_estimated),
            "seconds": float(result.seconds)}


def _decode(r: Reader, prior, model) -> Evidence:
    method = r.get("method")
    if not isinstance(method, str):
        raise r.fail("method", "must be a string")
    diagnostics = r.mapping("diagnostics", {}) or {}
    return Evidence(r.log_prob("log_evidence"), r.number("stderr", 0.0), method, diagnostics,
                    r.boolean("normaliser_estimated", False), r.number("seconds", 0.0, 0.0))


register_result("evidence", Evidence, _encode, _decode)
