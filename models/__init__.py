"""Declared models: environments, observation models, policies, priors, the Figure 3.1
policy-recognition network and its variants (:mod:`models.variants`), any enumerated Pyro
program (:class:`PyroProgram`), with simulation and data."""

from . import priors, variants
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
from .pyro_program import PolicyTable, PyroProgram
from .recognition import PolicyRecognition, Potentials, model_from_description
from .variants import (
    ActionEvidence,
    ActionObservationModel,
    Dynamics,
    HeadingSensor,
    LearnedDynamics,
    MixturePolicy,
    SlipDynamics,
    SwitchingPolicy,
    TabularActionObservation,
)

__all__ = [
    "ActionEvidence", "ActionObservationModel", "Demonstrations", "Dynamics", "Environment",
    "ExactObservation", "GaussianObservation", "GridWorld", "HeadingSensor", "LearnedDynamics",
    "MixturePolicy", "NeighborNoise", "ObservationModel", "PolicyRecognition", "PolicyTable",
    "Potentials", "PyroProgram", "SlipDynamics", "SwitchingPolicy", "TabularActionObservation",
    "TabularObservation", "action_probabilities", "environment_from_description",
    "from_gymnasium", "is_deterministic", "model_from_description",
    "observation_from_description", "policy_transitions", "priors", "variants",
]
