"""Observation models p(y_t | s_t): the shaded nodes of the Figure 3.1 network.

Each model is a small class with four duties:

* ``log_likelihood(y)``: (B, T, S) ``log p(y_bt | s)`` from padded observations ``y``, 0 where
  an observation is missing (a missing observation has likelihood 1 under every state);
* ``distribution(states)``: the torch distribution of ``y`` given a tensor of states, for the
  Pyro program (batch shape = ``states.shape``);
* ``sample(states, generator)``: draws ``y`` for a 1-D tensor of states;
* ``describe()``: a JSON-able dict ``{"kind": ..., parameters}`` that
  :func:`observation_from_description` turns back into the model through the registry
  (:mod:`models.registry`): a class registered with ``register("observation", kind)`` and a
  ``from_description(description, env)`` classmethod round-trips like a built-in one.

Optional: ``check(y, trajectory)`` (the default checks the kind, the range ``0..n_symbols-1``
of discrete symbols when ``n_symbols`` is set and the finiteness of continuous rows) and, for
discrete models, ``n_symbols`` (Y; without it the fast engine uses dense evidence).

Discrete observations are int64 with ``-1`` for a missing one; continuous ones are (..., d)
float64 with a NaN row for a missing one. Padding uses the same marker.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod

import torch
from pyro.distributions import Categorical, Independent, Normal
from pyro.distributions import TorchDistribution as Distribution
from torch import Tensor

from pgm.checks import probability_table, real_number
from pgm.draws import categorical
from pgm.errors import ModelError

from .environments import Environment
from .registry import build, register

__all__ = ["ObservationModel", "TabularObservation", "ExactObservation", "NeighborNoise",
           "GaussianObservation", "observation_from_description"]


def _check_env(env, who: str) -> None:
    if not isinstance(env, Environment):
        raise ModelError(f"{who} needs an Environment (e.g. GridWorld(3, 3)) as its first "
                         f"argument, got {type(env).__name__} {env!r:.40}")


class ObservationModel(ABC):
    """Base class: ``p(y | s)`` for ``n_states`` hidden states."""

    #: True for integer observations (``-1`` = missing), False for real vectors (NaN = missing).
    discrete: bool = True
    n_states: int

    @abstractmethod
    def log_likelihood(self, y: Tensor) -> Tensor:
        """(B, T, S) log p(y[b, t] | s), 0 where missing; ``y`` is (B, T) or (B, T, d)."""

    @abstractmethod
    def distribution(self, states: Tensor) -> Distribution:
        """The distribution of one observation given ``states`` (any shape)."""

    @abstractmethod
    def sample(self, states: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """Observations for a 1-D tensor of states: (n,) int64 or (n, d) float64."""

    @abstractmethod
    def describe(self) -> dict:
        """A JSON-able description (see :func:`observation_from_description`)."""

    def missing(self, y: Tensor) -> Tensor:
        """(B, T) bool: where ``y`` holds the missing marker."""
        return y < 0 if self.discrete else torch.isnan(y).any(-1)

    def fill_missing(self, y: Tensor) -> Tensor:
        """``y`` with missing entries replaced by a valid placeholder (for masked Pyro sites)."""
        return y.clamp(min=0) if self.discrete else torch.nan_to_num(y, nan=0.0)

    def check(self, y: Tensor, trajectory: int) -> None:
        """Raise ModelError if one trajectory's observations (T,) or (T, d) are out of range.

        The default checks the kind: discrete observations are a 1-D integer sequence with
        values >= -1 (and < ``n_symbols`` when the model has it); continuous ones a (T, d)
        float array (d = ``dim`` when the model has it) whose rows are finite or all NaN.
        Override it to check more (a model's own range of values).
        """
        if self.discrete:
            if y.dim() != 1 or y.is_floating_point():
                raise ModelError(f"trajectory {trajectory}: discrete observations must be a "
                                 f"1-D integer sequence, got dtype {y.dtype} and shape "
                                 f"{tuple(y.shape)}")
            top = getattr(self, "n_symbols", None)
            bad = (y < -1) if top is None else (y < -1) | (y >= top)
            if bad.any():
                t = int(bad.nonzero()[0, 0])
                allowed = "negative" if top is None else f"outside 0..{top - 1}"
                raise ModelError(f"trajectory {trajectory}, time step {t}: observation "
                                 f"{int(y[t])} is {allowed} (use -1 for a missing one)")
            return
        dim = getattr(self, "dim", None)
        if y.dim() != 2 or not y.is_floating_point() or (dim is not None and y.shape[1] != dim):
            raise ModelError(f"trajectory {trajectory}: continuous observations must be a "
                             f"(T, {dim or 'd'}) float array, got shape {tuple(y.shape)}")
        nan = torch.isnan(y)
        bad = (nan.any(-1) & ~nan.all(-1)) | torch.isinf(y).any(-1)
        if bad.any():
            t = int(bad.nonzero()[0, 0])
            raise ModelError(f"trajectory {trajectory}, time step {t}: observation "
                             f"{y[t].tolist()} is infinite or partly NaN (a missing observation "
                             f"is a row of NaN)")

    def symbol_table(self, max_states: int) -> tuple[Tensor, Tensor] | None:
        """The states each observation symbol allows, for :class:`pgm.SparseEvidence`.

        Returns (index, values) (Y, K): ``values[y, k] = log p(y | s = index[y, k])`` over the
        states with p(y | s) > 0 (empty slots: -inf), or ``None`` for continuous observations,
        for a discrete model without ``n_symbols`` (Y, the number of symbols; the engine then
        uses dense evidence) or when some symbol allows more than ``max_states`` states. Built from
        :meth:`log_likelihood` in blocks of symbols (O(Y S) time, O(256 S) memory) and cached.
        """
        cache = self.__dict__.setdefault("_symbol_tables", {})
        if max_states not in cache:
            # a discrete model without n_symbols cannot list its symbols: dense evidence
            known = self.discrete and getattr(self, "n_symbols", None) is not None
            cache[max_states] = self._build_symbol_table(max_states) if known else None
        return cache[max_states]

    def _build_symbol_table(self, max_states: int) -> tuple[Tensor, Tensor] | None:
        blocks = []
        for start in range(0, self.n_symbols, 256):
            y = torch.arange(start, min(self.n_symbols, start + 256))
            block = self.log_likelihood(y[None])[0]  # (n, S)
            if int(torch.isfinite(block).sum(-1).max()) > max_states:
                return None
            blocks.append(block)
        K = max(1, max(int(torch.isfinite(b).sum(-1).max()) for b in blocks))
        tops = [b.topk(K, dim=-1) for b in blocks]
        return torch.cat([t.indices for t in tops]), torch.cat([t.values for t in tops])


@register("observation", "tabular")
class TabularObservation(ObservationModel):
    """Discrete observations from a table: ``p(y = k | s) = probs[s, k]``.

    Args:
        probs: (S, Y) array-like, non-negative rows summing to one.
    """

    discrete = True

    def __init__(self, probs):
        probs = probability_table(probs, "observation probs", ("state", "observation"),
                                  hint="Each row is p(y | s): normalise it.")
        self.probs = probs
        self.n_states, self.n_symbols = probs.shape
        self._log_probs_t = probs.log().T.contiguous()  # (Y, S)

    def log_likelihood(self, y: Tensor) -> Tensor:
        y = torch.as_tensor(y)
        table = self._log_probs_t[y.clamp(min=0)]
        return torch.where((y < 0)[..., None], torch.zeros((), dtype=table.dtype), table)

    def distribution(self, states: Tensor) -> Distribution:
        return Categorical(logits=self._log_probs_t.T[states])  # logits keep exact zeros

    def sample(self, states: Tensor, generator: torch.Generator | None = None) -> Tensor:
        return categorical(self.probs[states], generator)

    def describe(self) -> dict:
        return {"kind": "tabular", "probs": self.probs.tolist()}

    @classmethod
    def from_description(cls, description: dict, env: Environment) -> TabularObservation:
        return cls(_need(description, "probs"))


@register("observation", "exact")
class ExactObservation(TabularObservation):
    """The state itself is observed: ``y_t = s_t`` (a fully observed Markov chain)."""

    def __init__(self, env: Environment):
        _check_env(env, "ExactObservation")
        super().__init__(torch.eye(env.n_states, dtype=torch.float64))

    def describe(self) -> dict:
        return {"kind": "exact"}

    @classmethod
    def from_description(cls, description: dict, env: Environment) -> ExactObservation:
        return cls(env)


@register("observation", "neighbor_noise")
class NeighborNoise(ObservationModel):
    """The observed cell is the true one with probability ``p_correct``, else a uniformly chosen
    neighbour of it (``env.neighbors``); a state without neighbours is always observed exactly.

    Stored by neighbour lists (S, D), so large grids cost O(S D), not O(S^2); the dense
    (S, S) table :attr:`probs` is built on demand (for the Pyro program and small models).
    """

    discrete = True

    def __init__(self, env: Environment, p_correct: float):
        _check_env(env, "NeighborNoise")
        if env.neighbors is None:
            raise ModelError("NeighborNoise needs an environment with .neighbors (a spatial one, "
                             "such as GridWorld); use TabularObservation for others")
        p_correct = real_number(p_correct, "p_correct of the NeighborNoise observation model",
                                0.0, 1.0, hint="It is the probability of observing the true "
                                "cell.")
        S = env.n_states
        edges = torch.as_tensor(env.neighbors, dtype=torch.long).reshape(-1, 2)
        both = torch.cat([edges, edges.flip(-1)])  # directed (s, neighbour) pairs
        both = both[torch.argsort(both[:, 0] * S + both[:, 1])]
        degree = torch.bincount(both[:, 0], minlength=S)
        D = max(int(degree.max()) if len(degree) else 0, 1)
        slot = torch.arange(len(both)) - (torch.cumsum(degree, 0) - degree)[both[:, 0]]
        self.neighbor_index = torch.arange(S)[:, None].repeat(1, D)  # padding: the state itself
        self.neighbor_index[both[:, 0], slot] = both[:, 1]
        self.neighbor_mask = torch.arange(D)[None] < degree[:, None]  # (S, D)
        self.degree = degree
        self.p_correct = p_correct
        self.n_states = self.n_symbols = S
        #: p(y = s | s): p_correct, or 1 for a state without neighbours
        self.p_self = torch.where(degree > 0, torch.tensor(p_correct, dtype=torch.float64),
                                  torch.tensor(1.0, dtype=torch.float64))
        #: p(y = n | s) for each neighbour n of s
        self.p_neighbor = (1 - p_correct) / degree.clamp(min=1).double()

    @functools.cached_property
    def probs(self) -> Tensor:
        """The dense (S, S) table p(y | s) (built on first use)."""
        S = self.n_states
        table = torch.diag(self.p_self)
        rows = torch.arange(S)[:, None].expand_as(self.neighbor_index)[self.neighbor_mask]
        table[rows, self.neighbor_index[self.neighbor_mask]] += \
            self.p_neighbor[:, None].expand_as(self.neighbor_index)[self.neighbor_mask]
        return table

    def _build_symbol_table(self, max_states: int) -> tuple[Tensor, Tensor] | None:
        """(S, 1 + D) from the neighbour lists in O(S D): y is seen from y and its neighbours."""
        index = torch.cat([torch.arange(self.n_states)[:, None], self.neighbor_index], 1)
        near = torch.where(self.neighbor_mask, self.p_neighbor.log()[self.neighbor_index],
                           torch.tensor(-math.inf, dtype=torch.float64))
        values = torch.cat([self.p_self.log()[:, None], near], 1)
        if int(torch.isfinite(values).sum(-1).max()) > max_states:
            return None
        return index, values

    def log_likelihood(self, y: Tensor) -> Tensor:
        y = torch.as_tensor(y)
        missing = y < 0
        obs = y.clamp(min=0)
        out = torch.full(y.shape + (self.n_states,), -math.inf, dtype=torch.float64)
        out.scatter_(-1, obs[..., None], self.p_self.log()[obs][..., None])
        # y is a neighbour n of state s exactly when s is a neighbour of y
        near = self.neighbor_index[obs]  # (..., D) states s adjacent to y
        value = torch.where(self.neighbor_mask[obs], self.p_neighbor.log()[near],
                            torch.tensor(-math.inf, dtype=torch.float64))
        out.scatter_reduce_(-1, near, value, reduce="amax")
        return torch.where(missing[..., None], torch.zeros((), dtype=out.dtype), out)

    def distribution(self, states: Tensor) -> Distribution:
        return Categorical(logits=self.probs.log()[states])

    def sample(self, states: Tensor, generator: torch.Generator | None = None) -> Tensor:
        u = torch.rand(states.shape, dtype=torch.float64, generator=generator)
        stay = u < self.p_self[states]
        # reuse the same uniform for the neighbour choice: (u - p_self) / (1 - p_self)
        rest = ((u - self.p_self[states]) / (1 - self.p_self[states]).clamp(min=1e-300))
        pick = (rest * self.degree[states]).long().clamp(min=0)
        pick = torch.minimum(pick, (self.degree[states] - 1).clamp(min=0))
        moved = self.neighbor_index[states, pick]
        return torch.where(stay, states, moved)

    def describe(self) -> dict:
        return {"kind": "neighbor_noise", "p_correct": self.p_correct}

    @classmethod
    def from_description(cls, description: dict, env: Environment) -> NeighborNoise:
        return cls(env, _need(description, "p_correct"))


class _Normal(Normal):
    """Normal whose log density is ``-z**2 / 2 - log(scale) - log(2 pi) / 2`` with
    ``z = (value - loc) / scale``: torch's form ``(value - loc)**2 / (2 scale**2)`` is inf / inf
    = NaN for a scale above ~1e154 and an observation ~scale away (a typical sample)."""

    def log_prob(self, value: Tensor) -> Tensor:
        if self._validate_args:
            self._validate_sample(value)
        z = (value - self.loc) / self.scale
        return -0.5 * z**2 - self.scale.log() - 0.5 * math.log(2 * math.pi)


#: Smallest ``sigma`` of :class:`GaussianObservation`: below it, the log density
#: ``-(d / sigma)**2 / 2`` of states a distance d ~ 1 from an observation overflows float64 to
#: -inf, so the observation looks impossible under every state but the nearest.
SIGMA_MIN = 1e-150
#: Largest ``sigma``: above it, sampled observations ``coords + sigma * noise`` can overflow.
SIGMA_MAX = 1e300


@register("observation", "gaussian")
class GaussianObservation(ObservationModel):
    """Real observations in coordinate space: ``y_t ~ N(coords[s_t], sigma^2 I)``, y (d,).

    ``sigma`` is a real number in ``[SIGMA_MIN, SIGMA_MAX]`` (1e-150 to 1e300), the range
    over which log-likelihoods and samples stay finite.
    """

    discrete = False

    def __init__(self, env: Environment, sigma: float):
        _check_env(env, "GaussianObservation")
        if env.coords is None:
            raise ModelError("GaussianObservation needs an environment with .coords (S, d)")
        sigma = real_number(sigma, "sigma of the GaussianObservation model", SIGMA_MIN,
                            SIGMA_MAX, hint="It is the standard deviation of the observation "
                            "noise, in coordinate units.")
        self.coords = torch.as_tensor(env.coords, dtype=torch.float64)
        self.sigma = sigma
        self.n_states, self.dim = self.coords.shape

    def log_likelihood(self, y: Tensor) -> Tensor:
        y = torch.as_tensor(y, dtype=torch.float64)
        every_state = self.distribution(torch.arange(self.n_states))
        ll = every_state.log_prob(self.fill_missing(y).unsqueeze(-2))  # (B, T, S)
        return torch.where(self.missing(y)[..., None], torch.zeros((), dtype=ll.dtype), ll)

    def distribution(self, states: Tensor) -> Distribution:
        return Independent(_Normal(self.coords[states], self.sigma), 1)

    def sample(self, states: Tensor, generator: torch.Generator | None = None) -> Tensor:
        noise = torch.randn(states.shape + (self.dim,), dtype=torch.float64, generator=generator)
        return self.coords[states] + self.sigma * noise

    def describe(self) -> dict:
        return {"kind": "gaussian", "sigma": self.sigma}

    @classmethod
    def from_description(cls, description: dict, env: Environment) -> GaussianObservation:
        return cls(env, _need(description, "sigma"))


def _need(description: dict, key: str):
    """``description[key]``, or a ModelError naming the kind and the missing key."""
    if key not in description:
        raise ModelError(f"{description.get('kind')!r} observation description lacks the "
                         f"{key!r} key")
    return description[key]


def observation_from_description(description: dict, env: Environment) -> ObservationModel:
    """Rebuild an observation model from :meth:`ObservationModel.describe` and its environment:
    the class registered (``models.registry.register("observation", kind)``) under the
    description's kind builds it with ``from_description(description, env)``.

    Raises ModelError for a description that is not a dict, names an unregistered kind, lacks
    a key its kind needs, or holds a bad value (the model's constructor names it).
    """
    if not isinstance(description, dict):
        raise ModelError(f"an observation description must be a dict with a 'kind' key, got "
                         f"{description!r:.80}; use ObservationModel.describe() to make one")
    return build("observation", description, env)
