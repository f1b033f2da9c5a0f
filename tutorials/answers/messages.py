"""Exercises of tutorial 05, message passing (checked against the engine, pgm)."""

from __future__ import annotations

import torch

import models
import pgm

from . import exercise

ENV = models.GridWorld(4, 4, slip=0.1)
UP, DOWN, LEFT, RIGHT = range(4)


def _patrol(r: int, c: int) -> int:
    """Clockwise round the border of the 4x4 grid; the inner cells head up."""
    if r == 0 and c < 3:
        return RIGHT
    if c == 3 and r < 3:
        return DOWN
    if r == 3 and c > 0:
        return LEFT
    return UP


POLICY = torch.tensor([_patrol(*ENV.cell_of(s)) for s in range(ENV.n_states)])
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.5))
DEMO = MODEL.simulate(POLICY, n_trajectories=1, length=10, seed=36)


def _random_chain(gen: torch.Generator, S: int = 5, T: int = 7):
    P = torch.rand(S, S, generator=gen, dtype=torch.float64) ** 3
    P = P / P.sum(-1, keepdim=True)
    e = torch.rand(T, S, generator=gen, dtype=torch.float64)
    p1 = torch.full((S,), 1.0 / S, dtype=torch.float64)
    return p1, P, e


def _verify_1(filter_step) -> None:
    assert callable(filter_step), "the answer is a function filter_step(belief, P, e)"
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        p1, P, e = _random_chain(gen, T=2)
        got = torch.as_tensor(filter_step(p1, P, e[1]), dtype=torch.float64)
        # the filtered belief at t = 1 is the smoothed marginal of the two-step chain's last state
        post = pgm.forward_backward(p1.log(), P.log(), torch.stack([torch.zeros_like(e[0]),
                                                                    e[1].log()])[None])
        expected = post.state_marginals[0, 1]
        assert torch.allclose(got, expected, rtol=0, atol=1e-12), (
            f"filter_step gave {got.numpy().round(4)}, expected {expected.numpy().round(4)}: "
            f"predict with P, weigh by e, normalise")


def _solution_filter_step(belief, P, e):
    b = (belief @ P) * e
    return b / b.sum()


def _unnormalised(belief, P, e):
    return (belief @ P) * e


def _verify_2(viterbi_step) -> None:
    assert callable(viterbi_step), "the answer is a function viterbi_step(delta, log_P, log_e)"
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        p1, P, e = _random_chain(gen)
        delta, back = p1.log() + e[0].log(), []
        for t in range(1, len(e)):
            delta, pointer = viterbi_step(delta, P.log(), e[t].log())
            back.append(torch.as_tensor(pointer))
        path = [int(torch.as_tensor(delta).argmax())]
        for pointer in reversed(back):
            path.append(int(pointer[path[-1]]))
        path = path[::-1]
        expected, _ = pgm.viterbi(p1.log(), P.log(), e.log()[None])
        assert path == expected[0].tolist(), f"your path {path}, Viterbi's {expected[0].tolist()}"


def _solution_viterbi_step(delta, log_P, log_e):
    scores = delta[:, None] + log_P  # (from, to)
    best, pointer = scores.max(0)
    return best + log_e, pointer


def _greedy_step(delta, log_P, log_e):
    """Follows only the best current state: not Viterbi."""
    start = int(delta.argmax())
    pointer = torch.full((len(delta),), start)
    return delta[start] + log_P[start] + log_e, pointer


def _verify_3(answer) -> None:
    answer = torch.as_tensor(answer, dtype=torch.float64)
    y = DEMO.observations[0]
    longer = models.Demonstrations([torch.cat([y, torch.tensor([-1])])])  # one missing step more
    expected = MODEL.posterior(longer, POLICY).state_marginals[0, -1]
    assert answer.shape == expected.shape, f"give an ({ENV.n_states},) vector"
    assert torch.allclose(answer, expected, rtol=0, atol=1e-9), (
        "p(s_T+1 | y_1..T) is the last filtered belief pushed through P_pi once (no new "
        "evidence)")


def _prediction(push: bool):
    post = MODEL.posterior(DEMO, POLICY).state_marginals[0, -1]  # filtered = smoothed at the end
    return post @ MODEL.transition_matrix(POLICY) if push else post


check_exercise_1 = exercise("exercise 1 of tutorial 05", _verify_1,
                            lambda: _solution_filter_step, lambda: _unnormalised)
check_exercise_2 = exercise("exercise 2 of tutorial 05", _verify_2,
                            lambda: _solution_viterbi_step, lambda: _greedy_step)
check_exercise_3 = exercise("exercise 3 of tutorial 05", _verify_3,
                            lambda: _prediction(True), lambda: _prediction(False))
