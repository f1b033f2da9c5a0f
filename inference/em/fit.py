"""``inference.em``: (MAP-)EM for any model of the protocol, deterministic or stochastic policies.

E-step: the model's :meth:`~models.PolicyModel.statistics` (the fast engine, or TraceEnum).
M-step: the prior's (:mod:`models.priors`) on the statistics' table ``Q`` (deterministic:
``argmax_pi sum_s Q[s, pi_s] + log p(pi)``) or on the expected action counts (a stochastic
prior such as ``Dirichlet``: ``pi[s] ∝ C[s] + alpha[s] - 1``), and the model's own
:meth:`~models.PolicyModel.refit`. Each iteration cannot lower ``log p(y | pi) + log p(pi)``.

Deterministic tables are found by a search (hard EM alone stays where it starts): each restart
begins soft (EM on the relaxed stochastic table, from the uniform table at restart 0), takes
the prior's M-step of the soft table's choices (repaired if the data are impossible under it),
runs hard EM and polishes (:mod:`inference.em.local`); later restarts kick the best table so
far (an iterated local search). On tiny problems (``search="auto"``, at most
:data:`~inference.em.search.EXHAUSTIVE_MAX` tables within the cost budget) every table is
enumerated as well, so the result is the exact optimum.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import torch
from tqdm import tqdm

from models.demonstrations import Demonstrations
from models.priors import Prior, Uniform, for_table
from models.protocol import PolicyModel
from pgm.checks import integer
from pgm.errors import ImpossibleData, ModelError

from . import search
from .local import polish
from .result import EMResult
from .steps import Fit, checked_m_step, result_at, soft_scores, uniform_table

__all__ = ["em"]

ENGINES = ("chain", "enum")
SEARCHES = ("auto", "local")
#: Default cost bound (flops: candidates x B x T x W) of one round of polishing or repair.
POLISH_BUDGET = 3e8
#: Default cost bound of exhaustive enumeration (``search="auto"``).
EXHAUSTIVE_BUDGET = 3e9
#: Fraction of entries whose action a restart redraws from the best table so far.
KICK = 0.3
#: Kicks tried per restart before it gives up (each repaired if the data are impossible).
KICK_TRIES = 5


def _check_args(model, demos, prior, init, numbers, tol, engine, seed, search_, learn_initial,
                on_restart):
    if not isinstance(model, PolicyModel):
        raise ModelError(f"model must implement models.PolicyModel (PolicyRecognition, "
                         f"MixturePolicy, ...), got {type(model).__name__}")
    if not isinstance(demos, Demonstrations):
        raise ModelError(f"demos must be models.Demonstrations, got {type(demos).__name__}")
    model.check(demos)
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior, got {type(prior).__name__}")
    for name, value in numbers.items():
        integer(value, name, 1)
    if seed is not None:
        integer(seed, "seed", 0, 2**63 - 1, hint="Pass None (seed 0) or a non-negative int.")
    if isinstance(tol, bool) or not (isinstance(tol, (int, float)) and tol >= 0):
        raise ModelError(f"tol must be a non-negative number, got {tol!r}")
    for name, value, allowed in (("engine", engine, ENGINES), ("search", search_, SEARCHES)):
        if value not in allowed:
            raise ModelError(f"unknown {name} {value!r}; choose one of {allowed}")
    if not isinstance(learn_initial, bool):
        raise ModelError(f"learn_initial must be True or False, got {learn_initial!r}")
    if on_restart is not None and not callable(on_restart):
        raise ModelError(f"on_restart must be a callable (best, done) -> None, got "
                         f"{on_restart!r:.60}")
    if init is not None:
        try:
            model.action_table(init)  # validates shape and values
        except ModelError as exc:
            axes = "S" if len(model.policy_shape) == 1 else "K, S"
            one = "(S,)" if axes == "S" else "(K, S)"
            raise ModelError(f"init must be None, an {one} policy or an ({axes}, A) stochastic "
                             f"table: {exc}") from exc


class _Search:
    """The restarts of a deterministic fit (module docstring)."""

    def __init__(self, fit: Fit, model: PolicyModel, max_iter: int, soft_iter: int,
                 polish_: bool | None, generator: torch.Generator):
        self.fit, self.model, self.generator = fit, model, generator
        self.max_iter, self.soft_iter = max_iter, soft_iter
        self.budget = math.inf if polish_ else POLISH_BUDGET
        self.polish = polish_ is not False

    def _repaired(self, policy, positions):
        """(policy, prior state): the repair of a start under which the data are impossible,
        or None when no repair is found."""
        policy = search.repair(self.model, self.fit.demos, policy, positions, self.budget)
        return None if policy is None else (policy, self.fit.prior.start(policy,
                                                                          self.model.n_actions))

    def soft_starts(self, w):
        """The soft phase from table ``w``, then the hard starts it suggests: the prior's
        M-step of the soft table's choices, then of the soft posterior's ``Q`` (generator of
        (policy, prior state, flat positions the data leave))."""
        model, w, stats, history, _ = self.fit.soft(self.model, w, self.soft_iter)
        self.start_model, self.soft_history = model, history
        positions = (stats.departures.reshape(-1) > search.LEFT).nonzero().squeeze(-1)
        for scores in (soft_scores(w, stats), stats.q):
            yield (*checked_m_step(self.fit.prior, scores, None, None, model.n_actions),
                   positions)

    def kicked(self, best: EMResult):
        """Kicks of the best table so far (generator, as :meth:`soft_starts`)."""
        self.start_model, self.soft_history = self.model, []
        positions = (best.departures.reshape(-1) > search.LEFT).nonzero().squeeze(-1)
        for _ in range(KICK_TRIES):
            policy = search.kick(best.policy, self.model.n_actions, KICK, self.generator)
            yield policy, self.fit.prior.start(policy, self.model.n_actions), positions

    def _hard(self, policy, state, positions) -> EMResult | None:
        """Hard EM from a start, repaired first if the data are impossible under it."""
        try:
            return self.fit.hard(self.start_model, policy, state, self.max_iter)
        except ImpossibleData:
            start = self._repaired(policy, positions)
            if start is None:
                return None
            try:
                return self.fit.hard(self.start_model, *start, self.max_iter)
            except ImpossibleData:  # only if refitting the model's own parameters broke it
                return None

    def run(self, starts) -> EMResult | None:
        """Hard EM (and polishing) from the first start that gives (or repairs to) a table
        under which the data are possible."""
        for policy, state, positions in starts:
            result = self._hard(policy, state, positions)
            if result is None:
                continue
            if self.polish:
                result = polish(self.fit, result, self.max_iter, self.budget)
            result.soft_history = self.soft_history
            return result
        return None


def _restarts(fit, model, init, n_restarts, max_iter, soft_iter, polish_, seed, on_restart,
              bar, t0):
    """The best result of ``n_restarts`` restarts of a deterministic fit, and every final
    objective (-inf for a restart without a possible start)."""
    S = model.policy_shape
    generator = torch.Generator().manual_seed(int(seed) if seed is not None else 0)
    runner = _Search(fit, model, max_iter, soft_iter, polish_, generator)
    best, finals = None, []
    hard_start = init is not None and not model.is_stochastic(init)
    for restart in range(n_restarts):
        if hard_start and restart == 0:
            policy = torch.as_tensor(init).long().reshape(S)
            runner.start_model, runner.soft_history = model, []
            positions = torch.arange(policy.numel())
            starts = [(policy, fit.prior.start(policy, model.n_actions), positions)]
        elif best is not None and restart > 0 and not _fresh(model, restart):
            starts = runner.kicked(best)
        else:
            w = uniform_table(model) if restart == 0 and init is None else (
                model.action_table(init) if restart == 0 else _restart_table(model, restart,
                                                                             generator))
            starts = runner.soft_starts(w)
        result = runner.run(starts)
        finals.append(-math.inf if result is None else result.log_posterior)
        if result is not None and (best is None or result.log_posterior > best.log_posterior):
            best = result
        bar.update()
        if best is not None:
            bar.set_postfix_str(f"{fit.n_estep} E-steps, best {best.log_posterior:.6g}")
            if on_restart is not None:
                on_restart(_so_far(best, finals, seed, t0), restart + 1)
    return best, finals


def _fresh(model: PolicyModel, restart: int) -> bool:
    """Whether restart ``restart`` starts soft again instead of kicking the best table: the odd
    restarts of a model with a ``soft_start(seed)`` (several policies, whose local optima differ
    by label switches that no small kick undoes)."""
    return restart % 2 == 1 and callable(getattr(model, "soft_start", None))


def _restart_table(model: PolicyModel, restart: int, generator: torch.Generator):
    """The soft table a later restart starts from: the model's ``soft_start(seed=restart)``,
    else a random one."""
    if callable(getattr(model, "soft_start", None)):
        return model.soft_start(seed=restart)
    return _random_table(model, generator)


def _random_table(model: PolicyModel, generator: torch.Generator):
    """A uniformly random (*policy_shape, A) stochastic table (rows ~ Dirichlet(1))."""
    u = torch.rand((*model.policy_shape, model.n_actions), dtype=torch.float64,
                   generator=generator)
    e = -torch.log(u.clamp(min=1e-300))
    return e / e.sum(-1, keepdim=True)


def _exhaustive(fit: Fit, model: PolicyModel, best: EMResult | None,
                max_iter: int) -> EMResult | None:
    """``best``, or the result at the enumerated optimum when that is strictly better."""
    table, value = search.exhaustive(model, fit.demos, fit.prior)
    if value == -math.inf or (best is not None and value <= best.log_posterior + fit.tol):
        return best
    result = fit.hard(model, table, fit.prior.start(table, model.n_actions), max_iter)
    if best is not None and result.log_posterior <= best.log_posterior:
        return best
    result.search = "exhaustive"
    return result


def _so_far(best: EMResult, finals: list[float], seed: int | None, start: float) -> EMResult:
    """A copy of the best result with the restarts' objectives, the seed and the time so far."""
    return dataclasses.replace(best, restarts=list(finals), seed=seed,
                               seconds=time.perf_counter() - start)


def _fit_stochastic(fit: Fit, model, init, max_iter: int, seed, t0) -> EMResult:
    """MAP-EM on a stochastic table under a stochastic prior (from ``init`` or uniform)."""
    w = uniform_table(model) if init is None else model.action_table(init)
    fitted, w, stats, history, converged = fit.soft(model, w, max_iter, map_prior=fit.prior)
    stats, _ = fit.e_step(fitted, w)
    objective = stats.log_likelihood + fit.prior.log_prob(w, model.n_actions)
    result = result_at(w, objective, stats, fitted, None, history, converged)
    return _so_far(result, [objective], seed, t0)


def em(model: PolicyModel, demos: Demonstrations, prior: Prior | None = None, init=None,
       max_iter: int = 100, tol: float = 1e-8, seed: int | None = None, progress: bool = False,
       *, n_restarts: int = 1, soft_iter: int = 50, learn_initial: bool = False,
       engine: str = "chain", polish: bool | None = None, search: str = "auto",
       on_restart: Callable[[EMResult, int], None] | None = None) -> EMResult:
    """Fit a policy table by (MAP-)EM (module docstring).

    Args:
        model: any :class:`models.PolicyModel` (``PolicyRecognition``, a variant).
        demos: the observed trajectories.
        prior: a :class:`models.priors.Prior`; default ``Uniform`` (maximum likelihood). A
            stochastic prior (``Dirichlet(alpha)``) fits an (S, A) probability table (its MAP);
            every other prior a deterministic (S,) table. A model of K policies applies the
            prior to each of them.
        init: None (soft start from the uniform table), a stochastic table (soft start from
            it) or a deterministic table (hard EM from it, no soft phase at restart 0).
        max_iter: EM iterations per restart (polishing rounds included).
        tol: stop when the objective improves by less than ``tol``.
        seed: None (as 0) or an int in 0..2**63 - 1; seeds the kicks of restarts 1.. .
        progress: a progress bar over restarts (with the E-steps run and the best objective).
        n_restarts: restart 0 starts from ``init`` (or the uniform soft table); each further
            restart redraws the actions of a random ``KICK`` fraction of the best table so far
            (repaired if the data become impossible) and runs hard EM and polishing from it.
            A model with ``soft_start(seed)`` (several policies) starts restart 0 soft from
            ``soft_start(0)`` and each odd restart r afresh from ``soft_start(r)``.
        soft_iter: EM iterations on the relaxed stochastic table before the first hard M-step.
        learn_initial: also re-estimate the model's initial distribution (``model.refit``).
        engine: ``"chain"`` (fast engine) or ``"enum"`` (TraceEnum on ``model.pyro_model``).
        polish: after hard EM try every single-state (then pair) change at the states the data
            leave, scored exactly, and rerun hard EM from the best one while it helps. None:
            when one round costs at most ~3e8 flops; True: always; False: never.
        search: ``"auto"``: also enumerate every table when there are at most 2**16 within a
            cost budget, so that tiny problems get the exact optimum; ``"local"``: never.
        on_restart: called as ``on_restart(best, done)`` after each restart once some restart
            has a result (``best`` complete, e.g. to save a checkpoint). An exception it raises
            (a KeyboardInterrupt) ends the fit.

    Returns:
        :class:`EMResult` of the best restart (``.policy`` of shape ``model.policy_shape``, or
        with a trailing action axis under a stochastic prior).
    """
    numbers = {"max_iter": max_iter, "n_restarts": n_restarts, "soft_iter": soft_iter}
    _check_args(model, demos, prior, init, numbers, tol, engine, seed, search, learn_initial,
                on_restart)
    t0 = time.perf_counter()
    table_prior = for_table(prior or Uniform(), model.policy_shape)
    stochastic = getattr(table_prior, "stochastic", False)
    with tqdm(total=1 if stochastic else n_restarts, disable=not progress, desc="EM",
              unit="restart", leave=False) as bar:
        fit = Fit(demos, table_prior, engine, learn_initial, tol, bar)
        if stochastic:
            return _fit_stochastic(fit, model, init, max_iter, seed, t0)
        best, finals = _restarts(fit, model, init, n_restarts, max_iter, soft_iter, polish,
                                 seed, on_restart, bar, t0)
        if search == "auto" and search_affordable(model, demos, table_prior):
            best = _exhaustive(fit, model, best, max_iter)
    return _so_far(_found(best, n_restarts), finals, seed, t0)


def _found(best: EMResult | None, n_restarts: int) -> EMResult:
    """``best``, or ``ImpossibleData`` when no restart found a policy that explains the data."""
    if best is None:
        raise ImpossibleData(
            f"every restart ({n_restarts}) began at a policy under which the data are "
            f"impossible and no repair was found; no deterministic policy may explain them "
            f"(inference.brute_force enumerates them on tiny problems)")
    return best


def search_affordable(model: PolicyModel, demos: Demonstrations, prior: Prior) -> bool:
    """Whether :func:`search.exhaustive` runs under ``search="auto"``: at most
    :data:`~search.EXHAUSTIVE_MAX` tables, within :data:`EXHAUSTIVE_BUDGET` flops, and a prior
    that scores many tables at array speed."""
    N = search.n_tables(model)
    return (N <= search.EXHAUSTIVE_MAX and prior.vectorised(model.n_states)
            and N * search.step_cost(model, demos, overhead=False) <= EXHAUSTIVE_BUDGET)
