"""Graphs over states for the spatial priors: validated edge lists and coordinate graphs."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from pgm.checks import as_float64, real_number
from pgm.errors import ModelError

from .base import check_log_prob_bound

__all__ = ["coord_graph", "edge_list", "potts_graph"]


def edge_list(neighbors, weights) -> tuple[np.ndarray, np.ndarray]:
    """Validated (E, 2) int64 edges and (E,) float64 weights as numpy arrays."""
    if neighbors is None:
        raise ModelError("neighbors is None; pass an (E, 2) integer edge list between states, "
                         "e.g. env.neighbors of a GridWorld, or use from_coords")
    if isinstance(neighbors, Tensor):
        if neighbors.is_floating_point() or neighbors.is_complex() or \
                neighbors.dtype == torch.bool:
            raise ModelError(f"neighbors must be an (E, 2) integer edge list, got dtype "
                             f"{neighbors.dtype}")
        edges = neighbors.detach().cpu().numpy()
    else:
        try:
            edges = np.asarray(neighbors)
        except (TypeError, ValueError) as exc:  # ragged nested lists
            raise ModelError(f"neighbors must be an (E, 2) integer edge list ({exc})") from exc
    if edges.size == 0:
        edges = np.zeros((0, 2), dtype=np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        raise ModelError(f"neighbors must be an (E, 2) integer edge list, got shape "
                         f"{edges.shape} and dtype {edges.dtype}")
    edges = edges.astype(np.int64)
    if (edges < 0).any():
        k = int(np.flatnonzero((edges < 0).any(1))[0])
        raise ModelError(f"neighbors[{k}] = {tuple(edges[k].tolist())} holds a negative state "
                         f"index; states are numbered 0..S-1")
    loop = edges[:, 0] == edges[:, 1]
    if loop.any():
        k = int(np.flatnonzero(loop)[0])
        raise ModelError(f"neighbors[{k}] = {tuple(edges[k].tolist())} is a self-loop; an edge "
                         f"must join two different states")
    if weights is None:
        w = np.ones(len(edges))
    else:
        w = as_float64(weights, "weights").numpy()
    if w.shape != (len(edges),) or not np.isfinite(w).all() or (w < 0).any():
        raise ModelError(f"weights must be {len(edges)} finite non-negative numbers, one per "
                         f"edge, got shape {w.shape}")
    return edges, w


def potts_graph(neighbors, weights, beta) -> tuple[np.ndarray, np.ndarray, float]:
    """Validated edges and weights (as :func:`edge_list`) and the Potts coupling ``beta >= 0``
    as a float, with ``beta * sum(weights)``, the largest Potts ``log p``, within
    :data:`~models.priors.base.MAX_LOG_PROB`."""
    edges, w = edge_list(neighbors, weights)
    beta = real_number(beta, "beta", 0, hint="It is the Potts coupling strength (0: none).")
    total = float(torch.as_tensor(w).sum())  # torch sums overflow to inf without a warning
    check_log_prob_bound(beta * total, f"beta * sum(weights) = {beta:g} * {total:g}",
                         "use a smaller beta or smaller weights")
    return edges, w, beta


def coord_graph(coords, length_scale: float, radius: float):
    """Edges between states within ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
    coords = as_float64(coords, "coords")
    if coords.dim() != 2 or len(coords) == 0:
        raise ModelError(f"coords must be an (S, d) array of state coordinates, got shape "
                         f"{tuple(coords.shape)}")
    if not (math.isfinite(length_scale) and length_scale > 0):
        raise ModelError(f"length_scale must be a finite number > 0, got {length_scale}")
    if not (math.isfinite(radius) and radius > 0):
        raise ModelError(f"radius must be a finite number > 0, got {radius}")
    dist = torch.cdist(coords, coords)
    i, j = torch.triu_indices(len(coords), len(coords), offset=1)
    near = dist[i, j] <= radius
    edges = torch.stack([i[near], j[near]], -1)
    weights = torch.exp(-dist[i, j][near] ** 2 / (2 * length_scale**2))
    return edges, weights

