"""Declared models: environments, observation models, policies, priors and the Figure 3.1
policy-recognition network with its simulation and data."""

from . import priors
from .demonstrations import Demonstrations
from .environments import Environment, GridWorld, environment_from_description, from_gymnasium
from .observations import (
    ExactObservation,
    GaussianObservation,
    NeighborNoise,
    ObservationModel,
    TabularObservation,
    observation_from_description,
)
from .policies import action_probabilities, is_deterministic, policy_transitions
from .recognition import PolicyRecognition, Potentials, model_from_description

__all__ = [
    "Demonstrations", "Environment", "ExactObservation", "GaussianObservation", "GridWorld",
    "NeighborNoise", "ObservationModel", "PolicyRecognition", "Potentials", "TabularObservation",
    "action_probabilities", "environment_from_description", "from_gymnasium", "is_deterministic",
    "model_from_description", "observation_from_description", "policy_transitions", "priors",
]
