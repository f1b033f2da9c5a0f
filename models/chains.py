"""Policy models whose hidden variables form one Markov chain: the fast engine for free.

A :class:`ChainModel` declares its hidden chain on ``H`` states (the states themselves, or a
product such as state x expert, state x mode, state x action) by four small methods:

* :meth:`~ChainModel.chain_evidence` ``(demos) -> (B, T, H)`` log evidence, or a
  :class:`pgm.SparseEvidence` (cached per demonstrations object);
* :meth:`~ChainModel.chain_initial` ``(table) -> (H,)`` log initial potentials;
* :meth:`~ChainModel.chain_transitions` ``(table) -> (H, H)`` log transitions (a tensor or a
  :class:`pgm.RowSparse`);
* :meth:`~ChainModel.project` ``(counts, table) -> Statistics``: the model's M-step tables from
  the chain's expected counts.

``table`` is the validated (*policy_shape, A) action table of the policy. From these the base
class gives the protocol of :class:`~models.protocol.PolicyModel`: exact log-likelihoods
(:func:`pgm.log_likelihood`), batched scores of candidate tables, and the E-step
(:func:`pgm.expected_counts`, on sparse evidence when the model has it, else on trajectory
chunks whose dense arrays fit :data:`MEMORY_BUDGET`).

A model that also declares ``pyro_model(demos, policy, initial_tilt=, transition_tilt=)`` (its
network as a Pyro program, with optional log potentials on the hidden chain's first state (H,)
and transitions (H, H)) gets the TraceEnum E-step (``statistics(engine="enum")``: the counts
are gradients of the exact log-likelihood with respect to zero tilts) and
:meth:`~ChainModel.check_consistency`, which compares the two engines trajectory by trajectory.
"""

from __future__ import annotations

import weakref
from abc import abstractmethod

import torch
from torch import Tensor

import pgm

from .demonstrations import Demonstrations
from .protocol import PolicyModel, Statistics

__all__ = ["ChainModel", "MEMORY_BUDGET"]

#: Bytes the engine's dense (b, T, H) arrays may take at once; trajectories go in chunks.
MEMORY_BUDGET = 2**30
#: Dense evidence is kept for reuse across E-steps when it takes at most this many bytes.
CACHE_BUDGET = MEMORY_BUDGET // 4
#: Candidate tables scored per batched engine call on dense evidence.
SCORE_BATCH = 512
#: Dense batched scoring is used when the hidden chain has at most this many states.
BATCHED_MAX_STATES = 64


class ChainModel(PolicyModel):
    """A policy model on one hidden chain of :attr:`n_hidden` states (module docstring)."""

    #: Whether :meth:`chain_initial` depends on the policy table (False: computed once per
    #: batch of candidates).
    initial_depends_on_policy: bool = True

    @property
    @abstractmethod
    def n_hidden(self) -> int:
        """H, the number of hidden chain states."""

    @abstractmethod
    def chain_evidence(self, demos: Demonstrations) -> Tensor | pgm.SparseEvidence:
        """(B, T, H) log evidence of each step under each hidden state (0 where missing)."""

    @abstractmethod
    def chain_initial(self, table: Tensor) -> Tensor:
        """(H,) log potentials of the first hidden state under the action table."""

    @abstractmethod
    def chain_transitions(self, table: Tensor) -> Tensor | pgm.RowSparse:
        """(H, H) log transition potentials of the hidden chain under the action table."""

    def chain_transitions_many(self, tables: Tensor) -> Tensor:
        """(N, H, H) dense log transitions of N tables (override to batch the work)."""
        return torch.stack([_dense(self.chain_transitions(t)) for t in tables])

    @abstractmethod
    def project(self, counts: pgm.Counts, table: Tensor) -> Statistics:
        """The :class:`Statistics` of the chain's expected counts under ``table``."""

    # ------------------------------------------------------------------ evidence
    def _evidence_cache(self) -> weakref.WeakKeyDictionary:
        cache = self.__dict__.get("_evidence")
        if cache is None:
            cache = self.__dict__["_evidence"] = weakref.WeakKeyDictionary()
        return cache

    def evidence(self, demos: Demonstrations) -> Tensor | pgm.SparseEvidence | None:
        """The chain evidence of ``demos``, checked, cached while ``demos`` lives; ``None`` when
        it is dense and larger than :data:`CACHE_BUDGET` (the E-step then goes by chunks)."""
        cache = self._evidence_cache()
        if demos not in cache:
            self.check(demos)
            B, T = len(demos), int(demos.lengths.max())
            sparse = self.sparse_chain_evidence(demos)
            if sparse is not None:
                cache[demos] = sparse
            elif B * T * self.n_hidden * 8 <= CACHE_BUDGET:
                cache[demos] = self.chain_evidence(demos)
            else:
                cache[demos] = None
        return cache[demos]

    def sparse_chain_evidence(self, demos: Demonstrations) -> pgm.SparseEvidence | None:
        """The evidence as :class:`pgm.SparseEvidence` when the model has it (default: None)."""
        return None

    def _chunks(self, demos: Demonstrations):
        """(rows, evidence of those rows) chunks of trajectories whose arrays fit the budget."""
        ev = self.evidence(demos)
        if ev is not None:
            yield torch.arange(len(demos)), ev
            return
        per = 6 * int(demos.lengths.max()) * self.n_hidden * 8
        size = max(1, int(MEMORY_BUDGET // per))
        for rows in torch.arange(len(demos)).split(size):
            yield rows, self.chain_evidence(demos[rows.tolist()])

    # ------------------------------------------------------------------ the protocol
    def log_likelihood(self, demos: Demonstrations, policy) -> Tensor:
        table = self.action_table(policy)
        init, trans = self.chain_initial(table), self.chain_transitions(table)
        lengths = demos.lengths
        out = torch.empty(len(demos), dtype=torch.float64)
        for rows, ev in self._chunks(demos):
            out[rows] = pgm.log_likelihood(init, trans, ev, lengths[rows]).double()
        return out

    def score(self, demos: Demonstrations, policies) -> Tensor:
        tables = self.action_tables(policies)
        ev = self.evidence(demos)
        if isinstance(ev, Tensor) and self.n_hidden <= BATCHED_MAX_STATES:
            return self._score_batched(demos, tables, ev)
        out = torch.empty(len(tables), len(demos), dtype=torch.float64)
        for n, table in enumerate(tables):
            init, trans = self.chain_initial(table), self.chain_transitions(table)
            for rows, chunk in self._chunks(demos):
                out[n, rows] = pgm.log_likelihood(init, trans, chunk, demos.lengths[rows],
                                                  impossible="-inf").double()
        return out

    def _score_batched(self, demos: Demonstrations, tables: Tensor, ev: Tensor) -> Tensor:
        """Scores of many tables on small dense chains: one engine call over (n * B) chains."""
        B = len(demos)
        out = []
        for start in range(0, len(tables), SCORE_BATCH):
            chunk = tables[start:start + SCORE_BATCH]
            trans = self.chain_transitions_many(chunk)
            if self.initial_depends_on_policy:
                init = torch.stack([self.chain_initial(t) for t in chunk]).repeat_interleave(B, 0)
            else:
                init = self.chain_initial(chunk[0])
            ll = pgm.log_likelihood(init, trans.repeat_interleave(B, 0),
                                    ev.repeat(len(chunk), 1, 1), demos.lengths.repeat(len(chunk)),
                                    impossible="-inf")
            out.append(ll.reshape(len(chunk), B).double())
        return torch.cat(out) if out else torch.empty(0, B, dtype=torch.float64)

    def statistics(self, demos: Demonstrations, policy, *, engine: str = "chain") -> Statistics:
        """The E-step by the fast engine (``engine="chain"``) or by TraceEnum on the model's
        ``pyro_model`` (``"enum"``, :meth:`enum_counts`)."""
        if engine not in ("chain", "enum"):
            raise pgm.ModelError(f"{type(self).__name__} has the E-step engines 'chain' and "
                                 f"'enum', got {engine!r}")
        table = self.action_table(policy)
        if engine == "enum":
            return self.project(self.enum_counts(demos, table), table)
        init, trans = self.chain_initial(table), self.chain_transitions(table)
        total = None
        for rows, ev in self._chunks(demos):
            part = pgm.expected_counts(init, trans, ev, demos.lengths[rows])
            total = part if total is None else _add(total, part)
        return self.project(total, table)

    # ------------------------------------------------------------------ the Pyro program
    def _program(self):
        program = getattr(self, "pyro_model", None)
        if program is None:
            raise pgm.ModelError(f"{type(self).__name__} declares no pyro_model(demos, policy, "
                                 f"initial_tilt=, transition_tilt=): it has no TraceEnum path")
        return program

    def enum_counts(self, demos: Demonstrations, table: Tensor) -> pgm.Counts:
        """The hidden chain's expected counts by TraceEnum on ``pyro_model``: the gradients of
        the exact ``log p(y)`` with respect to zero tilts on the first hidden state (H,) and on
        each transition (H, H) of the chain (both declared by the program)."""
        H = self.n_hidden
        init_tilt = torch.zeros(H, dtype=torch.float64, requires_grad=True)
        trans_tilt = torch.zeros(H, H, dtype=torch.float64, requires_grad=True)
        ll = pgm.enum.log_likelihood(self._program(), demos, table, initial_tilt=init_tilt,
                                     transition_tilt=trans_tilt, max_plate_nesting=1)
        if torch.isneginf(ll):
            chain = self.log_likelihood(demos, table)  # raises ImpossibleData where it applies
            raise pgm.ModelError(f"TraceEnum gives log-likelihood -inf under this policy, but "
                                 f"the chain engine finds the data possible (log-likelihood "
                                 f"{float(chain.sum()):.6g}): the enumeration underflowed; use "
                                 f"engine='chain'")
        n0, n = torch.autograd.grad(ll, (init_tilt, trans_tilt), allow_unused=True,
                                    materialize_grads=True)  # no transition when all T_b = 1
        # the gradients carry round-off (~1e-17) where a count is exactly zero: impossible
        # transitions must stay at zero, or log T = -inf would poison the M-step
        n = n.clamp(min=0) * (_dense(self.chain_transitions(table)) > float("-inf"))
        n0 = n0.clamp(min=0) * (self.chain_initial(table) > float("-inf"))
        return pgm.Counts(ll.detach().reshape(1), n, n0)

    def check_consistency(self, demos: Demonstrations, policy=None, *, n_trajectories: int = 3,
                          rtol: float = 1e-9) -> float:
        """Compare the fast engine with TraceEnum on ``pyro_model``, trajectory by trajectory.

        The first ``n_trajectories`` trajectories of ``demos`` are scored alone by both under
        ``policy`` (default: the uniform stochastic table, under which most data are
        possible). Returns the largest difference relative to ``max(1, |log p(y_b)|)``;
        raises ModelError naming the trajectory and both values where it exceeds ``rtol`` (an
        observation model whose ``log_likelihood`` and ``distribution`` disagree, a potential
        declared differently in the two places, a dtype that loses precision).
        """
        program = self._program()
        shape = (*self.policy_shape, self.n_actions)
        table = self.action_table(torch.full(shape, 1.0 / self.n_actions, dtype=torch.float64)
                                  if policy is None else policy)
        worst = 0.0
        for b in range(min(int(n_trajectories), len(demos))):
            one = demos[[b]]
            fast = float(self.log_likelihood(one, table)[0])
            slow = float(pgm.enum.log_likelihood(program, one, table, max_plate_nesting=1))
            gap = abs(fast - slow) / max(1.0, abs(fast))
            if not gap <= rtol:
                raise pgm.ModelError(
                    f"{type(self).__name__}: the fast engine and the Pyro program disagree on "
                    f"trajectory {b}: log p(y) = {fast!r} (chain) vs {slow!r} (TraceEnum), "
                    f"{gap:.3g} relative > rtol = {rtol:g}; check that the observation model's "
                    f"log_likelihood and distribution (and their dtypes) describe one model")
            worst = max(worst, gap)
        return worst


def _dense(log_trans: Tensor | pgm.RowSparse) -> Tensor:
    return log_trans.to_dense(float("-inf")) if isinstance(log_trans, pgm.RowSparse) else log_trans


def _add(a: pgm.Counts, b: pgm.Counts) -> pgm.Counts:
    """The counts of two chunks of trajectories, added."""
    n = a.transition_counts
    n = n.with_values(n.values + b.transition_counts.values) if isinstance(n, pgm.RowSparse) \
        else n + b.transition_counts
    return pgm.Counts(torch.cat([a.log_likelihood, b.log_likelihood]), n,
                      a.initial_counts + b.initial_counts)
