"""The policy-recognition model: the Bayesian network of Figure 3.1, declared once.

    s_1 ~ p1,   a_t ~ pi[s_t, :] (a_t = pi[s_t] when deterministic),
    s_{t+1} ~ T[a_t, s_t, :],   y_t ~ p(y | s_t)

    p(s, y | pi) = p1(s_1) prod_{t<T} P_pi[s_t, s_{t+1}] prod_t p(y_t | s_t),
    P_pi[s, s'] = sum_a pi[s, a] T[a, s, s'].

One declaration yields two exact engines that agree to float64 precision:

* :meth:`PolicyRecognition.pyro_model`, a Pyro program with enumerated states and actions
  (inference through :mod:`pgm.enum`; drawn by :mod:`pgm.render`);
* :meth:`PolicyRecognition.potentials`, the chain potentials of the marginal state chain
  (actions summed out) for the fast engine :func:`pgm.forward_backward`.
"""

from __future__ import annotations

import contextlib
from typing import NamedTuple

import pyro
import pyro.distributions as dist
import torch
from torch import Tensor

import pgm
from pgm.checks import probability_table
from pgm.draws import categorical
from pgm.errors import ModelError

from .chains import ChainModel
from .demonstrations import Demonstrations
from .environments import Environment, environment_from_description
from .observations import ObservationModel, observation_from_description
from .policies import action_probabilities, policy_successor_probs, policy_transitions
from .protocol import Statistics, simulation_size
from .registry import build, register
from .sites import observe

__all__ = ["Potentials", "PolicyRecognition", "model_from_description"]

_ENUM = {"enumerate": "parallel"}
#: The engine's representation rules (:mod:`pgm.select`), kept here as aliases.
SPARSE_MIN_STATES = pgm.select.SPARSE_MIN_STATES
SPARSE_RATIO = pgm.select.SPARSE_RATIO
SPARSE_EVIDENCE_DIVISOR = pgm.select.SPARSE_EVIDENCE_DIVISOR


class Potentials(NamedTuple):
    """Chain potentials for :func:`pgm.forward_backward` (unpack with ``*``)."""

    log_init: Tensor  # (S,)
    log_trans: Tensor | pgm.RowSparse  # (S, S), or row-sparse on the successor table
    log_obs: Tensor  # (B, T, S)
    lengths: Tensor  # (B,)


@register("model", "policy_recognition")
class PolicyRecognition(ChainModel):
    """Hidden states, policy-driven actions and noisy observations in a known environment.

    Args:
        env: the :class:`~models.Environment` (transitions ``T[a, s, s']``).
        observation: an :class:`~models.observations.ObservationModel` over ``env``'s states.
        initial: (S,) probabilities of the first state; default uniform.
    """

    def __init__(self, env: Environment, observation: ObservationModel, initial=None):
        if not isinstance(env, Environment):
            raise ModelError(f"env must be an Environment (e.g. GridWorld), got "
                             f"{type(env).__name__}")
        if not isinstance(observation, ObservationModel):
            raise ModelError(f"observation must be an ObservationModel (TabularObservation, "
                             f"ExactObservation, NeighborNoise or GaussianObservation), got "
                             f"{type(observation).__name__}")
        if observation.n_states != env.n_states:
            raise ModelError(f"the observation model has {observation.n_states} states but the "
                             f"environment has {env.n_states}")
        S = env.n_states
        if initial is None:
            initial = torch.full((S,), 1.0 / S, dtype=torch.float64)
        initial = probability_table(initial, "initial", ("state",))
        if initial.shape != (S,):
            raise ModelError(f"initial must be an ({S},) probability vector, got shape "
                             f"{tuple(initial.shape)}")
        self.env = env
        self.observation = observation
        self.initial = initial

    @property
    def n_states(self) -> int:
        return self.env.n_states

    @property
    def n_actions(self) -> int:
        return self.env.n_actions

    def with_initial(self, initial) -> PolicyRecognition:
        """The same model with another initial distribution (S,) (sharing the evidence cache)."""
        model = PolicyRecognition(self.env, self.observation, initial)
        model.__dict__["_evidence"] = self._evidence_cache()
        return model

    def action_probabilities(self, policy) -> Tensor:
        """(S, A) ``p(a | s)`` of a deterministic (S,) or stochastic (S, A) policy."""
        return action_probabilities(policy, self.n_states, self.n_actions)

    @property
    def sparse(self) -> bool:
        """Whether the fast engine runs on the successor table (row-sparse transitions).

        It pays when states have few successors compared with the state count
        (:func:`pgm.choose_transitions`).
        """
        return pgm.choose_transitions(self.n_states, self.env.max_successors) == "row_sparse"

    def chain_log_transitions(self, policy) -> Tensor | pgm.RowSparse:
        """log P_pi for the fast engine: dense (S, S), or a :class:`pgm.RowSparse` on the
        environment's successor table when :attr:`sparse`."""
        return self.chain_transitions(self.action_probabilities(policy))

    def transition_matrix(self, policy) -> Tensor:
        """(S, S) state chain ``P_pi[s, s'] = sum_a pi[s, a] T[a, s, s']``."""
        return policy_transitions(self.env.transitions, self.action_probabilities(policy))

    # ------------------------------------------------------------------ data
    def check(self, demos: Demonstrations) -> None:
        """Raise ModelError if the demonstrations do not fit this observation model."""
        if not isinstance(demos, Demonstrations):
            raise ModelError(f"expected Demonstrations, got {type(demos).__name__}")
        if demos.discrete != self.observation.discrete:
            kind = "discrete (int)" if self.observation.discrete else "continuous (float)"
            raise ModelError(f"the observation model expects {kind} observations; the "
                             f"demonstrations hold the other kind")
        for b, y in enumerate(demos.observations):
            self.observation.check(y, b)

    def observation_log_likelihood(self, demos: Demonstrations) -> Tensor:
        """(B, T, S) ``log p(y_bt | s)`` of padded observations, 0 where missing or padding."""
        self.check(demos)
        return self.observation.log_likelihood(demos.padded())

    def sparse_evidence(self, demos: Demonstrations) -> pgm.SparseEvidence | None:
        """The observation log-likelihoods as :class:`pgm.SparseEvidence` (the padded symbols
        and the states each symbol allows) when the observation model is discrete and no symbol
        allows more than S / 8 states (:func:`pgm.choose_evidence`); ``None`` otherwise (use
        observation_log_likelihood)."""
        self.check(demos)
        return pgm.choose_evidence(self.n_states, self.observation.symbol_table, demos.padded())

    def potentials(self, demos: Demonstrations, policy) -> Potentials:
        """Chain potentials of the marginal state chain under ``policy``."""
        log_trans = self.chain_log_transitions(policy)
        return Potentials(self.initial.log(), log_trans, self.observation_log_likelihood(demos),
                          demos.lengths)

    # ------------------------------------------------------------------ the hidden chain
    initial_depends_on_policy = False

    @property
    def n_hidden(self) -> int:
        return self.n_states

    def chain_evidence(self, demos: Demonstrations) -> Tensor:
        return self.observation_log_likelihood(demos)

    def sparse_chain_evidence(self, demos: Demonstrations) -> pgm.SparseEvidence | None:
        return self.sparse_evidence(demos)

    def chain_initial(self, table: Tensor) -> Tensor:
        return self.initial.log()

    def chain_transitions(self, table: Tensor) -> Tensor | pgm.RowSparse:
        if self.sparse:
            index, succ = self.env.successor_table()
            return pgm.RowSparse(index, policy_successor_probs(succ, table).log())
        return policy_transitions(self.env.transitions, table).log()

    def chain_transitions_many(self, tables: Tensor) -> Tensor:
        return torch.einsum("nsa,asj->nsj", tables, self.env.transitions).log()

    def project(self, counts: pgm.Counts, table: Tensor) -> Statistics:
        """Statistics from the chain's counts: ``N`` (S, K) on the successor table,
        ``Q[s, a] = sum_k N[s, k] log T[a, s, k]`` and the expected action counts
        ``C[s, a] = table[s, a] sum_k T[a, s, k] N[s, k] / T_table[s, k]``."""
        index, succ = self.env.successor_table()
        n = counts.transition_counts
        n = n.values if isinstance(n, pgm.RowSparse) else \
            n.gather(1, index) * (succ > 0).any(0)  # padding slots count nothing
        t_w = policy_successor_probs(succ, table)  # (S, K)
        ratio = torch.where(t_w > 0, n / t_w, torch.zeros_like(n))
        action_counts = table * torch.einsum("ask,sk->sa", succ, ratio)
        q = torch.xlogy(n.unsqueeze(0), succ).sum(-1).T
        return Statistics(float(counts.log_likelihood.sum()), q, action_counts,
                          {"transitions": n, "initial": counts.initial_counts})

    def refit(self, stats: Statistics, *, learn_initial: bool = False) -> PolicyRecognition:
        """With ``learn_initial``, the model whose initial distribution is the normalised
        expected initial counts; else ``self``."""
        if not learn_initial:
            return self
        n0 = stats.initial_counts
        return self.with_initial(n0 / n0.sum())

    def posterior(self, demos: Demonstrations, policy) -> pgm.Posterior:
        """Exact state posterior under ``policy`` by the fast engine."""
        return pgm.forward_backward(*self.potentials(demos, policy))

    # ------------------------------------------------------------------ Pyro program
    def pyro_model(self, demos: Demonstrations, policy, *, initial_tilt: Tensor | None = None,
                   transition_tilt: Tensor | None = None,
                   action_tilt: Tensor | None = None) -> None:
        """The Figure 3.1 network as a Pyro program over a plate of trajectories.

        Sites: ``s_t`` (enumerated states, (B,)), ``a_t`` for t < T_b - 1 (enumerated actions),
        ``y_t`` (observed; masked where missing). Past a trajectory's length the state stays put
        with probability one and the action is fixed, so padding contributes factor 1.

        The optional tilts add log potentials ``initial_tilt[s_1]`` (S,),
        ``transition_tilt[s_t, s_{t+1}]`` (S, S) and ``action_tilt[s_t, a_t]`` (S, A); at zero they
        leave the model unchanged, and the gradient of :func:`pgm.enum.log_likelihood` with
        respect to them is the expected initial, transition and state-action counts (the
        E-step of EM on this path).

        A single trajectory is declared without the plate (Pyro cannot contract marginals over a
        plate of size one, pyro-ppl/pyro#3102), so its sites are unbatched scalars.

        ``policy`` may be a (S, A) tensor that requires grad (e.g. a ``pi`` site drawn from a
        Dirichlet in an enclosing program): it is validated on a detached copy and used as
        is, so that NUTS and SVI can differentiate through the program.
        """
        self.check(demos)
        probs = self.action_probabilities(policy)
        if isinstance(policy, Tensor) and policy.requires_grad:  # a differentiable table (NUTS,
            probs = policy.to(torch.float64)  # SVI): validated above, used with its graph
        y, observed, valid, plate = self._time_major(demos)
        T = valid.shape[0]
        # log-probabilities as logits: Categorical(probs=...) would clamp exact zeros to 1e-16
        log_probs, log_trans = probs.log(), self.env.transitions.log()
        log_stay = torch.eye(self.n_states, dtype=torch.float64).log()
        log_fixed = torch.nn.functional.one_hot(torch.tensor(0), self.n_actions).double().log()
        with plate:
            s = pyro.sample("s_0", dist.Categorical(logits=self.initial.log()), infer=_ENUM)
            if initial_tilt is not None:
                pyro.factor("tilt_s_0", initial_tilt[s])
            self._observe(0, s, y, observed)
            for t in pyro.markov(range(1, T)):
                step = valid[t, ..., None]  # a_{t-1} and s_t exist
                a = pyro.sample(f"a_{t - 1}",
                                dist.Categorical(logits=torch.where(step, log_probs[s], log_fixed)),
                                infer=_ENUM)
                if action_tilt is not None:
                    pyro.factor(f"tilt_a_{t - 1}", action_tilt[s, a] * valid[t])
                s_next = pyro.sample(f"s_{t}",
                                     dist.Categorical(
                                         logits=torch.where(step, log_trans[a, s], log_stay[s])),
                                     infer=_ENUM)
                if transition_tilt is not None:
                    pyro.factor(f"tilt_s_{t}", transition_tilt[s, s_next] * valid[t])
                self._observe(t, s_next, y, observed)
                s = s_next

    def _time_major(self, demos: Demonstrations):
        """Observations (T, B, ...), observed and valid masks (T, B) and the trajectory plate;
        a single trajectory unbatched ((T, ...), (T,), no plate: pyro-ppl/pyro#3102)."""
        y = demos.padded()
        observed = ~self.observation.missing(y)
        y = self.observation.fill_missing(y)
        B, T = y.shape[:2]
        valid = torch.arange(T) < demos.lengths[:, None]  # (B, T): s_t exists
        if B == 1:
            return y[0], observed[0], valid[0], contextlib.nullcontext()
        return (y.transpose(0, 1), observed.T, valid.T,  # time first
                pyro.plate("trajectories", B, dim=-1))

    @staticmethod
    def stack_states(sites: dict[str, Tensor], demos: Demonstrations) -> Tensor:
        """Stack the ``s_t`` entries of a :mod:`pgm.enum` result to (B, T, ...) and blank padding.

        Marginals (B, T, S) get zeros past each length; state values (B, T) get -1.
        """
        states = pgm.enum.stack_sites(sites, "s", batched=len(demos) > 1)
        valid = torch.arange(states.shape[1]) < demos.lengths[:, None]
        if states.is_floating_point():
            return states * valid[..., None]
        return torch.where(valid, states, torch.full_like(states, -1))

    def _observe(self, t: int, s: Tensor, y: Tensor, observed: Tensor) -> None:
        observe(f"y_{t}", self.observation.distribution(s), y[t], observed[t])

    # ------------------------------------------------------------------ simulation
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """Draw trajectories from the model: states, actions and observations.

        Returns Demonstrations with ``states`` and ``actions`` (the last action of each
        trajectory is drawn too; it carries no information) and this model's description in
        ``meta["model"]``, so the data can be fitted from the file alone.
        """
        B, T, drawn = simulation_size(n_trajectories, length, seed)
        probs = self.action_probabilities(policy)
        index, succ = self.env.successor_table()
        gen = torch.Generator()
        gen.manual_seed(drawn)
        states = torch.empty(B, T, dtype=torch.long)
        actions = torch.empty(B, T, dtype=torch.long)
        s = categorical(self.initial.expand(B, -1), gen)
        for t in range(T):
            states[:, t] = s
            a = categorical(probs[s], gen)
            actions[:, t] = a
            if t + 1 < T:
                slot = categorical(succ[a, s], gen)
                s = index[s, slot]
        obs = self.observation.sample(states.reshape(-1), gen)
        obs = obs.reshape((B, T) + obs.shape[1:])
        return Demonstrations(list(obs), list(states), list(actions),
                              meta={"model": self.describe(), "seed": drawn})

    # ------------------------------------------------------------------ description
    def describe(self) -> dict:
        """A JSON-able description; :func:`model_from_description` rebuilds the model."""
        return {"kind": "policy_recognition", "environment": self.env.describe(),
                "observation": self.observation.describe(), "initial": self.initial.tolist()}

    @classmethod
    def from_description(cls, description: dict) -> PolicyRecognition:
        """The model of :meth:`describe` (ModelError naming a missing or bad part)."""
        for key in ("environment", "observation"):
            if key not in description:
                raise ModelError(f"incomplete model description: missing the {key!r} key")
        env = environment_from_description(description["environment"])
        obs = observation_from_description(description["observation"], env)
        return cls(env, obs, description.get("initial"))

    def __repr__(self) -> str:
        return (f"PolicyRecognition({self.env!r}, {type(self.observation).__name__}, "
                f"S={self.n_states}, A={self.n_actions})")


def model_from_description(description: dict):
    """Rebuild a model from its ``describe()``: the registered model kind it names
    (``"policy_recognition"`` when it names none, as in files written before kinds)."""
    if not isinstance(description, dict):
        raise ModelError(f"a model description must be a dict, got {description!r:.80}; use "
                         f"model.describe() to make one")
    return build("model", {"kind": "policy_recognition", **description})
