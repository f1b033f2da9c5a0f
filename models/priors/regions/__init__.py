"""Regions (clustered) priors: states grouped into spatial regions that share one action.

A region is a "local controller": every state in it takes the region's action, up to
exceptions. The region labels ``z`` are latent variables fitted jointly with the policy by
MAP-EM (the prior's latent-state protocol of :class:`~models.priors.base.Prior`).
"""

from .crp import RegionsCRP
from .helpers import RegionState
from .model import Regions

__all__ = ["RegionState", "Regions", "RegionsCRP"]
