"""Evidence on actions: action-dependent sensors ``y_t | s_t, a_t`` and known actions.

The Figure 3.1 network with the action beside the state in the hidden chain, ``h = (s, a)``
numbered ``h = s A + a`` (H = S A states):

    p(s_1, a_1) = p1[s_1] pi[s_1, a_1],   p(s', a' | s, a) = T[a, s, s'] pi[s', a'],
    log e_t(s, a) = log p(y_t | s, a) + log [a = a*_t]   (a*_t: the known action, if any)

Demonstrations' ``actions`` (-1 where unknown) are evidence when ``use_actions``. The M-step
needs, beside the transition counts, the state marginals ``gamma_t(s)``: for a deterministic
table ``Q[s, a] = sum_j N[s, j] log T[a, s, j] + sum_{b, t} gamma_bt(s) (log e_bt(s, a) -
max_a' log e_bt(s, a'))`` (the last term: the evidence on the action at s, were it a), and the
expected action counts sum over every step whose action carries information (all but the last
of a trajectory, and the last where its action is observed). So the E-step runs
:func:`pgm.forward_backward` on dense evidence (by chunks), or TraceEnum with a tilt on each
step's evidence (whose gradient is ``gamma``).
"""

from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import Tensor

import pgm
from pgm.draws import categorical
from pgm.errors import ModelError

from ..chains import ChainModel
from ..demonstrations import Demonstrations
from ..environments import Environment
from ..observations import ObservationModel
from ..protocol import Statistics
from ..registry import register
from ..sites import ENUM, Trajectories, logits_or_fixed, observe
from .product import (
    add_counts,
    parts_from_description,
    row_sparse,
    share_evidence,
    state_distribution,
)
from .programs import simulation_args
from .sensors import ActionObservationModel, StateSensor

__all__ = ["ActionEvidence"]

_ZERO = torch.tensor(0.0, dtype=torch.float64)
_INF = torch.tensor(float("inf"), dtype=torch.float64)


@register("model", "action_evidence")
class ActionEvidence(ChainModel):
    """The Figure 3.1 network with evidence on the actions (module docstring).

    Args:
        env: the :class:`~models.Environment`.
        observation: an :class:`~models.variants.sensors.ActionObservationModel` (``p(y | s,
            a)``, e.g. :class:`~models.HeadingSensor`) or a plain state observation model.
        initial: (S,) first-state probabilities (default uniform).
        use_actions: read the demonstrations' ``actions`` (-1: unknown) as evidence.
    """

    def __init__(self, env: Environment, observation, initial=None, *, use_actions: bool = True):
        if isinstance(observation, ObservationModel):
            sensor = StateSensor(observation, env.n_actions)
        elif isinstance(observation, ActionObservationModel):
            sensor = observation
        else:
            raise ModelError(f"observation must be an ObservationModel or an "
                             f"ActionObservationModel, got {type(observation).__name__}")
        if not isinstance(env, Environment):
            raise ModelError(f"env must be an Environment (e.g. GridWorld), got "
                             f"{type(env).__name__}")
        if (sensor.n_states, sensor.n_actions) != (env.n_states, env.n_actions):
            raise ModelError(f"the observation model has {sensor.n_states} states and "
                             f"{sensor.n_actions} actions; the environment {env.n_states} and "
                             f"{env.n_actions}")
        self.env, self.initial = env, state_distribution(initial, env.n_states, "initial")
        self.observation, self.sensor, self.use_actions = observation, sensor, bool(use_actions)

    n_states = property(lambda self: self.env.n_states)
    n_actions = property(lambda self: self.env.n_actions)

    @property
    def n_hidden(self) -> int:
        return self.n_states * self.n_actions

    # ------------------------------------------------------------------ data
    def check(self, demos: Demonstrations) -> None:
        if not isinstance(demos, Demonstrations):
            raise ModelError(f"expected Demonstrations, got {type(demos).__name__}")
        if demos.discrete != self.sensor.discrete:
            raise ModelError("the demonstrations hold the other kind of observations (discrete "
                             "vs continuous) than the observation model")
        for b, y in enumerate(demos.observations):
            self.sensor.check(y, b)
        for b, a in enumerate(self._actions(demos) or ()):
            bad = (a < -1) | (a >= self.n_actions)
            if bad.any():
                t = int(bad.nonzero()[0, 0])
                raise ModelError(f"trajectory {b}, time step {t}: known action {int(a[t])} is "
                                 f"outside 0..{self.n_actions - 1} (use -1 for an unknown one)")

    def _actions(self, demos: Demonstrations) -> list[Tensor] | None:
        return demos.actions if self.use_actions else None

    def known_actions(self, demos: Demonstrations) -> Tensor:
        """(B, T) the known actions, -1 where unknown and past each length."""
        actions = self._actions(demos)
        if actions is None:
            return torch.full(tuple(demos.padded().shape[:2]), -1, dtype=torch.long)
        return torch.nn.utils.rnn.pad_sequence(actions, batch_first=True, padding_value=-1)

    def chain_evidence(self, demos: Demonstrations) -> Tensor:
        self.check(demos)
        ev = self.sensor.log_likelihood(demos.padded())  # (B, T, S, A)
        known = self.known_actions(demos)
        hit = torch.nn.functional.one_hot(known.clamp(min=0), self.n_actions).bool()
        ev = ev + torch.where((known[..., None] < 0) | hit, _ZERO, -_INF)[:, :, None]
        return ev.reshape(*ev.shape[:2], -1)

    def action_informative(self, demos: Demonstrations) -> Tensor:
        """(B, T) bool: where the action is observed (by the sensor or as a known action)."""
        return self.sensor.depends_on_action(demos.padded()) | (self.known_actions(demos) >= 0)

    # ------------------------------------------------------------------ chain potentials
    def chain_initial(self, table: Tensor) -> Tensor:
        return (self.initial.log()[:, None] + table.log()).reshape(-1)

    def chain_transitions(self, table: Tensor) -> Tensor | pgm.RowSparse:
        """(H, H) ``log T[a, s, s'] + log pi[s', a']``; row-sparse (K A successors of each
        (s, a), K the environment's) when H >= 256 and K A <= H / 8."""
        S, A = self.n_states, self.n_actions
        if not row_sparse(S * A, self.env.max_successors * A):
            return self.chain_transitions_many(table[None])[0]
        index, succ = self.env.successor_table()  # (S, K), (A, S, K)
        cols = index[:, None, :, None] * A + torch.arange(A)  # (S, 1, K, A)
        values = succ.permute(1, 0, 2).log()[..., None] + table.log()[index][:, None]
        return pgm.RowSparse(cols.expand(S, A, -1, A).reshape(S * A, -1),
                             values.reshape(S * A, -1))

    def chain_transitions_many(self, tables: Tensor) -> Tensor:
        N, S, A = tables.shape
        log_t = self.env.transitions.log().permute(1, 0, 2)  # (s, a, s')
        out = log_t[None, :, :, :, None] + tables.log()[:, None, None]
        return out.reshape(N, S * A, S * A)

    # ------------------------------------------------------------------ E-step
    def statistics(self, demos: Demonstrations, policy, *, engine: str = "chain") -> Statistics:
        """The E-step by :func:`pgm.forward_backward` (``"chain"``, trajectories by chunks) or
        TraceEnum on :meth:`pyro_model` (``"enum"``); both give the state marginals the
        M-step's evidence term needs (module docstring)."""
        if engine not in ("chain", "enum"):
            raise ModelError(f"ActionEvidence has the E-step engines 'chain' and 'enum', got "
                             f"{engine!r}")
        table = self.action_table(policy)
        if engine == "enum":
            ev = self.chain_evidence(demos)
            chunks = [(torch.arange(len(demos)), ev, self._enum_posterior(demos, table))]
        else:
            init, trans = self.chain_initial(table), self.chain_transitions(table)
            chunks = ((rows, ev, pgm.forward_backward(init, trans, ev, demos.lengths[rows]))
                      for rows, ev in self._chunks(demos))
        informative = self.action_informative(demos)
        lls, n, n0, last, term = [], None, 0, 0, 0
        for rows, ev, post in chunks:
            part_last, part_term = self._marginal_terms(post.state_marginals, ev,
                                                        demos.lengths[rows], informative[rows])
            lls.append(post.log_likelihood)
            n = add_counts(n, post.transition_counts)
            n0, last, term = n0 + post.initial_counts, last + part_last, term + part_term
        return self.project(pgm.Counts(torch.cat(lls), n, n0), table, last=last, evidence=term)

    def _marginal_terms(self, gamma: Tensor, ev: Tensor, lengths: Tensor, informative: Tensor):
        """(S, A) last-step action counts where the last action is observed, and (S, A) the
        evidence term of Q, from marginals (b, T, H) and evidence (b, T, H)."""
        b, T = gamma.shape[:2]
        S, A = self.n_states, self.n_actions
        gamma, ev = gamma.reshape(b, T, S, A), ev.reshape(b, T, S, A)
        is_last = torch.arange(T) == (lengths - 1)[:, None]
        last = (gamma * (is_last & informative)[..., None, None]).sum((0, 1))
        top = ev.amax(-1, keepdim=True)
        centred = ev - torch.where(torch.isfinite(top), top, 0.0)
        g = gamma.sum(-1, keepdim=True)
        term = torch.where(g > 0, g * centred, 0.0).sum((0, 1))
        return last, term

    def project(self, counts: pgm.Counts, table: Tensor, *, last=0, evidence=0) -> Statistics:
        """Statistics from the product chain's counts: state-pair counts ``N`` (S, K) on the
        successor table, ``Q[s, a] = sum_k N[s, k] log T[a, s, k] + evidence[s, a]`` and the
        action counts (the steps leaving ``(s, a)``, plus ``last``, the observed last steps)."""
        S, A = self.n_states, self.n_actions
        index, succ = self.env.successor_table()
        n = counts.transition_counts
        if isinstance(n, pgm.RowSparse):
            pairs = n.values.reshape(S, A, index.shape[1], A)
            n_state, leaving = pairs.sum((1, 3)), pairs.sum((2, 3))
        else:
            pairs = n.reshape(S, A, S, A)
            n_state = pairs.sum((1, 3)).gather(1, index) * (succ > 0).any(0)
            leaving = pairs.sum((2, 3))
        q = torch.xlogy(n_state.unsqueeze(0), succ).sum(-1).T + evidence
        return Statistics(float(counts.log_likelihood.sum()), q, leaving + last,
                          {"transitions": n_state,
                           "initial": counts.initial_counts.reshape(S, A).sum(-1)})

    def refit(self, stats: Statistics, *, learn_initial: bool = False) -> ActionEvidence:
        """With ``learn_initial``, the model with the normalised expected initial counts."""
        if not learn_initial:
            return self
        n0 = stats.initial_counts
        return share_evidence(ActionEvidence(self.env, self.observation, n0 / n0.sum(),
                                             use_actions=self.use_actions), self)

    # ------------------------------------------------------------------ Pyro program
    def _enum_posterior(self, demos: Demonstrations, table: Tensor) -> pgm.Posterior:
        """The chain's posterior by TraceEnum: gradients of the exact ``log p(y)`` with
        respect to zero tilts on the first hidden state, each transition and each step."""
        B, T, H = len(demos), int(demos.lengths.max()), self.n_hidden
        tilts = [torch.zeros(shape, dtype=torch.float64, requires_grad=True)
                 for shape in ((H,), (H, H), (T, B, H))]
        ll = pgm.enum.log_likelihood(self.pyro_model, demos, table, initial_tilt=tilts[0],
                                     transition_tilt=tilts[1], step_tilt=tilts[2],
                                     max_plate_nesting=1)
        if torch.isneginf(ll):
            self.log_likelihood(demos, table)  # raises ImpossibleData naming the trajectory
            raise ModelError("TraceEnum gives log-likelihood -inf, but the chain engine finds "
                             "the data possible: the enumeration underflowed; use "
                             "engine='chain'")
        n0, n, gamma = (g.clamp(min=0) for g in torch.autograd.grad(
            ll, tilts, allow_unused=True, materialize_grads=True))
        n = n * (self.chain_transitions_many(table[None])[0] > float("-inf"))
        return pgm.Posterior(ll.detach().reshape(1), gamma.transpose(0, 1), n, n0)

    def pyro_model(self, demos: Demonstrations, policy, *, initial_tilt: Tensor | None = None,
                   transition_tilt: Tensor | None = None,
                   step_tilt: Tensor | None = None) -> None:
        """Sites: states ``s_t`` and actions ``a_t`` at every step (enumerated), observations
        ``y_t ~ p(y | s_t, a_t)`` (masked where missing) and a factor ``log [a_t = a*_t]``
        where the action is known. Past a trajectory's length the state stays and the action
        is fixed. Tilts (zero: no change) are on ``h = s A + a``: ``initial_tilt`` (H,),
        ``transition_tilt`` (H, H) and ``step_tilt`` (T, B, H) on each step's hidden state."""
        self.check(demos)
        table = self.action_table(policy)
        data = Trajectories.of(demos, self.sensor)
        known = self.known_actions(demos)
        known = known[0] if len(demos) == 1 else known.T
        S, A = self.n_states, self.n_actions
        log_pi, log_t = table.log(), self.env.transitions.log()
        stay = torch.eye(S, dtype=torch.float64).log()
        fixed = torch.nn.functional.one_hot(torch.tensor(0), A).double().log()
        rows = torch.arange(len(demos)) if len(demos) > 1 else torch.tensor(0)
        with data.plate:
            s = pyro.sample("s_0", dist.Categorical(logits=self.initial.log()), infer=ENUM)
            a = pyro.sample("a_0", dist.Categorical(logits=log_pi[s]), infer=ENUM)
            if initial_tilt is not None:
                pyro.factor("tilt_h_0", initial_tilt[s * A + a])
            for t in pyro.markov(range(data.T)):
                if t > 0:
                    step = data.step(t)
                    s_next = pyro.sample(f"s_{t}", dist.Categorical(
                        logits=logits_or_fixed(step, log_t[a, s], stay[s])), infer=ENUM)
                    a_next = pyro.sample(f"a_{t}", dist.Categorical(
                        logits=logits_or_fixed(step, log_pi[s_next], fixed)), infer=ENUM)
                    if transition_tilt is not None:
                        pyro.factor(f"tilt_h_{t}", transition_tilt[s * A + a, s_next * A + a_next]
                                    * data.valid[t])
                    s, a = s_next, a_next
                observe(f"y_{t}", self.sensor.distribution(s, a), data.y[t], data.observed[t])
                hit = (known[t] < 0) | (a == known[t])
                pyro.factor(f"known_a_{t}", torch.where(hit, _ZERO, -_INF))
                if step_tilt is not None:
                    pyro.factor(f"tilt_y_{t}", step_tilt[t][rows, s * A + a] * data.valid[t])

    # ------------------------------------------------------------------ simulation
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """Draw states, actions (all of them: mask some with -1 to make them unknown) and
        observations ``y_t ~ p(y | s_t, a_t)``."""
        simulation_args(n_trajectories, length)
        probs = self.action_table(policy)
        index, succ = self.env.successor_table()
        gen = torch.Generator().manual_seed(seed if seed is not None else torch.seed())
        B, T = n_trajectories, length
        states = torch.empty(B, T, dtype=torch.long)
        actions = torch.empty_like(states)
        s = categorical(self.initial.expand(B, -1), gen)
        for t in range(T):
            states[:, t] = s
            actions[:, t] = a = categorical(probs[s], gen)
            if t + 1 < T:
                s = index[s, categorical(succ[a, s], gen)]
        obs = self.sensor.sample(states.reshape(-1), actions.reshape(-1), gen)
        obs = obs.reshape((B, T) + obs.shape[1:])
        return Demonstrations(list(obs), list(states), list(actions),
                              meta={"model": self.describe(), "seed": seed})

    # ------------------------------------------------------------------ description
    def describe(self) -> dict:
        return {"kind": "action_evidence", "environment": self.env.describe(),
                "observation": self.observation.describe(), "initial": self.initial.tolist(),
                "use_actions": self.use_actions}

    @classmethod
    def from_description(cls, description: dict) -> ActionEvidence:
        env, obs = parts_from_description(description)
        return cls(env, obs, description.get("initial"),
                   use_actions=description.get("use_actions", True))

    def __repr__(self) -> str:
        return (f"ActionEvidence({self.env!r}, {type(self.observation).__name__}, "
                f"S={self.n_states}, A={self.n_actions})")
