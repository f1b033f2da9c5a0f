"""Expectation-maximisation for deterministic policies (Baum-Welch with a policy M-step).

E-step: expected transition counts ``N[i, j] = sum_t p(s_t = i, s_{t+1} = j | y, pi_old)``
from an exact engine. M-step: ``pi[i] = argmax_a Q[i, a] (+ log prior)`` with
``Q[i, a] = sum_j N[i, j] log T[a, i, j]``.

Hard EM on a deterministic table tends to stay where it starts (the E-step's pairwise
posteriors contain the current ``T_pi``), so each restart begins soft: EM on the relaxed
stochastic table ``w[s, a]`` (actions enumerated; expected state-action counts
``C[s, a] = w[s, a] sum_j T[a, s, j] N[s, j] / T_w[s, j]``) from the uniform table (restart 0)
or a random one, then the argmax (through the prior's M-step), then hard EM to polish. Each
hard iteration cannot lower ``log p(y | pi) + log p(pi)``.

Two E-step engines give the same counts: ``"chain"`` (:func:`pgm.forward_backward`, fast) and
``"enum"`` (gradients of the TraceEnum log-likelihood of ``model.pyro_model`` with respect to
zero tilts on the initial state and on each transition: the expected counts).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor
from tqdm import tqdm

import pgm
from models.demonstrations import Demonstrations
from models.priors import Prior, Uniform
from models.recognition import PolicyRecognition
from pgm.checks import integer
from pgm.errors import ImpossibleData, ModelError

from .scoring import policy_log_likelihoods

__all__ = ["EMResult", "em", "expected_counts"]

ENGINES = ("chain", "enum")
#: Default cost bound (candidates x B x T x S^2) of one round of single-state polishing.
POLISH_BUDGET = 3e8
#: Fraction of states whose action a restart redraws from the best policy so far.
KICK = 0.3


@dataclass
class EMResult:
    """The outcome of :func:`em`.

    Attributes:
        policy: (S,) int64 fitted action per state.
        log_likelihood: log p(y | policy), summed over trajectories.
        log_posterior: log_likelihood + log p(policy) (for priors with latent variables z,
            + log p(policy, z) at the fitted z; up to the prior's normaliser where it has one).
        history: the objective (log posterior) after each hard-EM iteration of the best restart.
        converged: whether the best restart stopped by tolerance before ``max_iter``.
        n_iter: hard-EM iterations of the best restart (``len(history)``, polishing included).
        initial: (S,) the initial distribution used (learned if ``learn_initial``).
        soft_history: the stochastic-policy log-likelihood during the soft start.
        restarts: final log posterior of every restart.
        seed: the seed the restarts were drawn with.
        seconds: wall time of the whole fit.
        prior_state: the prior's latent variables at the optimum (e.g. region labels), or None.
    """

    policy: Tensor
    log_likelihood: float
    log_posterior: float
    history: list[float]
    converged: bool
    n_iter: int
    initial: Tensor
    soft_history: list[float] = field(default_factory=list)
    restarts: list[float] = field(default_factory=list)
    seed: int | None = None
    seconds: float = 0.0
    prior_state: object = None


@dataclass(frozen=True)
class _Statistics:
    log_likelihood: float
    transition_counts: Tensor  # (S, K) on the slots of the environment's successor table
    initial_counts: Tensor  # (S,)


#: Bytes the engine's (b, T, S) arrays may take at once; trajectories are processed in chunks.
MEMORY_BUDGET = 2**30


def _chunks(lengths: Tensor, n_states: int, budget: float) -> list[Tensor]:
    """Trajectory index groups whose forward-backward arrays (~6 b T S float64) fit ``budget``."""
    per = 6 * int(lengths.max()) * n_states * 8
    size = max(1, int(budget // per))
    return list(torch.arange(len(lengths)).split(size))


def _on_successors(env, counts) -> Tensor:
    """Transition counts (dense (S, S) or RowSparse on the successor table) as (S, K) slots."""
    index, probs = env.successor_table()
    if isinstance(counts, pgm.RowSparse):
        return counts.values
    return counts.gather(1, index) * (probs > 0).any(0)  # padding slots count nothing


def expected_counts(model: PolicyRecognition, demos: Demonstrations, policy,
                    engine: str = "chain",
                    log_obs: Tensor | pgm.SparseEvidence | None = None, *,
                    memory_budget: float = MEMORY_BUDGET) -> _Statistics:
    """E-step statistics under ``policy`` (deterministic or stochastic) from either engine.

    Returns the total log-likelihood, the expected transition counts (S, K) on the slots of
    ``model.env.successor_table()`` (``N[s, k]`` counts moves ``s -> index[s, k]``) and the
    initial counts (S,). The chain engine runs in one call on the model's sparse evidence
    when it has one (:meth:`PolicyRecognition.sparse_evidence`), else on trajectory chunks
    whose arrays fit ``memory_budget`` bytes; ``log_obs`` (B, T, S) or a
    :class:`pgm.SparseEvidence` may be passed to skip recomputing the observation
    likelihoods. Data impossible under ``policy`` raise ImpossibleData naming the
    trajectory and the step, from either engine.
    """
    if engine == "chain":
        log_trans = model.chain_log_transitions(policy)
        if log_obs is None:
            log_obs = model.sparse_evidence(demos)
        if isinstance(log_obs, pgm.SparseEvidence):
            stats = pgm.expected_counts(model.initial.log(), log_trans, log_obs, demos.lengths)
            return _Statistics(float(stats.log_likelihood.sum()),
                               _on_successors(model.env, stats.transition_counts),
                               stats.initial_counts)
        log_lik, counts, initial = 0.0, 0.0, 0.0
        for rows in _chunks(demos.lengths, model.n_states, memory_budget):
            part = log_obs[rows] if log_obs is not None else \
                model.observation_log_likelihood(demos[rows.tolist()])
            post = pgm.expected_counts(model.initial.log(), log_trans, part,
                                       demos.lengths[rows])
            log_lik += float(post.log_likelihood.sum())
            counts = counts + _on_successors(model.env, post.transition_counts)
            initial = initial + post.initial_counts
        return _Statistics(log_lik, counts, initial)
    if engine == "enum":
        S = model.n_states
        init_tilt = torch.zeros(S, dtype=torch.float64, requires_grad=True)
        trans_tilt = torch.zeros(S, S, dtype=torch.float64, requires_grad=True)
        ll = pgm.enum.log_likelihood(model.pyro_model, demos, policy, initial_tilt=init_tilt,
                                     transition_tilt=trans_tilt, max_plate_nesting=1)
        if torch.isneginf(ll):
            # the chain engine raises ImpossibleData naming the trajectory and the step
            chain = expected_counts(model, demos, policy, "chain", log_obs,
                                    memory_budget=memory_budget)
            raise ModelError(f"TraceEnum gives log-likelihood -inf under this policy, but the "
                             f"chain engine finds the data possible (log-likelihood "
                             f"{chain.log_likelihood:.6g}): the enumeration underflowed; use "
                             f"engine='chain'")
        n0, n = torch.autograd.grad(ll, (init_tilt, trans_tilt), allow_unused=True,
                                    materialize_grads=True)  # no transition when all T_b = 1
        # the gradients carry round-off (~1e-17) where the count is exactly zero: impossible
        # transitions must stay at zero, or log T = -inf would poison the M-step
        n = n.clamp(min=0) * (model.transition_matrix(policy) > 0)
        n0 = n0.clamp(min=0) * (model.initial > 0)
        return _Statistics(float(ll.detach()), _on_successors(model.env, n), n0)
    raise ModelError(f"unknown engine {engine!r}; choose one of {ENGINES}")


def _q_table(successor_probs: Tensor, counts: Tensor) -> Tensor:
    """Q[s, a] = sum_k N[s, k] log T[a, s, index[s, k]] (S, A), with 0 log 0 = 0.

    ``successor_probs`` (A, S, K) and ``counts`` (S, K) live on the successor table's slots.
    """
    return torch.xlogy(counts.unsqueeze(0), successor_probs).sum(-1).T


def _soft_update(successor_probs: Tensor, w: Tensor, counts: Tensor) -> Tensor:
    """M-step of the relaxed policy: w[s] ∝ C[s] with the expected state-action counts
    C[s, a] = w[s, a] sum_k T[a, s, k] N[s, k] / T_w[s, k]. Unvisited states keep their row.
    """
    t_w = torch.einsum("sa,ask->sk", w, successor_probs)
    ratio = torch.where(t_w > 0, counts / t_w, torch.zeros_like(counts))
    c = w * torch.einsum("ask,sk->sa", successor_probs, ratio)
    total = c.sum(-1, keepdim=True)
    # a state left fewer than ~1e-200 times in expectation is unvisited: its row keeps its value
    # (dividing subnormal counts would not give a distribution)
    return torch.where(total > 1e-200, c / total, w)


def _soft_scores(w: Tensor, visits: Tensor) -> Tensor:
    """Scores (S, A) for the first hard M-step: ``visits[s] * log w[s, a]``.

    The log-likelihood of the soft table's action choices weighted by how often each state was
    left; 0 at unvisited states, where the prior alone decides.
    """
    return visits[:, None] * torch.log(w.clamp(min=1e-300))


def _check_args(model, demos, prior, init, max_iter, tol, n_restarts, soft_iter, engine, seed):
    if not isinstance(model, PolicyRecognition):
        raise ModelError(f"model must be a PolicyRecognition, got {type(model).__name__}")
    model.check(demos)
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior, got {type(prior).__name__}")
    for name, value, low in (("max_iter", max_iter, 1), ("n_restarts", n_restarts, 1),
                             ("soft_iter", soft_iter, 1)):
        integer(value, name, low)
    if seed is not None:
        integer(seed, "seed", 0, 2**63 - 1, hint="Pass None (seed 0) or a non-negative int.")
    if not (isinstance(tol, (int, float)) and tol >= 0):
        raise ModelError(f"tol must be a non-negative number, got {tol!r}")
    if engine not in ENGINES:
        raise ModelError(f"unknown engine {engine!r}; choose one of {ENGINES}")
    if init is not None:
        try:
            model.action_probabilities(init)  # validates shape and values
        except ModelError as exc:
            raise ModelError(f"init must be None, an (S,) policy or an (S, A) stochastic "
                             f"table: {exc}") from exc


def _normalise(counts: Tensor) -> Tensor:
    return counts / counts.sum()


def _kick(policy: Tensor, n_actions: int, fraction: float, generator: torch.Generator) -> Tensor:
    """``policy`` with each state's action redrawn uniformly with probability ``fraction``."""
    redraw = torch.rand(len(policy), generator=generator) < fraction
    other = torch.randint(0, n_actions, (len(policy),), generator=generator)
    return torch.where(redraw, other, policy)


def _random_table(S: int, A: int, generator: torch.Generator) -> Tensor:
    """A uniformly random (S, A) stochastic table (rows ~ Dirichlet(1))."""
    e = -torch.log(torch.rand(S, A, dtype=torch.float64, generator=generator).clamp(min=1e-300))
    return e / e.sum(-1, keepdim=True)


class _Fit:
    """One EM run's shared state: the data, the E-step engine and the progress bar."""

    def __init__(self, model, demos, prior, engine, learn_initial, tol, bar):
        self.demos, self.prior, self.engine = demos, prior, engine
        self.learn_initial, self.tol, self.bar = learn_initial, tol, bar
        self.trans = model.env.successor_table()[1]  # (A, S, K)
        size = len(demos) * int(demos.lengths.max()) * model.n_states * 8
        #: the E-steps' evidence: sparse if the model has it, else dense (B, T, S) if small
        self.log_obs = model.sparse_evidence(demos) if engine == "chain" else None
        if self.log_obs is None and engine == "chain" and size <= MEMORY_BUDGET / 4:
            self.log_obs = model.observation_log_likelihood(demos)

    def e_step(self, model, policy) -> tuple[_Statistics, PolicyRecognition]:
        """Statistics under ``policy``, and the model with its initial re-estimated if asked."""
        stats = expected_counts(model, self.demos, policy, self.engine, self.log_obs)
        self.bar.update()
        if self.learn_initial:
            model = model.with_initial(_normalise(stats.initial_counts))
        return stats, model

    def soft(self, model, w: Tensor, n_iter: int):
        """EM on the relaxed table ``w``.

        Returns the model (initial re-estimated if asked), the final table, the last expected
        transition counts (S, S), and the log-likelihood history.
        """
        history = []
        for _ in range(n_iter):
            stats, model = self.e_step(model, w)
            history.append(stats.log_likelihood)
            w = _soft_update(self.trans, w, stats.transition_counts)
            if len(history) > 1 and history[-1] - history[-2] < self.tol:
                break
        return model, w, stats.transition_counts, history

    def hard(self, model, policy: Tensor, state, max_iter: int) -> EMResult:
        """Hard (MAP-)EM from ``policy`` (and the prior's latent ``state``) until the objective
        ``log p(y | pi) + log p(pi, z)`` gains less than ``tol``."""
        A = self.trans.shape[0]
        history: list[float] = []
        best = None
        converged = False
        for _ in range(max_iter):
            stats, next_model = self.e_step(model, policy)
            objective = stats.log_likelihood + self.prior.log_joint(policy, state, A)
            history.append(objective)
            if best is None or objective > best[2]:
                best = (policy, stats.log_likelihood, objective, model, state)
            if len(history) > 1 and objective - history[-2] < self.tol:
                converged = True
                break
            q = _q_table(self.trans, stats.transition_counts)
            new, new_state = self.prior.m_step_joint(q, policy, state)
            if torch.equal(new, policy) and next_model is model and new_state is None:
                converged = True
                break
            policy, model, state = new, next_model, new_state
        policy, log_lik, objective, model, state = best
        return EMResult(policy=policy, log_likelihood=log_lik, log_posterior=objective,
                        history=history, converged=converged, n_iter=len(history),
                        initial=model.initial, prior_state=state)


    def polish(self, model, result: EMResult, max_iter: int, budget: float) -> EMResult:
        """Single-state moves scored by the exact objective, then hard EM again, until none helps.

        Hard EM cannot leave a policy whose own posterior supports it; trying every other action
        at every state the data leave (one batched engine call, or one compiled pass per move on
        sparse evidence) can. Skipped when the estimated cost C * B * T * W of one round exceeds
        ``budget``: C moves, W = S^2 per step on dense evidence, K S on sparse evidence (K
        states per observation).
        """
        S = len(result.policy)
        width = self.log_obs.index.shape[1] * S if isinstance(self.log_obs, pgm.SparseEvidence) \
            else S * S
        A = self.trans.shape[0]
        while True:
            policy, state = result.policy, result.prior_state
            model = model.with_initial(result.initial)
            counts = expected_counts(model, self.demos, policy, self.engine, self.log_obs)
            left = (counts.transition_counts.sum(-1) > 1e-12).nonzero().squeeze(-1)
            moves = [(int(s), a) for s in left for a in range(A) if a != int(policy[s])]
            B, T = len(self.demos), int(self.demos.lengths.max())
            left_iter = max_iter - len(result.history)
            if not moves or left_iter < 1 or len(moves) * B * T * width > budget:
                return result
            candidates = policy.repeat(len(moves), 1)
            for i, (s, a) in enumerate(moves):
                candidates[i, s] = a
            objective = policy_log_likelihoods(model, self.demos, candidates,
                                               log_obs=self._log_obs(model))
            objective += torch.tensor([self.prior.log_joint(c, state, A) for c in candidates])
            best = int(objective.argmax())
            if not objective[best] > result.log_posterior + self.tol:
                return result
            better = self.hard(model, candidates[best], state, left_iter)
            better.history = result.history + better.history
            better.n_iter = len(better.history)
            if better.log_posterior <= result.log_posterior:
                return result
            result = better

    def _log_obs(self, model) -> Tensor | pgm.SparseEvidence:
        """The observation log-likelihoods for scoring candidate policies."""
        return self.log_obs if self.log_obs is not None else \
            model.observation_log_likelihood(self.demos)


def em(model: PolicyRecognition, demos: Demonstrations, prior: Prior | None = None, init=None,
       max_iter: int = 100, tol: float = 1e-8, seed: int | None = None, progress: bool = False,
       *, n_restarts: int = 1, soft_iter: int = 50, learn_initial: bool = False,
       engine: str = "chain", polish: bool | None = None,
       on_restart: Callable[[EMResult, int], None] | None = None) -> EMResult:
    """Fit a deterministic policy by (MAP-)EM.

    Args:
        model: the policy-recognition model (environment, observation model, initial).
        demos: the observed trajectories.
        prior: a :class:`models.priors.Prior`; default :class:`~models.priors.Uniform` (ML).
        init: None (soft start from the uniform stochastic policy), an (S, A) stochastic
            table (soft start from it) or an (S,) policy (hard EM from it, no soft phase).
        max_iter: hard-EM iterations per restart (polishing rounds included).
        tol: stop when the objective improves by less than ``tol`` (or the policy is unchanged).
        seed: None (as 0) or an int in 0..2**63 - 1; seeds the random kicks of restarts
            1..n_restarts-1.
        progress: show a progress bar over E-steps.
        n_restarts: restart 0 starts from ``init`` (or the uniform soft table); each further
            restart redraws the actions of a random ``KICK`` fraction of the best policy so far
            and runs hard EM (and polishing) from there: an iterated local search.
        soft_iter: EM iterations on the relaxed stochastic policy before the first hard M-step
            (which applies the prior to the soft E-step's counts).
        learn_initial: also re-estimate the initial distribution from the initial counts.
        engine: ``"chain"`` (fast engine) or ``"enum"`` (TraceEnum on ``model.pyro_model``).
        polish: after hard EM, try every single-state action change at the states the data
            leave, scored by the exact log posterior, and rerun hard EM from the best one while
            it helps (a coordinate ascent that hard EM alone cannot make). None (default) polishes
            when one round costs at most ~3e8 chain-step flops (small problems); True always;
            False never.
        on_restart: called as ``on_restart(best, done)`` after each of the ``done`` restarts
            once some restart has a result: ``best`` is the best result so far, complete
            (``best.restarts`` lists the finished restarts), e.g. to save a checkpoint. An
            exception it raises (a KeyboardInterrupt) ends the fit.

    Returns:
        :class:`EMResult` of the restart with the highest log posterior.
    """
    _check_args(model, demos, prior, init, max_iter, tol, n_restarts, soft_iter, engine, seed)
    start_time = time.perf_counter()
    prior = prior or Uniform()
    S, A = model.n_states, model.n_actions
    generator = torch.Generator().manual_seed(int(seed) if seed is not None else 0)
    hard_start = init is not None and torch.as_tensor(init).dim() == 1
    per_restart = max_iter + (0 if hard_start else soft_iter)
    best: EMResult | None = None
    finals = []
    with tqdm(total=n_restarts * per_restart, disable=not progress, desc="EM", unit="E-step",
              leave=False) as bar:
        fit = _Fit(model, demos, prior, engine, learn_initial, tol, bar)
        for restart in range(n_restarts):
            start_model, soft_history = model, []
            if hard_start and restart == 0:
                policy = torch.as_tensor(init).long()
                starts = [(policy, prior.start(policy, A))]
            elif restart > 0 and best is not None:
                # iterated local search: kick the best policy so far, then hard EM and polish
                policy = _kick(best.policy, A, KICK, generator)
                starts = [(policy, prior.start(policy, A))]
            else:
                if restart > 0:
                    w = _random_table(S, A, generator)
                elif init is None:
                    w = torch.full((S, A), 1.0 / A, dtype=torch.float64)
                else:
                    w = model.action_probabilities(init)
                start_model, w, counts, soft_history = fit.soft(model, w, soft_iter)
                # first the soft table's choices; should they make the data impossible, the
                # hard M-step on the soft posterior's counts (tried lazily)
                starts = (prior.m_step_joint(scores) for scores in (
                    _soft_scores(w, counts.sum(-1)), _q_table(fit.trans, counts)))
            result = None
            for policy, state in starts:
                try:
                    result = fit.hard(start_model, policy, state, max_iter)
                    break
                except ImpossibleData:
                    continue
            if result is None:
                finals.append(-math.inf)
            else:
                if polish is not False:
                    result = fit.polish(start_model, result, max_iter,
                                        math.inf if polish else POLISH_BUDGET)
                result.soft_history = soft_history
                finals.append(result.log_posterior)
                if best is None or result.log_posterior > best.log_posterior:
                    best = result
            if on_restart is not None and best is not None:
                on_restart(_so_far(best, finals, seed, start_time), restart + 1)
    if best is None:
        raise ImpossibleData(
            f"every restart ({n_restarts}) began at a policy under which the data are "
            f"impossible; pass more n_restarts, or an init policy that explains the data")
    return _so_far(best, finals, seed, start_time)


def _so_far(best: EMResult, finals: list[float], seed: int | None, start: float) -> EMResult:
    """A copy of the best result with the restarts' objectives, the seed and the time so far."""
    return dataclasses.replace(best, restarts=list(finals), seed=seed,
                               seconds=time.perf_counter() - start)
