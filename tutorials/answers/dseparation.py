"""Exercises of tutorial 03, d-separation. The checkers do not use d-separation: they compute
conditional mutual information on the full joint table of a network with random conditional
tables (where independence holds exactly when the graph implies it, generically)."""

from __future__ import annotations

import numpy as np

from . import exercise

CARD = {"π": 4, "s": 2, "a": 2, "y": 2}


def _card(name: str) -> int:
    return CARD[name[0]]


def unrolled(T: int, tag: str = "") -> dict[str, list[str]]:
    """Parent lists of one unrolled trajectory of length T (site names suffixed by ``tag``)."""
    parents = {"π": [], f"s{tag}_0": []}
    for t in range(T - 1):
        parents[f"a{tag}_{t}"] = [f"s{tag}_{t}", "π"]
        parents[f"s{tag}_{t + 1}"] = [f"s{tag}_{t}", f"a{tag}_{t}"]
    for t in range(T):
        parents[f"y{tag}_{t}"] = [f"s{tag}_{t}"]
    return parents


def joint(parents: dict[str, list[str]], seed: int = 0) -> tuple[list[str], np.ndarray]:
    """The joint table of a network whose conditional tables are drawn uniformly (Dirichlet 1)."""
    rng = np.random.default_rng(seed)
    names = list(parents)
    letter = {n: chr(ord("a") + i) for i, n in enumerate(names)}
    tables, subscripts = [], []
    for n in names:
        shape = [_card(p) for p in parents[n]]
        tables.append(rng.dirichlet(np.ones(_card(n)), size=shape))
        subscripts.append("".join(letter[p] for p in parents[n]) + letter[n])
    out = "".join(letter[n] for n in names)
    return names, np.einsum(",".join(subscripts) + "->" + out, *tables, optimize=True)


def cmi(names: list[str], P: np.ndarray, x: str, y: str, z) -> float:
    """I(x; y | z) in nats from the joint table ``P`` over ``names``."""
    keep = [x, y, *sorted(z)]
    order = [n for n in names if n in keep]
    M = P.sum(axis=tuple(i for i, n in enumerate(names) if n not in keep))
    M = np.moveaxis(M, [order.index(k) for k in keep], range(len(keep)))
    pz, pxz, pyz = M.sum((0, 1), keepdims=True), M.sum(1, keepdims=True), M.sum(0, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.where(M > 0, M * np.log(M * pz / (pxz * pyz)), 0.0).sum())


INDEPENDENT = 1e-13  # separated pairs come out at round-off (~1e-16); connected ones above 1e-8


def _independent(names, P, x, y, z) -> bool:
    return cmi(names, P, x, y, z) < INDEPENDENT


ONE = joint(unrolled(4))
TWO = joint(unrolled(2, "¹") | unrolled(2, "²"))


def _verify_1(answer) -> None:
    answer = {int(j) for j in answer}
    truth = {j for j in range(1, 4) if _independent(*ONE, "y_0", f"y_{j}", {"π", "s_2"})}
    assert answer == truth, (f"with π given, y_0 is independent given s_2 of y_j for j in "
                             f"{sorted(truth)}, not {sorted(answer)}: which paths does s_2 block?")


def _verify_2(answer) -> None:
    answer = {str(v) for v in answer}
    assert len(answer) == 1 and answer <= {"π", "a_0", "a_1", "a_2"}, \
        "give one variable among π, a_0, a_1, a_2"
    assert _independent(*ONE, "y_0", "y_3", {"s_1", "s_2"} | answer), (
        f"y_0 and y_3 still depend on each other given s_1, s_2 and {answer.pop()}: a path "
        f"through the policy stays open")


def _verify_3(answer) -> None:
    marginal, given_pi = (bool(v) for v in answer)
    truth = (_independent(*TWO, "y¹_1", "y²_1", set()), _independent(*TWO, "y¹_1", "y²_1", {"π"}))
    assert (marginal, given_pi) == truth, (
        f"y¹_1 ⊥ y²_1 is {truth[0]}, and y¹_1 ⊥ y²_1 | π is {truth[1]}: which path joins the "
        f"two trajectories, and what blocks it?")


check_exercise_1 = exercise("exercise 1 of tutorial 03", _verify_1, lambda: {2, 3}, lambda: {3})
check_exercise_2 = exercise("exercise 2 of tutorial 03", _verify_2, lambda: {"π"},
                            lambda: {"a_0"})
check_exercise_3 = exercise("exercise 3 of tutorial 03", _verify_3, lambda: (False, True),
                            lambda: (True, True))
