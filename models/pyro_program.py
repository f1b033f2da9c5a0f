"""Any enumerated Pyro program as a policy model, fitted by the same :func:`inference.em`.

A user writes ``program(demos, policy)``: discrete latent sites enumerated
(``infer={"enumerate": "parallel"}``) inside ``pyro.markov``, a plate over trajectories
(``pyro.plate("trajectories", B, dim=-1)``), observations as ``obs=``, and every action drawn
through the declared policy argument, a :class:`PolicyTable`: ``a = policy.act(name, state,
policy=k, mask=valid)``. :class:`PyroProgram` turns it into a :class:`~models.PolicyModel`:

* ``log_likelihood`` / ``score``: exact per-trajectory ``log p(y_b | pi)`` by TraceEnum (the
  enumerated factors contracted down to the trajectories' plate);
* ``statistics`` (the E-step): the expected action counts ``C[k, s, a]`` are the gradients of
  ``log p(y)`` with respect to a zero tilt that :meth:`PolicyTable.act` adds on each draw. For
  a deterministic table the M-step table is the **exact score of each candidate**:
  ``Q[k, s, a] = log p(y | pi with pi_k(s) = a) - log p(y | pi)`` at the states the data
  leave (0 elsewhere), so the prior's M-step takes the best changes by exact scoring (the
  best iterate is kept; EM's polishing and, on tiny problems, exhaustive search do the rest);
  for a stochastic table ``Q = departures * log w`` (the soft phase's own update is
  ``w ∝ C``).

Write probabilities with exact zeros as ``logits=p.log()``: ``Categorical(probs=p)`` clamps
them to ~1e-16, so impossible data would look merely improbable.

It costs a TraceEnum run (about a millisecond per step) per candidate: slow, general, and the
check of the composed variants' fast engine. Guard rails: a latent site that is not enumerated,
a program that never calls ``policy.act`` or has no enumerated site, data of probability zero
(:class:`pgm.ImpossibleData` naming the trajectories) are ModelErrors; a plate of size one
(pyro-ppl/pyro#3102, which breaks the contraction to the plate and ``compute_marginals``) is
handled by running two copies of the trajectory.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import pyro
import pyro.distributions as dist
import torch
from pyro.infer import TraceEnum_ELBO
from pyro.infer.traceenum_elbo import _compute_model_factors
from pyro.ops.contract import contract_to_tensor
from torch import Tensor

import pgm
from pgm.errors import ImpossibleData, ModelError

from .demonstrations import Demonstrations
from .protocol import PolicyModel, Statistics
from .sites import ENUM

__all__ = ["PolicyTable", "PyroProgram"]

#: Departures above this make a state's action matter (as in EM's search).
LEFT = 1e-12


class PolicyTable:
    """The declared policy argument of a user's program: the table and the action sites.

    Attributes:
        table: (*policy_shape, A) action probabilities ``p(a | s)`` (one-hot when
            deterministic), float64.
    """

    def __init__(self, table: Tensor, tilt: Tensor | None = None):
        self.table, self._log, self._tilt = table, table.log(), tilt
        self.n_calls = 0

    def act(self, name: str, state: Tensor, *, policy: Tensor | None = None,
            mask: Tensor | None = None) -> Tensor:
        """The enumerated action site ``name``: ``a ~ table[policy, state]`` (``policy``, the
        index of the acting policy, for a table of K policies). Where ``mask`` is False (a step
        past a trajectory's end) the action is fixed and counts nothing."""
        if (policy is None) == (self.table.dim() == 3):
            raise ModelError(f"policy.act({name!r}): the table has shape "
                             f"{tuple(self.table.shape)}; pass policy= (the acting policy's "
                             f"index) exactly when it holds several policies")
        where = (state,) if policy is None else (policy, state)
        logits = self._log[where]
        if mask is not None:  # past the end: action 0 with probability one
            fixed = torch.full(logits.shape[-1:], float("-inf"), dtype=logits.dtype)
            fixed[0] = 0.0
            logits = torch.where(mask[..., None], logits, fixed)
        a = pyro.sample(name, dist.Categorical(logits=logits), infer=ENUM)
        if self._tilt is not None:
            tilt = self._tilt[(*where, a)]
            pyro.factor(f"{name}_tilt", tilt if mask is None else tilt * mask)
        self.n_calls += 1
        return a


def _quiet(fn: Callable, *args):
    """``fn(*args)`` with Pyro's guide warnings silenced and its errors as ModelError."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Found vars in model but not guide.*")
        warnings.filterwarnings("ignore", message=".*found no sample sites configured.*")
        try:
            return fn(*args)
        except ModelError:
            raise
        except (ValueError, RuntimeError, NotImplementedError, KeyError, IndexError) as exc:
            raise ModelError(f"TraceEnum inference failed: {exc}") from exc


def _empty_guide(*args, **kwargs) -> None:
    """Every latent site is enumerated in the model."""


class PyroProgram(PolicyModel):
    """A user's enumerated Pyro program as a policy model (module docstring).

    Args:
        program: ``program(demos, policy: PolicyTable) -> None`` (or None in a subclass that
            defines a ``program`` method).
        n_states, n_actions: S and A of the policy table.
        n_policies: K (the table is (K, S) for K > 1).
        check: optional ``check(demos)`` raising ModelError for data the program cannot read.
        simulate: optional ``simulate(table, n_trajectories, length, seed) -> Demonstrations``.
        plate: the name of the program's plate over trajectories.
        max_plate_nesting: the program's deepest plate nesting.
    """

    def __init__(self, program: Callable | None, n_states: int, n_actions: int,
                 n_policies: int = 1, *, check: Callable | None = None,
                 simulate: Callable | None = None, plate: str = "trajectories",
                 max_plate_nesting: int = 1):
        program = program if program is not None else getattr(self, "program", None)
        if not callable(program):
            raise ModelError(f"PyroProgram needs a callable program(demos, policy), got "
                             f"{program!r:.60}")
        self._fn, self._check, self._simulate = program, check, simulate
        self.n_states, self.n_actions, self.n_policies = n_states, n_actions, n_policies
        self.plate, self.max_plate_nesting = plate, max_plate_nesting
        self.name = getattr(program, "__qualname__", type(program).__name__)

    # ------------------------------------------------------------------ declarations
    def check(self, demos: Demonstrations) -> None:
        if not isinstance(demos, Demonstrations):
            raise ModelError(f"expected Demonstrations, got {type(demos).__name__}")
        if self._check is not None:
            self._check(demos)

    def pyro_model(self, demos: Demonstrations, policy) -> None:
        """The program on ``demos`` with the (validated) table of ``policy``."""
        self._fn(demos, PolicyTable(self.action_table(policy)))

    def validate(self, demos: Demonstrations, table: Tensor) -> None:
        """ModelError naming the site or program whose declaration EM cannot use: a latent
        site that is not enumerated, no enumerated site, no call of ``policy.act``."""
        policy = PolicyTable(table)
        trace, _ = self._traces(demos if len(demos) > 1 else demos[[0, 0]], policy)
        pgm.enum.check_enumerated(trace)
        if not any(site["type"] == "sample" and site["infer"].get("_enumerate_dim") is not None
                   for site in trace.nodes.values()):
            raise ModelError(f"the program {self.name} declares no enumerated site, so there "
                             f"is nothing to infer; draw the states with infer={{'enumerate': "
                             f"'parallel'}} and the actions with policy.act")
        if policy.n_calls == 0:
            raise ModelError(f"the program {self.name} never draws an action through "
                             f"policy.act(name, state, ...): EM cannot see where the policy "
                             f"enters")

    def _traces(self, demos: Demonstrations, policy: PolicyTable):
        """(model trace, guide trace) of one enumerated run of the program."""
        elbo = TraceEnum_ELBO(max_plate_nesting=self.max_plate_nesting)
        return _quiet(lambda: next(elbo._get_traces(self._fn, _empty_guide, (demos, policy), {})))

    # ------------------------------------------------------------------ exact scores
    def _per_trajectory(self, demos: Demonstrations, table: Tensor) -> Tensor:
        """(B,) exact ``log p(y_b | table)``: the enumerated factors contracted to the plate
        (one trajectory runs as two copies: Pyro cannot contract to a plate of size one)."""
        if len(demos) == 1:
            return self._per_trajectory(demos[[0, 0]], table)[:1]
        with torch.no_grad():
            model_trace, guide_trace = self._traces(demos, PolicyTable(table))
            costs, factors, _, sum_dims, _ = _compute_model_factors(model_trace, guide_trace)
            symbol = model_trace.plate_to_symbol.get(self.plate)
            target = frozenset() if symbol is None else frozenset({symbol})
            terms = [t for ts in costs.values() for t in ts]
            if factors:
                terms.append(contract_to_tensor(factors, sum_dims, target_ordinal=target))
        return self._plate_total(terms, symbol, len(demos))

    def _plate_total(self, terms, symbol, B: int) -> Tensor:
        out = torch.zeros(B, dtype=torch.float64)
        for term in terms:
            dims = getattr(term, "_pyro_dims", "")
            if symbol is None and B == 1:
                out += term.double().sum()
            elif dims == symbol:
                out += term.double().reshape(B)
            else:
                raise ModelError(f"the program {self.name} has a factor over the plates "
                                 f"{dims!r} (not the plate {self.plate!r} alone): per-trajectory "
                                 f"likelihoods need trajectories that share no latent variable "
                                 f"(one plate named {self.plate!r}, dim=-1)")
        return out

    def log_likelihood(self, demos: Demonstrations, policy) -> Tensor:
        """(B,) ``log p(y_b | policy)``; ImpossibleData naming the trajectories of probability 0."""
        self.check(demos)
        table = self.action_table(policy)
        self.validate(demos, table)
        ll = self._per_trajectory(demos, table)
        bad = torch.isneginf(ll).nonzero().flatten().tolist()
        if bad:
            raise ImpossibleData(f"trajectories {bad[:10]} have probability zero under the "
                                 f"program {self.name} and this policy")
        return ll

    def score(self, demos: Demonstrations, policies) -> Tensor:
        tables = self.action_tables(policies)
        self.check(demos)
        if len(tables):
            self.validate(demos, tables[0])
        out = torch.empty(len(tables), len(demos), dtype=torch.float64)
        for n, table in enumerate(tables):
            out[n] = self._per_trajectory(demos, table)
        return out

    # ------------------------------------------------------------------ E-step
    def statistics(self, demos: Demonstrations, policy, *, engine: str = "enum") -> Statistics:
        """The E-step by TraceEnum (its only engine: ``"chain"`` runs it too)."""
        if engine not in ("chain", "enum"):
            raise ModelError(f"unknown engine {engine!r}; PyroProgram runs TraceEnum")
        table = self.action_table(policy)
        self.check(demos)
        self.validate(demos, table)
        tilt = torch.zeros_like(table, requires_grad=True)
        ll = pgm.enum.log_likelihood(lambda d: self._fn(d, PolicyTable(table, tilt)), demos,
                                     max_plate_nesting=self.max_plate_nesting)
        if not torch.isfinite(ll):
            self.log_likelihood(demos, table)  # names the impossible trajectories
            raise ModelError(f"TraceEnum gives log p(y) = {float(ll)} for the program "
                             f"{self.name}")
        (counts,) = torch.autograd.grad(ll, tilt, allow_unused=True, materialize_grads=True)
        counts = torch.where(table > 0, counts.clamp(min=0), 0.0)
        departures = counts.sum(-1)
        if self.is_stochastic(policy):
            q = departures[..., None] * torch.log(table.clamp(min=1e-300))
        else:
            q = self._exact_q(demos, table.argmax(-1), float(ll.detach()), departures)
        return Statistics(float(ll.detach()), q, counts, {})

    def _exact_q(self, demos, policy: Tensor, ll: float, departures: Tensor) -> Tensor:
        """(*shape, A) gains ``log p(y | one entry changed) - log p(y | policy)`` at the
        entries the data leave, 0 elsewhere."""
        A = self.n_actions
        flat = policy.reshape(-1)
        q = torch.zeros(flat.numel(), A, dtype=torch.float64)
        where = [(i, a) for i in (departures.reshape(-1) > LEFT).nonzero().flatten().tolist()
                 for a in range(A) if a != int(flat[i])]
        if where:
            candidates = flat.repeat(len(where), 1)
            for n, (i, a) in enumerate(where):
                candidates[n, i] = a
            gains = self.score(demos, candidates.reshape(-1, *policy.shape)).sum(-1) - ll
            for (i, a), g in zip(where, gains.tolist(), strict=True):
                q[i, a] = g
        return q.reshape(*policy.shape, A)

    def marginals(self, demos: Demonstrations, policy) -> dict[str, Tensor]:
        """Posterior marginals of every enumerated site (:func:`pgm.enum.marginals`). One
        trajectory runs as two identical copies (a plate of size one breaks Pyro's
        ``compute_marginals``, pyro-ppl/pyro#3102) and the first copy's marginals return."""
        table = self.action_table(policy)
        self.check(demos)
        if len(demos) > 1:
            return dict(pgm.enum.marginals(self._fn, demos, PolicyTable(table),
                                           max_plate_nesting=self.max_plate_nesting))
        twice = demos[[0, 0]]
        out = pgm.enum.marginals(self._fn, twice, PolicyTable(table),
                                 max_plate_nesting=self.max_plate_nesting)
        return {name: p[0] if p.dim() >= 2 and p.shape[0] == 2 else p for name, p in out.items()}

    # ------------------------------------------------------------------ the rest
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """The user's ``simulate(table, n_trajectories, length, seed)``."""
        if self._simulate is None:
            raise ModelError(f"the program {self.name} has no simulator: pass "
                             f"simulate=(table, n_trajectories, length, seed) -> "
                             f"Demonstrations to PyroProgram")
        return self._simulate(self.action_table(policy), n_trajectories, length, seed)

    def describe(self) -> dict:
        raise ModelError(f"PyroProgram({self.name}) cannot describe a Python function: "
                         f"subclass PyroProgram, implement describe() and from_description() "
                         f"and register it with models.registry.register('model', kind)")

    def __repr__(self) -> str:
        return (f"PyroProgram({self.name}, S={self.n_states}, A={self.n_actions}, "
                f"K={self.n_policies})")
