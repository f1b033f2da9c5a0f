"""Variants of the Figure 3.1 network, each a short class on the product-chain mechanism."""

from .actions import ActionEvidence
from .dynamics import Dynamics, LearnedDynamics, SlipDynamics
from .mixture import MixturePolicy
from .product import ModeChain
from .sensors import ActionObservationModel, HeadingSensor, TabularActionObservation
from .spec import SPECS, from_spec
from .switching import SwitchingPolicy

__all__ = ["ActionEvidence", "ActionObservationModel", "Dynamics", "HeadingSensor",
           "LearnedDynamics", "MixturePolicy", "ModeChain", "SPECS", "SlipDynamics",
           "SwitchingPolicy", "TabularActionObservation", "from_spec"]
