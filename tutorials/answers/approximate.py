"""Exercises of tutorial 15, approximate inference (checked by enumeration)."""

from __future__ import annotations

import itertools

import numpy as np
import torch

import inference
import models
from models.planning import shortest_path_policy

from . import close, exercise

GRID = models.GridWorld(2, 3)  # a small field with a loop: 4^6 labellings
EDGES = GRID.neighbors.numpy()
K = 4
LABELS = np.array(list(itertools.product(range(K), repeat=GRID.n_states)))
NEIGHBOURS = [[int(b) for a, b in EDGES if a == i] + [int(a) for a, b in EDGES if b == i]
              for i in range(GRID.n_states)]


def _log_weights(U, beta):
    agree = (LABELS[:, EDGES[:, 0]] == LABELS[:, EDGES[:, 1]]).sum(1)
    return U[np.arange(len(U)), LABELS].sum(1) + beta * agree


def _elbo_by_enumeration(U, beta, q) -> float:
    """log Z - KL(q || p), by enumerating every labelling."""
    log_w = _log_weights(U, beta)
    log_Z = np.logaddexp.reduce(log_w)
    log_q = np.log(q[np.arange(len(U)), LABELS]).sum(1)
    return float(log_Z - (np.exp(log_q) * (log_q - (log_w - log_Z))).sum())


def _field(seed: int):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1, (GRID.n_states, K)), float(rng.uniform(0.2, 1.5))


def _verify_1(update) -> None:
    assert callable(update), "the answer is a function mf_update(U, q, neighbours, beta, i)"
    for seed in range(3):
        U, beta = _field(seed)
        q = np.full(U.shape, 1.0 / K)
        for _ in range(200):
            for i in range(len(U)):
                q[i] = np.asarray(update(U, q.copy(), NEIGHBOURS, beta, i), dtype=float)
        for i in range(len(U)):
            logit = U[i] + beta * q[NEIGHBOURS[i]].sum(0)
            fixed = np.exp(logit - np.logaddexp.reduce(logit))
            assert np.allclose(q[i], fixed, atol=1e-8), (
                f"state {i}: q_i = {q[i].round(3)} is not exp(U_i + beta sum_j q_j) normalised")
        log_Z = np.logaddexp.reduce(_log_weights(U, beta))
        assert _elbo_by_enumeration(U, beta, q) <= log_Z + 1e-9


def _solution_update(U, q, neighbours, beta, i):
    logit = U[i] + beta * q[neighbours[i]].sum(0)
    return np.exp(logit - np.logaddexp.reduce(logit))


def _forgets_the_coupling(U, q, neighbours, beta, i):
    return np.exp(U[i] - np.logaddexp.reduce(U[i]))


def _verify_2(elbo) -> None:
    assert callable(elbo), "the answer is a function mf_elbo(U, edges, beta, q)"
    for seed in range(3):
        U, beta = _field(seed)
        rng = np.random.default_rng(10 + seed)
        q = rng.dirichlet(np.ones(K), size=len(U))
        close(elbo(U, EDGES, beta, q), _elbo_by_enumeration(U, beta, q), 1e-9,
              f"ELBO of a random q on field {seed}")


def _solution_elbo(U, edges, beta, q):
    return float((q * U).sum() + beta * (q[edges[:, 0]] * q[edges[:, 1]]).sum()
                 - (q * np.log(q)).sum())


def _no_entropy(U, edges, beta, q):
    return float((q * U).sum() + beta * (q[edges[:, 0]] * q[edges[:, 1]]).sum())


def _posterior():
    env = models.GridWorld(2, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, p_correct=0.8))
    demos = model.simulate(shortest_path_policy(env, (1, 0)), n_trajectories=2, length=4, seed=0)
    return inference.brute_force(model, demos)


BF = _posterior()


def _kl_p_q(q) -> float:
    log_q = torch.log(q[torch.arange(q.shape[0]), BF.policies]).sum(-1)
    p = BF.log_posterior.exp()
    return float(torch.where(p > 0, p * (BF.log_posterior - log_q), 0.0).sum())


def _verify_3(answer) -> None:
    close(answer, _kl_p_q(BF.action_marginals), 1e-9,
          "KL(p || q) = sum_pi p(pi | y) [log p(pi | y) - sum_i log q_i(pi_i)]")


check_exercise_1 = exercise("exercise 1 of tutorial 15", _verify_1,
                            lambda: _solution_update, lambda: _forgets_the_coupling)
check_exercise_2 = exercise("exercise 2 of tutorial 15", _verify_2,
                            lambda: _solution_elbo, lambda: _no_entropy)
check_exercise_3 = exercise("exercise 3 of tutorial 15", _verify_3,
                            lambda: _kl_p_q(BF.action_marginals),
                            lambda: -_kl_p_q(BF.action_marginals))
