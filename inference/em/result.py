"""The result of :func:`inference.em`."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import Tensor

__all__ = ["EMResult"]


@dataclass
class EMResult:
    """The outcome of :func:`inference.em`.

    Attributes:
        policy: the fitted table: (S,) int64 actions (deterministic), (S, A) float64
            probabilities (a stochastic prior such as ``Dirichlet``), or (K, S) / (K, S, A)
            for a model of K policies (``model.policy_shape``).
        log_likelihood: log p(y | policy), summed over trajectories.
        log_posterior: log_likelihood + log p(policy) (for priors with latent variables z,
            + log p(policy, z) at the fitted z). A plug-in objective at the fitted policy,
            not a posterior probability and not the evidence.
        history: the objective (log posterior) after each EM iteration of the best restart.
        converged: whether the best restart stopped by tolerance before ``max_iter``.
        n_iter: EM iterations of the best restart (``len(history)``, polishing included).
        initial: (S,) the initial distribution used (learned if ``learn_initial``), or None
            for a model without one.
        soft_history: the stochastic-policy log-likelihood during the soft start.
        restarts: final log posterior of every restart (-inf where a restart found no policy
            under which the data are possible).
        seed: the seed the restarts were drawn with.
        seconds: wall time of the whole fit.
        prior_state: the prior's latent variables at the optimum (e.g. region labels), or None
            (a list of K of them for a model of K policies).
        departures: (*policy_shape,) expected number of informative steps taken from each
            state at the fit (0: no evidence; small, e.g. < 0.1: faint evidence).
        determined: (*policy_shape,) bool, whether the likelihood prefers some action at the
            state: False where every action is tied (the Q row is flat, e.g. no evidence), so
            maximum likelihood is undetermined there and the action shown is a tie-break.
        search: how the optimum was found: ``"em"`` (soft start, hard EM, polishing,
            restarts) or ``"exhaustive"`` (enumeration of every table beat EM's result).
        model: the fitted model (its learned parameters, e.g. the initial distribution or
            mixture weights, re-estimated); None when not kept.
    """

    policy: Tensor
    log_likelihood: float
    log_posterior: float
    history: list[float]
    converged: bool
    n_iter: int
    initial: Tensor | None
    soft_history: list[float] = field(default_factory=list)
    restarts: list[float] = field(default_factory=list)
    seed: int | None = None
    seconds: float = 0.0
    prior_state: object = None
    departures: Tensor | None = None
    determined: Tensor | None = None
    search: str = "em"
    model: object = field(default=None, repr=False, compare=False)

    @property
    def stochastic(self) -> bool:
        """Whether :attr:`policy` is a probability table (a trailing action axis)."""
        return self.policy.is_floating_point()
