"""Exercises of tutorial 04, variable elimination (checked by eliminating on the graph)."""

from __future__ import annotations

import itertools
import math

from . import exercise

S, A = 9, 4  # the 3x3 GridWorld of the tutorials, four actions


def _graph(edges) -> dict[str, set[str]]:
    adj: dict[str, set[str]] = {}
    for a, b in edges:
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    return adj


def chain_with_actions(T: int) -> dict[str, set[str]]:
    """The moral graph of T steps: triangles (s_t, a_t, s_t+1)."""
    return _graph([e for t in range(T - 1) for e in
                   [(f"s{t}", f"a{t}"), (f"s{t}", f"s{t + 1}"), (f"a{t}", f"s{t + 1}")]])


def factorial(K: int, T: int) -> dict[str, set[str]]:
    """The moral graph of K chains x^k_t whose observation y_t depends on all of them."""
    edges = [(f"x{k}_{t}", f"x{k}_{t + 1}") for k in range(K) for t in range(T - 1)]
    edges += [(f"x{i}_{t}", f"x{j}_{t}") for t in range(T) for i, j in
              itertools.combinations(range(K), 2)]
    return _graph(edges)


def cliques(adj: dict[str, set[str]], order) -> list[set[str]]:
    """The clique (the eliminated variable and its neighbours) formed at each elimination."""
    adj = {v: set(n) for v, n in adj.items()}
    order = list(order)
    assert sorted(order) == sorted(adj), "the order must list every variable exactly once"
    found = []
    for v in order:
        nb = adj.pop(v)
        found.append({v} | nb)
        for a, b in itertools.combinations(nb, 2):
            adj[a].add(b)
            adj[b].add(a)
        for n in nb:
            adj[n].discard(v)
    return found


def _largest_table(adj, order, card) -> int:
    return max(math.prod(card(v) for v in c) for c in cliques(adj, order))


def _verify_1(answer) -> None:
    order = [f"s{t}" for t in range(4)] + [f"a{t}" for t in range(3)]
    width = max(len(c) for c in cliques(chain_with_actions(4), order)) - 1
    assert int(answer) == width, f"the induced width of that order is {width}, not {answer}"


def _verify_2(answer) -> None:
    order = [v for t in range(6) for v in (f"a{t}", f"s{t}") if v in chain_with_actions(6)]
    biggest = _largest_table(chain_with_actions(6), order, lambda v: S if v[0] == "s" else A)
    assert int(answer) == biggest, (f"the largest table of the good order has {biggest} entries, "
                                    f"not {answer}: which variables meet when a_t is summed out?")


def _verify_3(order) -> None:
    K, T = 3, 3
    adj = factorial(K, T)
    biggest = _largest_table(adj, order, lambda v: 2)
    assert biggest <= 2 ** (K + 1), (f"your order creates a table of {biggest} entries "
                                     f"(2^{int(math.log2(biggest))}); 2^{K + 1} is possible")


_TIME_MAJOR = [f"x{k}_{t}" for t in range(3) for k in range(3)]
_STATES_LAST = [f"x{k}_{t}" for k in range(3) for t in range(3)]  # chain by chain: wider

check_exercise_1 = exercise("exercise 1 of tutorial 04", _verify_1, lambda: 4, lambda: 2)
check_exercise_2 = exercise("exercise 2 of tutorial 04", _verify_2, lambda: S * S * A,
                            lambda: S * S)
check_exercise_3 = exercise("exercise 3 of tutorial 04", _verify_3, lambda: _TIME_MAJOR,
                            lambda: _STATES_LAST)
