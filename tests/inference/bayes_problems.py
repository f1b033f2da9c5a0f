"""Tiny problems with exact answers, shared by the Bayesian inference tests."""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import roots_jacobi

import models


def grid(seed=0, B=3, T=8, slip=0.1, p=0.8, shape=(2, 3)):
    env = models.GridWorld(*shape, slip=slip)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, p))
    truth = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(seed))
    return env, model, model.simulate(truth, B, T, seed=seed + 1)


def beta_nodes(a: float, b: float, n: int):
    """Nodes and normalised weights of Gauss-Jacobi quadrature for Beta(a, b) on [0, 1]."""
    t, w = roots_jacobi(n, b - 1, a - 1)  # weight (1 - t)^(b-1) (1 + t)^(a-1)
    return (t + 1) / 2, w / w.sum()


def quadrature(model, demos, alpha, n=40):
    """Exact posterior mean (S, A) and log evidence for A = 2 by tensor-product quadrature."""
    S = alpha.shape[0]
    grids = [beta_nodes(float(alpha[s, 0]), float(alpha[s, 1]), n) for s in range(S)]
    x = np.stack(np.meshgrid(*[g[0] for g in grids], indexing="ij"), -1).reshape(-1, S)
    w = np.prod(np.stack(np.meshgrid(*[g[1] for g in grids], indexing="ij"), -1).reshape(-1, S), 1)
    tables = torch.from_numpy(np.stack([x, 1 - x], -1))
    ll = np.concatenate([model.score(demos, tables[i:i + 4096]).sum(-1).numpy()
                         for i in range(0, len(tables), 4096)])
    lw = ll + np.log(w)
    log_ev = np.logaddexp.reduce(lw)
    post = np.exp(lw - log_ev)
    return torch.from_numpy(np.einsum("n,nsa->sa", post, tables.numpy())), float(log_ev)


def two_action_chain(S: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    T = torch.rand(2, S, S, generator=g, dtype=torch.float64) + 0.05
    T[0, :, 0] += 2.0  # action 0 tends to state 0, action 1 elsewhere
    T[1, :, 1:] += 1.0
    T /= T.sum(-1, keepdim=True)
    obs = torch.rand(S, 3, generator=g, dtype=torch.float64) + 0.1
    obs[torch.arange(S), torch.arange(S) % 3] += 1.5
    env = models.Environment(T)
    return models.PolicyRecognition(env, models.TabularObservation(obs / obs.sum(-1, keepdim=True)))
