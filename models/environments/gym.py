"""Finite Gymnasium environments (FrozenLake, CliffWalking, Taxi) as :class:`Environment`.

Data must never choose code: an id string (from a user or from a model description in a data
file) must be registered, without a ``module:`` part (``gymnasium.make("mod:Id")`` imports
``mod``), and name one of Gymnasium's own tabular environments (entry point in
``gymnasium.envs.toy_text``). Keyword arguments are checked before ``gymnasium.make`` (a
FrozenLake ``desc`` has at most :data:`GYM_MAX_CELLS` cells; no ``render_mode``; no
``fickle_passenger``), and every failure of ``gymnasium.make`` is a ModelError.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from pgm.errors import ModelError

from .base import Environment, grid_edges
from .gym_table import read_table

__all__ = ["GYM_MAX_CELLS", "from_gymnasium"]

#: Most cells of a FrozenLake ``desc`` map (Gymnasium's own table costs ~1.3 kB a cell).
GYM_MAX_CELLS = 250_000
#: The entry points that an id string may name: Gymnasium's tabular (toy-text) environments.
_TABULAR_ENTRY_POINT = "gymnasium.envs.toy_text."

_GYM_ACTION_NAMES = {
    "FrozenLakeEnv": ["left", "down", "right", "up"],
    "CliffWalkingEnv": ["up", "right", "down", "left"],
    "TaxiEnv": ["south", "north", "east", "west", "pickup", "dropoff"],
}


def _import_gymnasium():
    try:
        import gymnasium
    except ImportError as exc:
        raise ModelError(
            "gymnasium is not installed; it is an optional dependency: "
            "pip install gymnasium (or pip install 'policy-recognition[gym]')."
        ) from exc
    return gymnasium


def _tabular_ids(gymnasium) -> list[str]:
    return sorted(k for k, spec in gymnasium.registry.items()
                  if isinstance(spec.entry_point, str) and
                  spec.entry_point.startswith(_TABULAR_ENTRY_POINT))


def _check_id(gymnasium, env_id: str) -> None:
    """ModelError unless ``env_id`` is a registered id of a tabular Gymnasium environment."""
    known = _tabular_ids(gymnasium)
    if ":" in env_id:
        raise ModelError(f"gymnasium id {env_id!r:.80} has a module part ('module:Id', which "
                         f"would import that module); give a registered id: {', '.join(known)}")
    if env_id not in known:
        raise ModelError(f"{env_id!r:.80} is not the id of a registered tabular gymnasium "
                         f"environment; registered: {', '.join(known)}")


def _check_desc(desc: Any) -> None:
    """ModelError unless ``desc`` is a rectangular FrozenLake map of at most GYM_MAX_CELLS."""
    if desc is None:
        return
    if isinstance(desc, np.ndarray):
        desc = desc.tolist()
    if isinstance(desc, str) or not isinstance(desc, list | tuple) or not desc:
        raise ModelError(f"desc must be a list of map rows such as ['SFFF', 'FHFH', 'FFFH', "
                         f"'HFFG'], got {desc!r:.60}")
    if len(desc) > GYM_MAX_CELLS or any(not isinstance(r, str | list | tuple | bytes) or
                                        len(r) > GYM_MAX_CELLS for r in desc):
        raise ModelError(f"desc must be a list of rows (strings) of at most GYM_MAX_CELLS = "
                         f"{GYM_MAX_CELLS} cells in all")
    widths = {len(r) for r in desc}
    if len(widths) != 1 or 0 in widths:
        raise ModelError(f"desc rows must all have the same (non-zero) length, got lengths "
                         f"{sorted(widths)[:10]}")
    cells = len(desc) * widths.pop()
    if cells > GYM_MAX_CELLS:
        raise ModelError(f"a {len(desc)}-row desc has {cells} cells, more than GYM_MAX_CELLS = "
                         f"{GYM_MAX_CELLS}")
    for i, row in enumerate(desc):
        text = row.decode("latin-1") if isinstance(row, bytes) else \
            "".join(c.decode("latin-1") if isinstance(c, bytes) else str(c) for c in row)
        if len(text) != len(row) or set(text) - set("SFHG"):
            raise ModelError(f"desc row {i} is {row!r:.60}; cells are S (start), F (frozen), "
                             f"H (hole) or G (goal)")


def _check_kwargs(kwargs: dict[str, Any]) -> None:
    if kwargs.get("render_mode") is not None:
        raise ModelError("render_mode is not supported: only the transition table is read")
    if kwargs.get("fickle_passenger"):
        raise ModelError("fickle_passenger=True is not supported: the passenger's change of "
                         "destination happens in Taxi's step(), not in its transition table P, "
                         "so such episodes would be impossible under every policy")
    _check_desc(kwargs.get("desc"))


def _make_gym(gymnasium, env_id: str, kwargs: dict[str, Any]):
    _check_id(gymnasium, env_id)
    _check_kwargs(kwargs)
    try:
        return gymnasium.make(env_id, **kwargs)
    except Exception as exc:  # TypeError (a bad key), KeyError (map_name), AssertionError, ...
        raise ModelError(f"gymnasium could not make {env_id!r} with kwargs "
                         f"{json.dumps(kwargs, default=repr)[:200]}: {type(exc).__name__}: "
                         f"{exc}") from exc


def _grid_shape(u: Any, n_states: int) -> tuple[int, int] | None:
    """(rows, cols) of a grid-like gymnasium env whose states are row-major cells, else None."""
    cls = type(u).__name__
    if cls == "TaxiEnv":
        return None
    cands = []
    if cls == "FrozenLakeEnv" and getattr(u, "desc", None) is not None:
        cands.append(tuple(np.asarray(u.desc).shape))
    if getattr(u, "nrow", None) is not None and getattr(u, "ncol", None) is not None:
        cands.append((u.nrow, u.ncol))
    shape = getattr(u, "shape", None)
    if isinstance(shape, (tuple, list)):
        cands.append(tuple(shape))
    for cand in cands:
        if len(cand) == 2:
            try:
                r, c = int(cand[0]), int(cand[1])
            except (TypeError, ValueError):
                continue
            if r * c == n_states:
                return r, c
    return None


def _jsonable_kwargs(kwargs: dict[str, Any]) -> dict[str, Any] | None:
    """Spec kwargs without render_mode, converted to JSON types; None if not representable."""
    out: dict[str, Any] = {}
    for k, v in kwargs.items():
        if k == "render_mode":
            continue
        if isinstance(v, np.ndarray):
            if v.dtype.kind == "S":  # e.g. a FrozenLake desc as bytes characters
                v = [b"".join(row).decode() if v.ndim == 2 else row.decode() for row in v]
            else:
                v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    try:
        return json.loads(json.dumps(out))
    except (TypeError, ValueError):
        return None


def _checked_table(u: Any) -> tuple[dict, int, int]:
    """(P, S, A) of an unwrapped gymnasium env; ModelError if it has no finite table."""
    name = type(u).__name__
    P = getattr(u, "P", None)
    if not isinstance(P, dict) or not P:
        raise ModelError(
            f"{name} has no transition table env.unwrapped.P (a dict P[s][a] = "
            "[(prob, next_state, reward, terminated), ...]); only finite tabular gymnasium "
            "environments such as FrozenLake, CliffWalking and Taxi can be converted.")
    if getattr(u, "fickle_passenger", False):
        _check_kwargs({"fickle_passenger": True})
    S = len(P)
    obs_n = getattr(getattr(u, "observation_space", None), "n", None)
    if obs_n is not None and int(obs_n) != S:
        raise ModelError(f"{name}: P has {S} states but observation_space.n = {int(obs_n)}; "
                         "the transition table must cover every state.")
    if any(isinstance(k, bool) or not isinstance(k, int | np.integer) for k in P) or \
            sorted(int(k) for k in P) != list(range(S)):
        raise ModelError(f"{name}: P's state keys are not the integers 0..{S - 1}; states "
                         f"must be numbered consecutively.")
    act_n = getattr(getattr(u, "action_space", None), "n", None)
    A = int(act_n) if act_n is not None else max(len(P[s]) for s in P)
    return P, S, A


def _source(env: Any, u: Any, absorbing: bool) -> dict[str, Any] | None:
    """The description that rebuilds ``env`` from its registered id, or None."""
    spec = getattr(env, "spec", None) or getattr(u, "spec", None)
    if spec is None or not spec.id:
        return None
    kwargs = dict(spec.kwargs or {})
    if type(u).__name__ == "FrozenLakeEnv" and kwargs.get("desc") is None and \
            kwargs.get("map_name") is None:  # a random map: record the one drawn
        kwargs["desc"], kwargs["map_name"] = u.desc, None
    spec_kwargs = _jsonable_kwargs(kwargs)
    if spec_kwargs is None:
        return None
    source = {"kind": "gymnasium", "id": spec.id, "kwargs": spec_kwargs}
    if not absorbing:
        source["absorbing"] = False
    return source


def _grid_geometry(shape: tuple[int, int] | None) -> tuple[np.ndarray | None, Any]:
    """(S, 2) float64 ``(row, col)`` coordinates and 4-neighbour edges of a grid (None, None
    for a table without a grid)."""
    if shape is None:
        return None, None
    cells = [(r, c) for r in range(shape[0]) for c in range(shape[1])]
    return np.asarray(cells, dtype=np.float64), grid_edges(cells)


def from_gymnasium(env: Any, *, absorbing: bool = True, **kwargs: Any) -> Environment:
    """Build an :class:`Environment` from a finite gymnasium environment's transition table.

    Args:
        env: a gymnasium environment object (wrapped or not) whose ``env.unwrapped.P`` is a dict
            ``P[s][a] = [(prob, next_state, reward, terminated), ...]`` (FrozenLake, CliffWalking,
            Taxi, ...), or the registered id of one of Gymnasium's tabular environments, such as
            ``"FrozenLake-v1"`` (no ``module:`` part: see the module docstring).
        absorbing: make terminal states (those entered by a transition flagged ``terminated``)
            absorbing: every action stays there with probability 1, so a simulated agent stops
            at the goal as the episode does. False keeps Gymnasium's raw rows, which
            ``step`` never uses (FrozenLake self-loops; CliffWalking's goal, state 47, and
            Taxi's delivered states move on).
        **kwargs: passed to ``gymnasium.make(env, **kwargs)`` when ``env`` is an id string
            (e.g. ``map_name="8x8"``, ``is_slippery=False``); not allowed with an env object.

    Returns:
        Environment with ``transitions[a, s, s'] = sum of prob over entries of P[s][a] with
        next_state s'`` (rewards dropped). For FrozenLake / CliffWalking ``coords`` are
        ``(row, col)`` (float64, (S, 2)) and ``neighbors`` the 4-neighbour grid edges; for Taxi
        both are None. ``action_names`` are the documented ones for FrozenLake, CliffWalking and
        Taxi, else ``a0, a1, ...``.

    Raises:
        ModelError: gymnasium missing, an id that is not registered or names a module, bad
            keyword arguments (any failure of ``gymnasium.make``), ``fickle_passenger=True``
            (its effect is not in ``P``), an env without a finite ``P`` table, a ``P[s][a]``
            that is empty, names an out-of-range next state, or does not sum to one.
    """
    gymnasium = _import_gymnasium()
    if not isinstance(absorbing, bool | np.bool_):
        raise ModelError(f"absorbing must be True or False, got {absorbing!r:.40}")
    if isinstance(env, str):
        gym_env = _make_gym(gymnasium, env, kwargs)
        try:
            return from_gymnasium(gym_env, absorbing=bool(absorbing))
        finally:
            gym_env.close()
    if kwargs:
        raise ModelError(
            f"keyword arguments {sorted(kwargs)} are only used with an id string; with an env "
            "object, pass them to gymnasium.make yourself.")
    u = getattr(env, "unwrapped", env)
    P, S, A = _checked_table(u)
    cls = type(u).__name__
    table = read_table(cls, P, S, A, bool(absorbing))
    coords, neighbors = _grid_geometry(_grid_shape(u, S))
    names = _GYM_ACTION_NAMES.get(cls)
    if names is not None and len(names) != A:
        names = None
    spec = getattr(env, "spec", None) or getattr(u, "spec", None)
    out = Environment(successors=(table.index, table.probs), coords=coords,
                      neighbors=neighbors, action_names=names,
                      name=spec.id if spec is not None else cls)
    out._source = _source(env, u, bool(absorbing))
    return out
