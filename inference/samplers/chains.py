"""One Markov chain of each sampler: a state and a ``step()`` that advances it by one sweep.

Each ``step()`` returns ``(draw, log_likelihood, conditional)``: the table after (or, for the
augmentation samplers, at the start of) the sweep, ``log p(y | draw)``, and the (*shape, A)
probabilities the sweep drew each entry from (for Rao-Blackwellised marginals), or None.

Deterministic tables (any prior):

* :class:`Collapsed`: systematic-scan collapsed Gibbs (:func:`.collapsed.sweep`; states summed
  out);
* :class:`Augmented`: data augmentation, ``s ~ p(s | y, pi)`` (forward-filter backward-sample)
  then a Gibbs sweep of ``pi | s`` (``log p(pi_s = a | s, pi_-s) = Q_s(a) + log p(pi)``,
  ``Q_s(a) = sum_{t: s_t = s} log T[a, s, s_t+1]``).

Stochastic tables under ``Dirichlet(alpha)``:

* :class:`Blocked`: ``(s, a) ~ p(s, a | y, pi)`` by FFBS, then the conjugate
  ``pi[s] ~ Dirichlet(alpha[s] + n[s])`` with ``n`` the sampled action counts;
* :class:`CollapsedDirichlet`: ``pi`` integrated out; each trajectory's (states, actions) is
  redrawn by an independence Metropolis-Hastings step whose proposal is FFBS under the
  predictive table ``(alpha + n_-b) / sum`` of the other trajectories' counts, accepted with
  ``w(x') / w(x)``, ``w = Polya(n_b | alpha + n_-b) / prod pi_hat^n_b`` (exact for the
  collapsed target). A draw of ``pi ~ Dirichlet(alpha + n)`` is recorded per sweep.

The augmentation samplers run on :class:`models.PolicyRecognition` (:mod:`.support`).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import gammaln

from pgm.errors import ModelError

from . import _kernels as K
from .collapsed import _draw, compiled_prior, sweep
from .messages import messages
from .support import support_form, supported

__all__ = ["Augmented", "Blocked", "Collapsed", "CollapsedDirichlet", "log_likelihood"]


def log_likelihood(model, demos, policy) -> float:
    """``log p(y | policy)`` summed (from the message cache where it applies)."""
    if supported(model) and not policy.is_floating_point():
        cache = messages(model, demos)
        cache.sync(policy.numpy())
        return cache.log_likelihood()
    return float(model.log_likelihood(demos, policy).sum())


def _probs(record, size: int, A: int) -> torch.Tensor:
    out = torch.zeros(size, A, dtype=torch.float64)
    for index, log_p in record:
        out[index] = log_p.exp()
    return out


class Collapsed:
    """Collapsed Gibbs over a deterministic table (module docstring)."""

    def __init__(self, model, demos, prior, policy, generator: torch.Generator, rng):
        self.model, self.demos, self.prior, self.gen = model, demos, prior, generator
        self.policy = torch.as_tensor(policy).clone()
        self.order = torch.arange(self.policy.numel())

    def step(self):
        record: list = []
        self.policy = sweep(self.model, self.demos, self.prior, self.policy, self.order,
                            self.gen, record)
        probs = _probs(record, self.policy.numel(), self.model.n_actions)
        return (self.policy.clone(), log_likelihood(self.model, self.demos, self.policy),
                probs.reshape(*self.policy.shape, -1))


def _require(model, method: str) -> None:
    if not supported(model):
        raise ModelError(f"method {method!r} samples the hidden states of a "
                         f"models.PolicyRecognition model; {type(model).__name__} is sampled "
                         f"with method='collapsed' (deterministic tables)")


class _Paths:
    """FFBS of states and actions on the support form (shared by the augmentation chains)."""

    def __init__(self, model, demos, rng):
        self.s = support_form(model, demos)
        self.rng, self.A = rng, model.n_actions
        self.all = np.arange(len(self.s.lengths), dtype=np.int64)

    def draw(self, table: np.ndarray, bs=None, u=None):
        """(log-likelihood of the table, action counts (S, A), q (S, A), paths (B, T)) of the
        trajectories ``bs`` (default all) with uniforms ``u`` (B, T, 2) (default fresh)."""
        s = self.s
        B, T, _ = s.shape
        S = len(s.init)
        rows = np.einsum("sa,ask->sk", table, s.succ)
        u = self.rng.random((B, T, 2)) if u is None else u
        counts, q = np.zeros((S, self.A)), np.zeros((S, self.A))
        paths = np.full((B, T), -1, dtype=np.int64)
        bs = self.all if bs is None else bs
        ll = K.ffbs(bs, rows, table, s.sup, s.ev, s.lengths, s.idx, s.eptr, s.edges, s.succ,
                    s.init, u, paths, counts, q)
        if ll == -np.inf:
            raise ModelError("the data became impossible under a sampled table (a Dirichlet "
                             "draw underflowed to an exact zero); use larger concentrations")
        return ll + s.shift[bs].sum(), counts, q, paths


class Augmented:
    """Data-augmentation Gibbs over a deterministic table (module docstring)."""

    def __init__(self, model, demos, prior, policy, generator: torch.Generator, rng):
        _require(model, "augmented")
        self.model, self.demos, self.prior, self.rng = model, demos, prior, rng
        self.policy = torch.as_tensor(policy).clone()
        self.paths = _Paths(model, demos, rng)
        S, A = model.n_states, model.n_actions
        self.pairs = compiled_prior(prior, S, A)

    def step(self):
        S, A = self.model.n_states, self.model.n_actions
        start = self.policy.clone()
        table = np.eye(A)[start.numpy()]
        ll, _, q, _ = self.paths.draw(table)
        order = np.arange(S, dtype=np.int64)
        u = self.rng.random(S)
        if self.pairs is not None:
            record = np.empty((S, A))
            pol = start.numpy().astype(np.int64).copy()
            K.mrf_sweep(order, u, q, self.pairs[0], *self.pairs[1], pol, record)
            self.policy, probs = torch.from_numpy(pol), torch.from_numpy(np.exp(record))
        else:
            probs = torch.zeros(S, A, dtype=torch.float64)
            policy = start.clone()
            qt = torch.from_numpy(q)
            for s in range(S):
                cand = policy.repeat(A, 1)
                cand[:, s] = torch.arange(A)
                lp = qt[s] + self.prior.log_prob_many(cand, A)
                lp = lp - torch.logsumexp(lp, 0)
                probs[s] = lp.exp()
                policy[s] = _draw(lp, float(u[s]))
            self.policy = policy
        return start, ll, probs


class Blocked:
    """Blocked Gibbs over a Dirichlet table (module docstring)."""

    def __init__(self, model, demos, alpha: torch.Tensor, table, generator, rng):
        _require(model, "blocked")
        self.alpha, self.rng = alpha.numpy(), rng
        self.table = torch.as_tensor(table, dtype=torch.float64).numpy().copy()
        self.paths = _Paths(model, demos, rng)

    def step(self):
        start = self.table
        ll, counts, _, _ = self.paths.draw(start)
        post = self.alpha + counts
        self.table = _dirichlet(self.rng, post)
        return (torch.from_numpy(start.copy()), ll,
                torch.from_numpy(post / post.sum(-1, keepdims=True)))


def _dirichlet(rng, concentration: np.ndarray) -> np.ndarray:
    """One Dirichlet draw per row, exact zeros avoided by renormalising tiny gammas."""
    g = rng.standard_gamma(concentration)
    zero = g.sum(-1, keepdims=True) == 0  # all gammas underflowed (tiny concentrations)
    g = np.where(zero, rng.dirichlet(np.ones(g.shape[-1]), size=g.shape[0]), g)
    return g / g.sum(-1, keepdims=True)


def log_polya(n: np.ndarray, beta: np.ndarray) -> float:
    """``log p(action sequence with counts n | pi ~ Dirichlet(beta))`` (rows independent)."""
    return float((gammaln(beta.sum(-1)) - gammaln(beta.sum(-1) + n.sum(-1))).sum()
                 + (gammaln(beta + n) - gammaln(beta)).sum())


class CollapsedDirichlet:
    """Collapsed (pi integrated out) sampler over a Dirichlet table (module docstring)."""

    def __init__(self, model, demos, alpha: torch.Tensor, table, generator, rng):
        _require(model, "collapsed")
        self.model, self.demos, self.rng = model, demos, rng
        self.alpha = alpha.numpy()
        self.paths = _Paths(model, demos, rng)
        table = torch.as_tensor(table, dtype=torch.float64).numpy()
        B = len(demos)
        self.n = np.zeros((B, *table.shape))
        for b in range(B):  # start: one FFBS draw per trajectory under the initial table
            self.n[b] = self.paths.draw(table, np.array([b], dtype=np.int64))[1]
        self.total = self.n.sum(0)
        self.accepted = self.proposed = 0

    def _move(self, b: int, u: np.ndarray) -> None:
        others = self.total - self.n[b]
        beta = self.alpha + others
        pi_hat = beta / beta.sum(-1, keepdims=True)
        new = self.paths.draw(pi_hat, np.array([b], dtype=np.int64), u)[1]
        log_pi = np.log(np.where(pi_hat > 0, pi_hat, 1.0))
        w_new = log_polya(new, beta) - (new * log_pi).sum()
        w_old = log_polya(self.n[b], beta) - (self.n[b] * log_pi).sum()
        self.proposed += 1
        if np.log(self.rng.random()) < w_new - w_old:
            self.accepted += 1
            self.total = others + new
            self.n[b] = new

    def step(self):
        B = len(self.n)
        u = self.rng.random((B, self.paths.s.shape[1], 2))
        for b in self.rng.permutation(B).tolist():
            self._move(b, u)
        post = self.alpha + self.total
        table = _dirichlet(self.rng, post)
        ll = self.paths.draw(table)[0]  # log p(y | table) by the compiled forward pass
        return torch.from_numpy(table), ll, torch.from_numpy(post / post.sum(-1, keepdims=True))

    @property
    def acceptance(self) -> float:
        return self.accepted / max(1, self.proposed)
