"""Exercises of tutorial 07, probabilistic programming (checked by running Pyro and the engine)."""

from __future__ import annotations

import pyro
import pyro.distributions as dist
import pyro.poutine as poutine
import torch

import models
import pgm

from . import exercise

ENUM = {"enumerate": "parallel"}
ENV = models.GridWorld(3, 3, slip=0.1)
PATROL = torch.tensor([3, 3, 1, 0, 0, 1, 0, 2, 2])
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.6))
P2 = torch.tensor([[0.9, 0.1], [0.2, 0.8]], dtype=torch.float64)
E2 = torch.tensor([[0.7, 0.3], [0.1, 0.9]], dtype=torch.float64)
P1 = torch.tensor([0.5, 0.5], dtype=torch.float64)


def _verify_1(answer) -> None:
    demo = MODEL.simulate(PATROL, n_trajectories=1, length=8, seed=0)
    trace = poutine.trace(poutine.enum(MODEL.pyro_model, first_available_dim=-1)).get_trace(
        demo, PATROL)
    shape = tuple(trace.nodes["s_6"]["value"].shape)
    assert tuple(int(n) for n in answer) == shape, (
        f"s_6 is enumerated with shape {shape}, not {tuple(answer)}: which dimensions has "
        f"pyro.markov freed by then?")


def _hmm_without_markov(y) -> None:
    x = pyro.sample("x_0", dist.Categorical(P1), infer=ENUM)
    pyro.sample("y_0", dist.Categorical(E2[x]), obs=y[0])
    for t in range(1, len(y)):  # no pyro.markov: every x_t keeps a dimension of its own
        x = pyro.sample(f"x_{t}", dist.Categorical(P2[x]), infer=ENUM)
        pyro.sample(f"y_{t}", dist.Categorical(E2[x]), obs=y[t])


def _runs(T: int) -> bool:
    try:
        pgm.enum.log_likelihood(_hmm_without_markov, torch.zeros(T, dtype=torch.long))
    except pgm.ModelError as exc:
        assert "64 dims" in str(exc), exc
        return False
    return True


def _verify_2(answer) -> None:
    T = int(answer)
    assert _runs(T), f"T = {T} already fails without pyro.markov"
    assert not _runs(T + 1), f"T = {T + 1} still works: the limit is higher"


def _solution_hmm(y, P, E, p1) -> None:
    x = pyro.sample("x_0", dist.Categorical(p1), infer=ENUM)
    pyro.sample("y_0", dist.Categorical(E[x]), obs=y[0])
    for t in pyro.markov(range(1, len(y))):
        x = pyro.sample(f"x_{t}", dist.Categorical(P[x]), infer=ENUM)
        pyro.sample(f"y_{t}", dist.Categorical(E[x]), obs=y[t])


def _forgets_the_first_observation(y, P, E, p1) -> None:
    x = pyro.sample("x_0", dist.Categorical(p1), infer=ENUM)
    for t in pyro.markov(range(1, len(y))):
        x = pyro.sample(f"x_{t}", dist.Categorical(P[x]), infer=ENUM)
        pyro.sample(f"y_{t}", dist.Categorical(E[x]), obs=y[t])


def _verify_3(hmm) -> None:
    assert callable(hmm), "the answer is a Pyro model hmm(y, P, E, p1)"
    gen = torch.Generator().manual_seed(0)
    for T in (1, 5, 80):
        y = torch.randint(0, 2, (T,), generator=gen)
        got = float(pgm.enum.log_likelihood(hmm, y, P2, E2, P1))
        expected = float(pgm.log_likelihood(P1.log(), P2.log(), E2[:, y].T.log()[None])[0])
        assert abs(got - expected) < 1e-9, (f"T = {T}: your program gives log p(y) = {got:.6f}, "
                                            f"the engine {expected:.6f}")


check_exercise_1 = exercise("exercise 1 of tutorial 07", _verify_1, lambda: (9, 1, 1, 1, 1),
                            lambda: (9,) + (1,) * 12)
check_exercise_2 = exercise("exercise 2 of tutorial 07", _verify_2, lambda: 63, lambda: 64)
check_exercise_3 = exercise("exercise 3 of tutorial 07", _verify_3, lambda: _solution_hmm,
                            lambda: _forgets_the_first_observation)
