"""``inference.vb``: variational Bayes EM for stochastic policies under a Dirichlet prior.

Mean field ``q(pi, x) = q(pi) q(x)`` with ``q(pi) = prod_s Dirichlet(phi[s])`` and ``x`` the
hidden states and actions (Beal 2003, ch. 3, for the HMM). Coordinate ascent on

    ELBO(phi) = log Z(pi~) - sum_s KL(Dirichlet(phi[s]) || Dirichlet(alpha[s])) <= log p(y),

* E-step: ``q(x) ∝ p(y, x | pi~)`` with the sub-normalised table
  ``pi~[s, a] = exp(E_q log pi[s, a]) = exp(psi(phi[s, a]) - psi(sum_a phi[s, a]))``: the
  model's own chain engine on ``pi~`` gives ``log Z(pi~) = log sum_x p(y, x | pi~)`` and the
  expected action counts ``C[s, a]`` (:meth:`models.ChainModel.project`);
* M-step: ``phi = alpha + C``.

The ELBO never decreases and is a lower bound on the evidence ``log p(y | Dirichlet(alpha))``
(:func:`inference.log_evidence` computes that exactly or by Chib/AIS); the result reports it as
such, never as the evidence. ``.policy`` is the posterior mean of ``q``, ``phi / sum(phi)``.
Models: any :class:`models.ChainModel` of one policy table (PolicyRecognition).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torch import Tensor

import pgm
from models.chains import ChainModel
from models.demonstrations import Demonstrations
from models.priors import Dirichlet
from pgm.checks import integer
from pgm.errors import ImpossibleData, ModelError

from .results.codec import Reader, array, log_prob, log_probs
from .results.kinds import register_result

__all__ = ["VBResult", "vb"]


@dataclass
class VBResult:
    """The outcome of :func:`vb`.

    Attributes:
        concentration: (S, A) ``phi``, the Dirichlet parameters of ``q(pi)``.
        elbo: the evidence lower bound at ``phi`` (<= log p(y | prior)).
        history: the ELBO after each iteration (non-decreasing).
        converged: whether it stopped by ``tol``; n_iter: iterations; seconds: wall time.
    """

    concentration: Tensor
    elbo: float
    history: list[float] = field(default_factory=list)
    converged: bool = False
    n_iter: int = 0
    seconds: float = 0.0

    @property
    def policy(self) -> Tensor:
        """(S, A) posterior mean of ``q(pi)``: ``phi / sum_a phi``."""
        return self.concentration / self.concentration.sum(-1, keepdim=True)

    @property
    def log_evidence_lower_bound(self) -> float:
        """:attr:`elbo` under its meaning."""
        return self.elbo


def dirichlet_kl(phi: Tensor, alpha: Tensor) -> Tensor:
    """(S,) ``KL(Dirichlet(phi[s]) || Dirichlet(alpha[s]))``."""
    p0 = phi.sum(-1)
    return (torch.lgamma(p0) - torch.lgamma(phi).sum(-1) - torch.lgamma(alpha.sum(-1))
            + torch.lgamma(alpha).sum(-1)
            + ((phi - alpha) * (torch.digamma(phi) - torch.digamma(p0)[..., None])).sum(-1))


def _e_step(model: ChainModel, demos: Demonstrations, phi: Tensor):
    """(log Z(pi~), expected action counts (S, A)) under ``pi~ = exp(E log pi)``."""
    tilde = torch.exp(torch.digamma(phi) - torch.digamma(phi.sum(-1, keepdim=True)))
    ev = model.evidence(demos)
    ev = model.chain_evidence(demos) if ev is None else ev
    counts = pgm.expected_counts(model.chain_initial(tilde), model.chain_transitions(tilde), ev,
                                 demos.lengths)
    if not torch.isfinite(counts.log_likelihood).all():
        b = int((~torch.isfinite(counts.log_likelihood)).nonzero()[0])
        raise ImpossibleData(f"trajectory {b} is impossible under every policy the prior allows")
    stats = model.project(counts, tilde)
    return float(counts.log_likelihood.sum()), stats.action_counts


def vb(model: ChainModel, demos: Demonstrations, prior: Dirichlet, max_iter: int = 500,
       tol: float = 1e-9, init=None) -> VBResult:
    """Variational Bayes EM under ``prior`` (module docstring).

    Args:
        model: a :class:`models.ChainModel` of one (S, A) table, e.g. PolicyRecognition.
        demos: the observations.
        prior: ``Dirichlet(alpha)``.
        max_iter: iterations at most; tol: stop when the ELBO gains less.
        init: (S, A) positive starting concentrations (default ``alpha`` plus the expected
            counts of the uniform table).
    """
    if not isinstance(model, ChainModel) or len(model.policy_shape) != 1:
        raise ModelError(f"inference.vb needs a models.ChainModel of one policy table (e.g. "
                         f"PolicyRecognition), got {type(model).__name__}")
    if not isinstance(prior, Dirichlet):
        raise ModelError(f"inference.vb needs a models.priors.Dirichlet prior, got {prior!r}")
    integer(max_iter, "max_iter", 1)
    model.check(demos)
    t0 = time.perf_counter()
    alpha = prior.concentration(model.n_states, model.n_actions)
    if init is None:
        phi = alpha + model.statistics(demos, torch.full_like(alpha, 1 / alpha.shape[-1])
                                       ).action_counts
    else:
        phi = torch.as_tensor(init, dtype=torch.float64)
        if phi.shape != alpha.shape or not bool((phi > 0).all()):
            raise ModelError(f"init must be an {tuple(alpha.shape)} table of positive "
                             f"concentrations")
    history: list[float] = []
    converged = False
    for _ in range(max_iter):
        log_z, counts = _e_step(model, demos, phi)
        history.append(log_z - float(dirichlet_kl(phi, alpha).sum()))
        if len(history) > 1 and history[-1] - history[-2] < tol:
            converged = True
            break
        phi = alpha + counts
    return VBResult(phi, history[-1], history, converged, len(history),
                    time.perf_counter() - t0)


def _encode(result: VBResult, prior) -> dict:
    return {"concentration": array(result.concentration),
            "elbo": log_prob(result.elbo, "result.elbo"),
            "history": log_probs(result.history, "result.history"),
            "converged": bool(result.converged), "n_iter": int(result.n_iter),
            "seconds": float(result.seconds)}


def _decode(r: Reader, prior, model) -> VBResult:
    phi = r.array("concentration")
    shape = (model.n_states, model.n_actions)
    if phi is None or tuple(phi.shape) != shape or not bool((phi > 0).all()):
        raise r.fail("concentration", f"must be a positive {shape} table")
    return VBResult(phi, r.log_prob("elbo"), r.log_probs("history"), r.boolean("converged"),
                    r.integer("n_iter", 0), r.number("seconds", 0.0, 0.0))


register_result("vb", VBResult, _encode, _decode)
