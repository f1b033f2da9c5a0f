"""The result of :func:`inference.sample_posterior`: posterior draws of a policy table.

Draws are kept per chain, ``policies`` (C, N, *shape) int64 for deterministic tables or
(C, N, *shape, A) float64 for stochastic ones. Summaries:

* :attr:`~PosteriorSamples.action_marginals` (*shape, A): ``P(pi_s = a | y)`` (deterministic)
  or ``E[pi(s, a) | y]`` (stochastic), Rao-Blackwellised where the sampler provides the
  conditional probabilities it drew from (the average of those, not of the draws);
* credible sets per entry and joint, credible intervals per entry and simultaneous;
* R-hat and ESS (:mod:`.diagnostics`, as ArviZ's rank-normalised split R-hat and bulk ESS) of
  the action indicators ``[pi_s = a]`` (or of ``pi(s, a)``) and of the log-likelihood trace;
  :meth:`~PosteriorSamples.to_arviz` for ArviZ itself (the ``[bayes]`` extra).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from pgm.errors import ModelError

from .diagnostics import ess, rhat

__all__ = ["PosteriorSamples"]


@dataclass
class PosteriorSamples:
    """Posterior draws of a policy table (module docstring).

    Attributes:
        policies: (C, N, *shape) int64 or (C, N, *shape, A) float64 draws, chain by chain.
        log_likelihood: (C, N) ``log p(y | pi)`` of each draw (summed over trajectories).
        log_prior: (C, N) the prior's ``log p(pi)`` (``log p(pi, z)`` for clustered
            controllers) of each draw, as the prior scores it.
        method: the sampler (``"collapsed"``, ``"augmented"``, ``"blocked"``, ...).
        conditionals: (C, *shape, A) per chain, the average over kept sweeps of the
            conditional probabilities each draw was made from (Rao-Blackwellisation), or None.
        labels: (C, N, S) cluster labels per draw (clustered controllers), or None.
        seed: the seed of the chains (drawn and recorded when None was given).
        warmup: sweeps discarded per chain before the first kept draw; thin: sweeps per draw.
        acceptance: mean acceptance rate of Metropolis-Hastings steps, or None.
        seconds: wall time.
    """

    policies: Tensor
    log_likelihood: Tensor
    log_prior: Tensor
    method: str
    conditionals: Tensor | None = None
    labels: Tensor | None = None
    seed: int | None = None
    warmup: int = 0
    thin: int = 1
    acceptance: float | None = None
    seconds: float = 0.0

    # ------------------------------------------------------------------ shape
    @property
    def stochastic(self) -> bool:
        """Whether the draws are probability tables."""
        return self.policies.is_floating_point()

    @property
    def n_chains(self) -> int:
        return int(self.policies.shape[0])

    @property
    def n_samples(self) -> int:
        """Draws per chain."""
        return int(self.policies.shape[1])

    @property
    def draws(self) -> Tensor:
        """(C N, *shape[, A]) every draw, chains concatenated."""
        return self.policies.reshape(-1, *self.policies.shape[2:])

    def _indicators(self, n_actions: int | None = None) -> Tensor:
        """(C, N, *shape, A) float64: ``[pi_s = a]`` or ``pi(s, a)``."""
        if self.stochastic:
            return self.policies
        A = n_actions or self.n_actions
        return torch.nn.functional.one_hot(self.policies, A).double()

    @property
    def n_actions(self) -> int:
        if self.stochastic:
            return int(self.policies.shape[-1])
        if self.conditionals is not None:
            return int(self.conditionals.shape[-1])
        return int(self.policies.max()) + 1

    # ------------------------------------------------------------------ summaries
    @property
    def action_marginals(self) -> Tensor:
        """(*shape, A) ``P(pi_s = a | y)`` or ``E[pi(s, a) | y]`` (Rao-Blackwellised if the
        sampler recorded its conditionals)."""
        if self.conditionals is not None:
            return self.conditionals.mean(0)
        return self._indicators().mean((0, 1))

    def rhat(self) -> Tensor:
        """(*shape, A) R-hat of each indicator ``[pi_s = a]`` (or ``pi(s, a)``); NaN where the
        draws are constant."""
        return torch.from_numpy(rhat(self._indicators().numpy()))

    def ess(self) -> Tensor:
        """(*shape, A) bulk ESS of each indicator (or entry); NaN where constant."""
        return torch.from_numpy(ess(self._indicators().numpy()))

    def marginal_stderr(self) -> Tensor:
        """(*shape, A) Monte Carlo standard error of the draws' mean of each indicator (or
        entry): ``sd / sqrt(ESS)``, the ESS capped at the number of draws (an ESS above it,
        which antithetic chains give, is unreliable for rare indicators), 0 where the draws are
        constant; typically an upper bound for the Rao-Blackwellised :attr:`action_marginals`."""
        x = self._indicators()
        n = float(x.shape[0] * x.shape[1])
        sd = x.reshape(-1, *x.shape[2:]).std(0)
        n_eff = torch.nan_to_num(self.ess(), nan=n).clamp(min=1, max=n)
        return sd / n_eff.sqrt()

    def summary(self) -> dict:
        """Worst-case diagnostics: max R-hat and min ESS over the non-constant indicators, and
        R-hat / ESS of the log-likelihood trace."""
        r, e = self.rhat(), self.ess()
        trace = self.log_likelihood.numpy()
        constant = bool(np.all(trace == trace.flat[0]))
        return {"method": self.method, "chains": self.n_chains, "draws": self.n_samples,
                "max_rhat": float(np.nanmax(r.numpy())) if torch.isfinite(r).any() else 1.0,
                "min_ess": float(np.nanmin(e.numpy())) if torch.isfinite(e).any()
                else float(self.n_chains * self.n_samples),
                "rhat_log_likelihood": 1.0 if constant else float(rhat(trace)),
                "ess_log_likelihood": float(self.n_chains * self.n_samples) if constant
                else float(ess(trace)), "seconds": self.seconds}

    def credible_sets(self, level: float = 0.9) -> Tensor:
        """(*shape, A) bool: per entry, the fewest actions whose marginal probability reaches
        ``level`` (deterministic tables)."""
        if self.stochastic:
            raise ModelError("credible_sets are sets of actions of deterministic tables; for "
                             "stochastic ones use credible_intervals(level)")
        p = self.action_marginals
        ranked, order = p.sort(-1, descending=True)
        before = ranked.cumsum(-1) - ranked  # mass of the actions ranked above
        keep = before < level - 1e-12
        return torch.zeros_like(keep).scatter(-1, order, keep)

    def joint_credible_set(self, level: float = 0.9) -> tuple[Tensor, Tensor]:
        """(tables (M, *shape), frequencies (M,)): the most frequent sampled deterministic
        tables, in decreasing frequency, until their total frequency reaches ``level``."""
        if self.stochastic:
            raise ModelError("a joint credible set of tables is for deterministic policies; "
                             "for stochastic ones use credible_intervals(level, joint=True)")
        tables, counts = self.draws.reshape(len(self.draws), -1).unique(dim=0,
                                                                         return_counts=True)
        freq = counts.double() / len(self.draws)
        freq, order = freq.sort(descending=True)
        m = int((freq.cumsum(0) < level - 1e-12).sum()) + 1
        return tables[order[:m]].reshape(m, *self.policies.shape[2:]), freq[:m]

    def credible_intervals(self, level: float = 0.9, joint: bool = False):
        """(low, high) (*shape, A) equal-tailed intervals of each ``pi(s, a)`` (stochastic);
        ``joint=True``: widened equally (in tail probability) until ``level`` of the draws lie
        inside every interval at once (simultaneous intervals)."""
        if not self.stochastic:
            raise ModelError("credible_intervals are for stochastic tables; for deterministic "
                             "ones use credible_sets(level) or joint_credible_set(level)")
        x = self.draws
        if not joint:
            q = torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=torch.float64)
            lo, hi = torch.quantile(x, q, dim=0)
            return lo, hi
        low, high = 0.0, (1 - level) / 2
        for _ in range(40):  # bisection on the per-entry tail probability
            tail = (low + high) / 2
            lo, hi = torch.quantile(x, torch.tensor([tail, 1 - tail], dtype=torch.float64), 0)
            inside = ((x >= lo) & (x <= hi)).reshape(len(x), -1).all(-1).double().mean()
            low, high = (tail, high) if inside >= level else (low, tail)
        q = torch.tensor([low, 1 - low], dtype=torch.float64)
        lo, hi = torch.quantile(x, q, dim=0)
        return lo, hi

    @property
    def co_clustering(self) -> Tensor:
        """(S, S) posterior probability that two states share a cluster (clustered only)."""
        if self.labels is None:
            raise ModelError("co_clustering needs cluster labels: sample with a clustered "
                             "controllers prior")
        z = self.labels.reshape(-1, self.labels.shape[-1])
        return (z[:, :, None] == z[:, None, :]).double().mean(0)

    def point_partition(self) -> Tensor:
        """(S,) Dahl's least-squares partition of the sampled labels (clustered only)."""
        from .clustered import point_partition

        return point_partition(self.labels, self.co_clustering)

    def to_arviz(self):
        """An ArviZ InferenceData: posterior ``policy`` (chain, draw, *entry) and
        ``indicator`` (deterministic) or ``pi`` (stochastic), sample_stats ``lp`` (log
        likelihood + log prior) and ``log_likelihood_total``. Needs ``pip install
        policy-recognition[bayes]``."""
        try:
            import arviz as az
        except ImportError as exc:
            raise ModelError("to_arviz needs ArviZ: pip install 'policy-recognition[bayes]' "
                             "(or pip install arviz)") from exc
        entries = [f"entry_{i}" for i in range(len(self.policies.shape) - 2)]
        if self.stochastic:
            posterior = {"pi": self.policies.numpy()}
            dims = {"pi": [*entries, "action"]}
        else:
            posterior = {"policy": self.policies.numpy(), "indicator": self._indicators().numpy()}
            dims = {"policy": entries, "indicator": [*entries, "action"]}
        if self.labels is not None:
            posterior["cluster"] = self.labels.numpy()
            dims["cluster"] = ["state"]
        stats = {"lp": (self.log_likelihood + self.log_prior).numpy(),
                 "log_likelihood_total": self.log_likelihood.numpy()}
        try:
            return az.from_dict(posterior=posterior, sample_stats=stats, dims=dims)
        except TypeError:  # ArviZ >= 1: one mapping of groups
            return az.from_dict({"posterior": posterior, "sample_stats": stats}, dims=dims)
