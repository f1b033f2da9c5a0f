"""Action-dependent observation models ``p(y_t | s_t, a_t)``: sensors that see what was done.

An :class:`ActionObservationModel` has the duties of an
:class:`~models.observations.ObservationModel` with the action beside the state:

* ``log_likelihood(y)``: (B, T, S, A) ``log p(y_bt | s, a)``, 0 where ``y`` is missing;
* ``distribution(states, actions)``: the distribution of ``y`` (batch shape: the broadcast of
  the two), for the Pyro program;
* ``sample(states, actions, generator)``: draws for 1-D tensors of states and actions;
* ``describe()`` / ``from_description(description, env)`` (registered kinds round-trip);
* ``check(y, trajectory)`` and ``depends_on_action(y)`` (B, T): where an observation carries
  evidence about the action (default: where it is not missing).

:class:`TabularActionObservation` is any table ``probs[s, a, y]``; :class:`HeadingSensor` is a
position reading together with a noisy reading of the action taken (the heading), one symbol
``y = position * A + heading``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from pyro.distributions import Categorical
from torch import Tensor

from pgm.checks import probability_table, real_number
from pgm.draws import categorical
from pgm.errors import ModelError

from ..observations import ObservationModel, TabularObservation, observation_from_description
from ..registry import register

__all__ = ["ActionObservationModel", "HeadingSensor", "StateSensor", "TabularActionObservation"]


class ActionObservationModel(ABC):
    """Base class: ``p(y | s, a)`` for ``n_states`` states and ``n_actions`` actions."""

    discrete: bool = True
    n_states: int
    n_actions: int

    @abstractmethod
    def log_likelihood(self, y: Tensor) -> Tensor:
        """(B, T, S, A) log p(y[b, t] | s, a), 0 where missing."""

    @abstractmethod
    def distribution(self, states: Tensor, actions: Tensor):
        """The distribution of one observation given ``states`` and ``actions``."""

    @abstractmethod
    def sample(self, states: Tensor, actions: Tensor,
               generator: torch.Generator | None = None) -> Tensor:
        """Observations for 1-D tensors of states and actions."""

    @abstractmethod
    def describe(self) -> dict:
        """A JSON-able description (a registered ``"observation"`` kind)."""

    missing = ObservationModel.missing
    fill_missing = ObservationModel.fill_missing

    def check(self, y: Tensor, trajectory: int) -> None:
        """Raise ModelError if one trajectory's observations are out of range."""
        ObservationModel.check(self, y, trajectory)

    def depends_on_action(self, y: Tensor) -> Tensor:
        """(B, T) bool: where the observation carries evidence about the action."""
        return ~self.missing(y)


class StateSensor(ActionObservationModel):
    """A state observation model ``p(y | s)`` read as ``p(y | s, a)`` (the action unseen)."""

    def __init__(self, observation: ObservationModel, n_actions: int):
        self.observation, self.n_actions = observation, n_actions
        self.n_states, self.discrete = observation.n_states, observation.discrete

    def log_likelihood(self, y: Tensor) -> Tensor:
        ll = self.observation.log_likelihood(y)
        return ll[..., None].expand(*ll.shape, self.n_actions)

    def distribution(self, states: Tensor, actions: Tensor):
        return self.observation.distribution(states)

    def sample(self, states, actions, generator=None) -> Tensor:
        return self.observation.sample(states, generator)

    def check(self, y: Tensor, trajectory: int) -> None:
        self.observation.check(y, trajectory)

    def depends_on_action(self, y: Tensor) -> Tensor:
        return torch.zeros(self.missing(y).shape, dtype=torch.bool)

    def describe(self) -> dict:
        return self.observation.describe()


@register("observation", "tabular_action")
class TabularActionObservation(ActionObservationModel):
    """Discrete observations from a table: ``p(y = k | s, a) = probs[s, a, k]``.

    Args:
        probs: (S, A, Y) array-like, non-negative, each ``probs[s, a]`` summing to one.
    """

    def __init__(self, probs):
        probs = probability_table(probs, "action observation probs",
                                  ("state", "action", "observation"))
        if probs.dim() != 3:
            raise ModelError(f"action observation probs must be (S, A, Y), got shape "
                             f"{tuple(probs.shape)}")
        self.probs = probs
        self.n_states, self.n_actions, self.n_symbols = probs.shape
        self._log_t = probs.log().permute(2, 0, 1).contiguous()  # (Y, S, A)

    def log_likelihood(self, y: Tensor) -> Tensor:
        y = torch.as_tensor(y)
        table = self._log_t[y.clamp(min=0)]
        return torch.where((y < 0)[..., None, None], torch.zeros((), dtype=table.dtype), table)

    def distribution(self, states: Tensor, actions: Tensor):
        return Categorical(logits=self.probs.log()[states, actions])

    def sample(self, states, actions, generator=None) -> Tensor:
        return categorical(self.probs[states, actions], generator)

    def check(self, y: Tensor, trajectory: int) -> None:
        TabularObservation.check(self, y, trajectory)

    def describe(self) -> dict:
        return {"kind": "tabular_action", "probs": self.probs.tolist()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> TabularActionObservation:
        if "probs" not in description:
            raise ModelError("'tabular_action' observation description lacks the 'probs' key")
        return cls(description["probs"])


@register("observation", "heading")
class HeadingSensor(TabularActionObservation):
    """A position reading and a heading reading in one symbol ``y = position * A + heading``.

    ``p(y | s, a) = p_position(position | s) p(heading | a)`` with the heading correct with
    probability ``p_correct`` and otherwise one of the other actions uniformly; ``-1`` is a
    missing observation (both parts). :meth:`symbols` and :meth:`split` convert.

    Args:
        env: the environment (its action count A).
        position: a discrete :class:`~models.observations.ObservationModel` of the state with
            ``n_symbols`` (e.g. ``NeighborNoise``, ``ExactObservation``).
        p_correct: probability that the heading reads the action taken.
    """

    def __init__(self, env, position: ObservationModel, p_correct: float):
        if not isinstance(position, ObservationModel) or not position.discrete \
                or getattr(position, "n_symbols", None) is None:
            raise ModelError(f"HeadingSensor needs a discrete ObservationModel with n_symbols "
                             f"for the position, got {type(position).__name__}")
        A = env.n_actions
        p = real_number(p_correct, "p_correct of the HeadingSensor", 0.0, 1.0)
        if A < 2 and p < 1:
            raise ModelError("HeadingSensor with one action needs p_correct = 1")
        where = position.log_likelihood(torch.arange(position.n_symbols)[None])[0].exp().T
        heading = torch.full((A, A), (1 - p) / max(A - 1, 1), dtype=torch.float64)
        heading.fill_diagonal_(p)
        probs = where[:, None, :, None] * heading[None, :, None, :]  # (S, A, Y_pos, A)
        super().__init__(probs.reshape(where.shape[0], A, -1))
        self.position, self.p_correct = position, p

    def symbols(self, position: Tensor, heading: Tensor) -> Tensor:
        """The observation symbols of position readings and headings (-1 where either is)."""
        position, heading = torch.as_tensor(position), torch.as_tensor(heading)
        return torch.where((position < 0) | (heading < 0), -1, position * self.n_actions + heading)

    def split(self, y: Tensor) -> tuple[Tensor, Tensor]:
        """(position readings, headings) of symbols ``y`` (-1 where missing)."""
        y = torch.as_tensor(y)
        return (torch.where(y < 0, -1, y // self.n_actions),
                torch.where(y < 0, -1, y % self.n_actions))

    def describe(self) -> dict:
        return {"kind": "heading", "position": self.position.describe(),
                "p_correct": self.p_correct}

    @classmethod
    def from_description(cls, description: dict, env=None) -> HeadingSensor:
        for key in ("position", "p_correct"):
            if key not in description:
                raise ModelError(f"'heading' observation description lacks the {key!r} key")
        return cls(env, observation_from_description(description["position"], env),
                   description["p_correct"])
