"""Variants of the Figure 3.1 network, each a short class on the product-chain mechanism."""

from .actions import ActionEvidence
from .dynamics import Dynamics, LearnedDynamics, SlipDynamics
from .mixture import MixturePolicy
from .product import ModeChain
from .sensors import ActionObservationModel, HeadingSensor, TabularActionObservation
from .switching import SwitchingPolicy

__all__ = ["ActionEvidence", "ActionObservationModel", "Dynamics", "HeadingSensor",
           "LearnedDynamics", "MixturePolicy", "ModeChain", "SlipDynamics", "SwitchingPolicy",
           "TabularActionObservation"]
