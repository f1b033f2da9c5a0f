"""Variants of the Figure 3.1 network, each a short class on the product-chain mechanism."""

from .mixture import MixturePolicy
from .product import ModeChain
from .switching import SwitchingPolicy

__all__ = ["MixturePolicy", "ModeChain", "SwitchingPolicy"]
