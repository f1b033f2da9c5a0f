"""The inverse of :meth:`Environment.describe`."""

from __future__ import annotations

from typing import Any

from pgm.errors import ModelError

from .base import Environment
from .grid import GridWorld
from .gym import from_gymnasium

__all__ = ["environment_from_description"]


def environment_from_description(d: dict[str, Any]) -> Environment:
    """Rebuild an environment from :meth:`Environment.describe`'s dict.

    Kinds: ``"gridworld"`` -> :class:`GridWorld`; ``"tabular"`` -> :class:`Environment`;
    ``"gymnasium"`` -> :func:`from_gymnasium` of ``gymnasium.make(d["id"], **d["kwargs"])``
    (``d["id"]`` must be a registered tabular id: data never names a module to import), with
    ``absorbing=d.get("absorbing", True)``.
    """
    if not isinstance(d, dict) or "kind" not in d:
        raise ModelError(
            f"an environment description must be a dict with a 'kind' key, got {d!r:.80}; "
            "use Environment.describe() to make one."
        )
    kind = d["kind"]

    def need(key: str) -> Any:
        if key not in d:
            raise ModelError(f"{kind!r} environment description lacks the {key!r} key.")
        return d[key]

    if kind == "gridworld":
        return GridWorld(
            need("height"),
            need("width"),
            walls=d.get("walls", ()),
            slip=d.get("slip", 0.0),
            stay=d.get("stay", False),
        )
    if kind == "tabular":
        return Environment(
            need("transitions"),
            coords=d.get("coords"),
            neighbors=d.get("neighbors"),
            action_names=d.get("action_names"),
            name=d.get("name"),
        )
    if kind == "gymnasium":
        kwargs = d.get("kwargs") or {}
        if not isinstance(kwargs, dict):
            raise ModelError(f"gymnasium description 'kwargs' must be a dict, got {kwargs!r}.")
        if any(not isinstance(k, str) or k == "absorbing" for k in kwargs):
            raise ModelError(f"gymnasium description 'kwargs' must have string keys other than "
                             f"'absorbing', got {sorted(map(str, kwargs))[:10]}.")
        env_id = need("id")
        if not isinstance(env_id, str):
            raise ModelError(f"gymnasium description 'id' must be a string, got {env_id!r:.60}.")
        return from_gymnasium(env_id, absorbing=d.get("absorbing", True), **kwargs)
    raise ModelError(
        f"unknown environment kind {kind!r}; expected 'gridworld', 'tabular' or 'gymnasium'."
    )
