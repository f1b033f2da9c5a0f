"""Product chains: a hidden mode beside the state keeps a variant on the fast engine.

A :class:`ModeChain` is the Figure 3.1 network with a discrete mode ``m`` (an expert id, a
behavioural mode) that selects which of M policies acts. Its hidden chain is the product
``h = (m, s)``, numbered ``h = m S + s`` (H = M S states):

    p(m_1, s_1) = mu[m_1] p1[s_1]
    p(m_{t+1}, s_{t+1} | m_t, s_t) = P_{pi_{m_t}}[s_t, s_{t+1}] Z[m_t, m_{t+1}]
    p(y_t | m_t, s_t) = p(y_t | s_t)

with ``P_pi[s, s'] = sum_a pi[s, a] T[a, s, s']``. Timing: the mode at step t chooses the
action ``a_t ~ pi_{m_t}[s_t]`` that drives ``s_t -> s_{t+1}``; the next mode is drawn from
``Z[m_t]`` independently of the move. A mixture of experts is ``Z = I`` (the mode never
changes), a switching policy a general ``Z``.

Everything comes from the parts: the chain potentials from the base model's
(:class:`~models.PolicyRecognition`) per-policy transitions and the mode matrix (row-sparse
when the base is: a row ``(m, s)`` has ``nnz(Z[m]) x K`` successors), the evidence tiled over
modes (sparse when the base's is), the M-step tables by splitting the product counts into
per-mode state counts (the base's :meth:`~models.PolicyRecognition.project` then gives each
policy's ``Q`` and action counts) and mode counts.
"""

from __future__ import annotations

import torch
from torch import Tensor

import pgm
from pgm.checks import integer, probability_table
from pgm.draws import categorical
from pgm.errors import ModelError

from ..chains import ChainModel
from ..demonstrations import Demonstrations
from ..environments import environment_from_description
from ..observations import observation_from_description
from ..protocol import Statistics
from ..recognition import SPARSE_MIN_STATES, SPARSE_RATIO, PolicyRecognition
from .programs import ModeProgram, simulation_args

__all__ = ["ModeChain", "add_counts", "parts_from_description", "row_sparse", "share_evidence",
           "soft_start_table", "state_distribution"]

#: Weight of the random part of the table a model of several policies starts its soft phase
#: from (symmetric tables are a fixed point of EM: identical policies get identical counts).
SOFT_START_NOISE = 0.5


def share_evidence(new: ChainModel, old: ChainModel) -> ChainModel:
    """``new`` reusing ``old``'s cached evidence (models that differ in parameters only)."""
    new.__dict__["_evidence"] = old._evidence_cache()
    return new


def soft_start_table(shape: tuple[int, ...], n_actions: int, seed: int = 0) -> Tensor:
    """(*shape, A) rows ``(1 - c) / A + c d`` with ``d ~ Dirichlet(1)`` drawn from ``seed`` and
    ``c`` = :data:`SOFT_START_NOISE`: a reproducible asymmetric start for K policies."""
    gen = torch.Generator().manual_seed(seed)
    e = -torch.log(torch.rand((*shape, n_actions), dtype=torch.float64, generator=gen))
    c = SOFT_START_NOISE
    return (1 - c) / n_actions + c * e / e.sum(-1, keepdim=True)


def _mode_pattern(switch: Tensor) -> tuple[Tensor, Tensor]:
    """(M, Km) columns of the non-zeros of each row of ``switch`` and their log values
    (padding slots repeat a column with -inf)."""
    keep = switch > 0
    Km = int(keep.sum(-1).max())
    order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)[:, :Km]
    values = switch.gather(1, order).log()
    return order, torch.where(keep.gather(1, order), values, float("-inf"))


class ModeChain(ModeProgram, ChainModel):
    """The product chain of M policies and a mode process (module docstring).

    Subclasses set the mode process (``start`` (M,), ``switch`` (M, M)) in their constructor
    through :meth:`_setup` and implement :meth:`refit` and :meth:`describe`.
    """

    #: True when the mode is drawn once per trajectory (``switch`` = I): the Pyro program then
    #: declares one expert site instead of a mode per step.
    persistent: bool = False

    def _setup(self, env, observation, n_modes, initial) -> int:
        """The base model and M (validated); returns M."""
        self.base = PolicyRecognition(env, observation, initial)
        self.n_policies = integer(n_modes, f"the number of policies of {type(self).__name__}",
                                  2, hint="Use PolicyRecognition for a single policy.")
        return self.n_policies

    def _set_modes(self, start, switch) -> None:
        """The mode process: (M,) first-mode probabilities (None: uniform), (M, M) switch."""
        M = self.n_policies
        self.start = state_distribution(start, M, "weights" if self.persistent else "start")
        self.switch = probability_table(switch, "switch", ("mode", "next mode"))
        if self.switch.shape != (M, M):
            raise ModelError(f"switch must be an (M, M) = ({M}, {M}) matrix, got shape "
                             f"{tuple(self.switch.shape)}")

    # ------------------------------------------------------------------ parts
    env = property(lambda self: self.base.env)
    observation = property(lambda self: self.base.observation)
    initial = property(lambda self: self.base.initial)
    n_states = property(lambda self: self.base.n_states)
    n_actions = property(lambda self: self.base.n_actions)

    @property
    def n_hidden(self) -> int:
        return self.n_policies * self.n_states

    def check(self, demos: Demonstrations) -> None:
        self.base.check(demos)

    def soft_start(self, seed: int = 0) -> Tensor:
        """(M, S, A) an asymmetric table for EM's soft phase (:func:`soft_start_table`): restart
        0 starts from seed 0, each odd restart r from seed r."""
        return soft_start_table(self.policy_shape, self.n_actions, seed)

    # ------------------------------------------------------------------ chain potentials
    def chain_evidence(self, demos: Demonstrations) -> Tensor:
        return self.base.chain_evidence(demos).repeat(1, 1, self.n_policies)

    def sparse_chain_evidence(self, demos: Demonstrations) -> pgm.SparseEvidence | None:
        ev = self.base.sparse_chain_evidence(demos)
        if ev is None:
            return None
        M, S = self.n_policies, self.n_states
        index = torch.cat([ev.index + m * S for m in range(M)], 1)
        return pgm.SparseEvidence(index, ev.values.repeat(1, M), ev.symbols, M * S)

    def chain_initial(self, table: Tensor) -> Tensor:
        return (self.start.log()[:, None] + self.base.initial.log()[None]).reshape(-1)

    def chain_transitions(self, table: Tensor) -> Tensor | pgm.RowSparse:
        parts = [self.base.chain_transitions(t) for t in table]
        if isinstance(parts[0], pgm.RowSparse):
            return self._sparse_transitions(parts)
        return self._dense_transitions(torch.stack(parts))

    def chain_transitions_many(self, tables: Tensor) -> Tensor:
        N, M, S, A = tables.shape
        parts = self.base.chain_transitions_many(tables.reshape(N * M, S, A))
        return self._dense_transitions(parts.reshape(N, M, S, S))

    def _dense_transitions(self, log_p: Tensor) -> Tensor:
        """(..., H, H) ``log P_m[s, s'] + log Z[m, m']`` of (..., M, S, S) ``log_p``."""
        *lead, M, S, _ = log_p.shape
        log_z = self.switch.log()[:, None, :, None]
        return (log_z + log_p.unsqueeze(-2)).reshape(*lead, M * S, M * S)

    def _sparse_transitions(self, parts: list[pgm.RowSparse]) -> pgm.RowSparse:
        """Row ``(m, s)``, slot ``(j, k)``: column ``cols[m, j] S + index[s, k]``."""
        M, S = self.n_policies, self.n_states
        cols, log_z = _mode_pattern(self.switch)
        base = parts[0].index  # (S, K): one successor table for every policy
        values = torch.stack([p.values for p in parts])  # (M, S, K)
        index = cols[:, None, :, None] * S + base[None, :, None, :]
        values = log_z[:, None, :, None] + values[:, :, None, :]
        return pgm.RowSparse(index.reshape(M * S, -1), values.reshape(M * S, -1))

    # ------------------------------------------------------------------ M-step tables
    def project(self, counts: pgm.Counts, table: Tensor) -> Statistics:
        """Per-mode state counts -> each policy's ``Q`` and action counts (the base's
        ``project``); ``counts["switches"]`` (M, M) expected mode changes ``m -> m'`` and
        ``counts["modes"]`` (M,) expected first modes; ``"initial"`` (S,) first states."""
        M, S = self.n_policies, self.n_states
        n, n0 = counts.transition_counts, counts.initial_counts.reshape(M, S)
        if isinstance(n, pgm.RowSparse):
            cols, _ = _mode_pattern(self.switch)
            v = n.values.reshape(M, S, cols.shape[1], -1)
            switches = torch.zeros(M, M, dtype=v.dtype).scatter_add_(1, cols, v.sum((1, 3)))
            base = self.base.chain_transitions(table[0]).index
            per_mode = [pgm.RowSparse(base, v[m].sum(1)) for m in range(M)]
        else:
            d = n.reshape(M, S, M, S)
            switches, per_mode = d.sum((1, 3)), list(d.sum(2))
        parts = [self.base.project(pgm.Counts(counts.log_likelihood, per_mode[m], n0[m]),
                                   table[m]) for m in range(M)]
        return Statistics(parts[0].log_likelihood, torch.stack([p.q for p in parts]),
                          torch.stack([p.action_counts for p in parts]),
                          {"transitions": torch.stack([p.transition_counts for p in parts]),
                           "initial": n0.sum(0), "modes": n0.sum(1), "switches": switches})

    def refit_parts(self, stats: Statistics, learn_initial: bool) -> Tensor:
        """The (S,) initial distribution after the M-step (re-estimated if ``learn_initial``)."""
        if not learn_initial:
            return self.base.initial
        n0 = stats.initial_counts
        return n0 / n0.sum()

    # ------------------------------------------------------------------ simulation
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """Draw trajectories: modes, states, actions and observations. ``meta["modes"]`` holds
        each trajectory's mode sequence (B lists of T ints) beside the model description."""
        simulation_args(n_trajectories, length)
        probs = self.action_table(policy)  # (M, S, A)
        index, succ = self.env.successor_table()
        gen = torch.Generator().manual_seed(seed if seed is not None else torch.seed())
        B, T = n_trajectories, length
        states = torch.empty(B, T, dtype=torch.long)
        actions, modes = torch.empty_like(states), torch.empty_like(states)
        m = categorical(self.start.expand(B, -1), gen)
        s = categorical(self.base.initial.expand(B, -1), gen)
        for t in range(T):
            states[:, t], modes[:, t] = s, m
            actions[:, t] = a = categorical(probs[m, s], gen)
            if t + 1 < T:
                s = index[s, categorical(succ[a, s], gen)]
                m = categorical(self.switch[m], gen)
        obs = self.observation.sample(states.reshape(-1), gen)
        obs = obs.reshape((B, T) + obs.shape[1:])
        return Demonstrations(list(obs), list(states), list(actions),
                              meta={"model": self.describe(), "seed": seed,
                                    "modes": modes.tolist()})

    def parts_description(self) -> dict:
        return {"environment": self.env.describe(), "observation": self.observation.describe(),
                "initial": self.base.initial.tolist()}


def state_distribution(x, n: int, what: str) -> Tensor:
    """An (n,) probability vector ``x`` (uniform for None), ModelError naming ``what``."""
    if x is None:
        return torch.full((n,), 1.0 / n, dtype=torch.float64)
    x = probability_table(x, what, ("state",) if what == "initial" else ("mode",))
    if x.shape != (n,):
        raise ModelError(f"{what} must be an ({n},) probability vector, got shape "
                         f"{tuple(x.shape)}")
    return x


def row_sparse(n_states: int, n_slots: int) -> bool:
    """Whether a chain of ``n_states`` states with ``n_slots`` successors per row runs on
    row-sparse transitions (the rule of :attr:`models.PolicyRecognition.sparse`)."""
    return n_states >= SPARSE_MIN_STATES and n_slots * SPARSE_RATIO <= n_states


def add_counts(a, b):
    """The sum of two transition-count tables (None, dense, or RowSparse on one pattern)."""
    if a is None:
        return b
    return a.with_values(a.values + b.values) if isinstance(a, pgm.RowSparse) else a + b


def parts_from_description(description: dict):
    """(environment, observation model) of a variant's description (ModelError naming a
    missing key)."""
    for key in ("environment", "observation"):
        if key not in description:
            raise ModelError(f"incomplete {description.get('kind')!r} model description: "
                             f"missing the {key!r} key")
    env = environment_from_description(description["environment"])
    return env, observation_from_description(description["observation"], env)
