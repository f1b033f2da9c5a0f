"""Peer rows: another engine timed on (a share of) a problem, with its agreement checks.

A :class:`Peer` is a name, a ``prepare(share)`` that builds the peer's own inputs outside the
timed call and returns the call to time, and readers of that call's output (log-likelihood,
state marginals, transition counts). :func:`run_peer` times it and adds one row per case of
ours; the checks compare what it produced with our engine on the same share:
``max |marginal diff|`` (state marginals, absolute) and ``max |count diff| / max count``
(summed pairwise posteriors). A peer whose package is missing is skipped with a note.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, partial
from typing import Any

import numpy as np

import pgm

from . import engines as E
from ._timing import Timing, measure
from .harness import Config, Result
from .problems import ChainProblem


@dataclass
class Share:
    """The first ``n`` trajectories x ``T`` steps of a problem, for a peer too slow or too large
    to run on all of it: its time is scaled linearly in steps to the whole (marked), and ours
    is rerun on the same share for the checks. ``post`` is ours on the whole problem, reused
    when the share is the whole."""

    problem: ChainProblem
    n: int
    T: int
    post: pgm.Posterior | None = field(default=None, repr=False)

    @classmethod
    def of(cls, problem: ChainProblem, n: int | None = None, T: int | None = None,
           post: pgm.Posterior | None = None) -> Share:
        B, T_full = problem.observations.shape
        return cls(problem, B if n is None else min(n, B), T_full if T is None else
                   min(T, T_full), post)

    @property
    def whole(self) -> bool:
        return (self.n, self.T) == self.problem.observations.shape

    @property
    def scale(self) -> float:
        B, T_full = self.problem.observations.shape
        return B * T_full / (self.n * self.T)

    def timing(self, t: Timing) -> Timing:
        if self.whole:
            return t
        return t.scaled(self.scale, f"extrapolated x{self.scale:.4g} from {self.n} "
                                    f"trajectories x {self.T} steps (linear in steps)")

    @property
    def log_obs(self):
        """(n, T, S) float64 evidence of the share (a view)."""
        return self.problem.log_obs[:self.n, :self.T]

    @cached_property
    def ours(self) -> pgm.Posterior:
        if self.whole and self.post is not None:
            return self.post
        return E.ours_posterior(self.problem, "auto", self.n, self.T)

    @property
    def ours_log_lik(self) -> float | None:
        """Ours on the share when it is not the whole (None: compare with the case's)."""
        return None if self.whole else float(self.ours.log_likelihood.sum())


@dataclass
class Peer:
    """An engine to time against ours. ``prepare(share)`` returns the call to time, or
    ``(call, extra)`` where ``extra(output)`` gives more checks after the timing."""

    name: str
    prepare: Callable[[Share], Any]
    log_lik: Callable[[Any], float] | None = None
    marginals: Callable[[Any], Any] | None = None
    counts: Callable[[Any], Any] | None = None
    #: untimed calls first (1 for jit-compiled peers: the compile is not timed)
    warmup: int = 0
    #: the importable module the peer needs; missing -> the row is skipped with a note
    package: str | None = None


def missing(package: str | None) -> str | None:
    """Why ``package`` cannot be used (None when it can)."""
    if package is None or importlib.util.find_spec(package) is not None:
        return None
    extra = "dev" if package == "hmmlearn" else "bench-peers"
    return f"{package} not installed (pip install '.[{extra}]')"


def _finite_share(x: np.ndarray) -> dict[str, float]:
    bad = float(np.mean(~np.isfinite(x)))
    return {"non-finite share": bad} if bad else {}


def agreement(peer: Peer, out: Any, share: Share) -> dict[str, float]:
    """The peer's marginals and counts against ours on the share (where it gives them)."""
    checks: dict[str, float] = {}
    S = share.problem.init.shape[0]
    if peer.marginals is not None:
        theirs = np.asarray(peer.marginals(out), dtype=np.float64).reshape(-1, S)
        checks["max |marginal diff|"] = E.max_abs(
            theirs, share.ours.state_marginals.reshape(-1, S).numpy())
        checks |= _finite_share(theirs)
    if peer.counts is not None:
        theirs = np.asarray(peer.counts(out), dtype=np.float64)
        ours = E.dense_counts(share.ours.transition_counts).numpy()
        checks["max |count diff| / max count"] = \
            E.max_abs(theirs, ours) / max(float(np.abs(ours).max()), 1e-300)
        checks |= {f"{k} (counts)": v for k, v in _finite_share(theirs).items()}
    return checks


def run_peer(r: Result, cases: list[dict], peer: Peer, share: Share,
             cfg: Config) -> Timing | None:
    """Time ``peer`` on ``share`` and add it to each of ``cases``; returns its timing scaled to
    the whole problem (None when skipped). The first warm-up call's seconds (e.g. a jit
    compile) are kept in ``info['first call seconds']``."""
    why = missing(peer.package)
    if why is not None:
        r.skip(peer.name, why)
        return None
    prepared = peer.prepare(share)
    call, extra = prepared if isinstance(prepared, tuple) else (prepared, None)
    with r.phase(peer.name):
        t, out = measure(call, cfg.repeat, warmup=peer.warmup, budget=cfg.budget)
    if t.first is not None and peer.warmup:
        r.info.setdefault("first call seconds (peers' warm-up, e.g. jit compile)", {})[
            peer.name] = round(t.first, 3)
    checks = agreement(peer, out, share)
    if extra is not None:
        checks |= extra(out)
    ll = None if peer.log_lik is None else peer.log_lik(out)
    timing = share.timing(t)
    for case in cases:
        r.peer(case, peer.name, timing, ll, share.ours_log_lik, checks, phase=peer.name)
    return timing


# ------------------------------------------------------------------------------ hmmlearn
def _hmm_call(fn, params: str = ""):
    def prepare(share: Share):
        return partial(fn, E.hmm_model(share.problem, params), share.problem, share.n, share.T)
    return prepare


HMMLEARN = {
    "score": Peer("hmmlearn score", _hmm_call(E.hmm_score), log_lik=float, package="hmmlearn"),
    "score_samples": Peer("hmmlearn score_samples", _hmm_call(E.hmm_posterior),
                          log_lik=lambda o: float(o[0]), marginals=lambda o: o[1],
                          package="hmmlearn"),
    "estep": Peer("hmmlearn E-step (xi)", _hmm_call(E.hmm_estep, "st"), log_lik=lambda o: o[0],
                  counts=lambda o: o[1]["trans"], package="hmmlearn"),
}
"""hmmlearn's CategoricalHMM: score, score_samples (posteriors, no pairwise counts) and its own
fit E-step (``_do_estep`` with ``params="st"``: posteriors and the summed pairwise xi)."""


def hmm_peers(r: Result, cases: list[dict], p: ChainProblem, cfg: Config, *,
              posterior: bool = True, xi: bool = False, loglik_case: dict | None = None,
              n: int | None = None, T: int | None = None, ours_post=None) -> dict[str, Timing]:
    """hmmlearn's score_samples (and its xi E-step) as peers of the posterior ``cases``, and
    score as the peer of ``loglik_case``, on the first ``n`` trajectories x ``T`` steps scaled
    to the whole problem. Returns the timings by key of :data:`HMMLEARN`."""
    share = Share.of(p, n, T, ours_post)
    jobs = [("score", [loglik_case] if loglik_case is not None else None),
            ("score_samples", cases if posterior else None), ("estep", cases if xi else None)]
    out = {}
    for key, targets in jobs:
        if targets is not None:
            timing = run_peer(r, targets, HMMLEARN[key], share, cfg)
            if timing is not None:
                out[key] = timing
    return out


def run_peers(r: Result, cfg: Config, jobs: list[tuple[Peer, list[dict], Share]]) -> None:
    """:func:`run_peer` for each (peer, cases, share) in turn."""
    for peer, cases, share in jobs:
        run_peer(r, cases, peer, share, cfg)
