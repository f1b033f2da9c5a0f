"""One registry of the classes that descriptions (and files) may name.

A description is a JSON object ``{"kind": name, ...parameters}``. Only classes registered here
can be rebuilt from one, so data never chooses code: a file can name a registered kind, never
a module or a class path. Every built-in environment, observation model, prior and model
registers itself; a user-defined one does so with the same decorator::

    @models.registry.register("observation", "heading")
    class HeadingSensor(models.ObservationModel):
        def describe(self): return {"kind": "heading", "p": self.p}
        @classmethod
        def from_description(cls, description, env): return cls(env, description["p"])

and then round-trips through ``describe()``, result files and ``pgm fit`` like a built-in one.
"""

from __future__ import annotations

from collections.abc import Callable

from pgm.errors import ModelError

__all__ = ["CATEGORIES", "build", "kinds", "lookup", "register"]

#: What can be registered: one namespace of kinds per category.
CATEGORIES = ("environment", "observation", "prior", "model", "dynamics")
_REGISTRY: dict[str, dict[str, type]] = {c: {} for c in CATEGORIES}


def register(category: str, kind: str) -> Callable[[type], type]:
    """Class decorator: make ``cls`` the one named ``kind`` in ``category`` (sets
    ``cls.kind``); the class rebuilds itself with ``cls.from_description(description, ...)``."""
    if category not in _REGISTRY:
        raise ModelError(f"unknown registry category {category!r}; choose one of {CATEGORIES}")
    if not isinstance(kind, str) or not kind:
        raise ModelError(f"a registered kind is a non-empty string, got {kind!r}")

    def decorate(cls: type) -> type:
        if not callable(getattr(cls, "from_description", None)):
            raise ModelError(f"{cls.__name__} cannot be registered as {category} {kind!r}: it "
                             f"has no from_description(description, ...) classmethod")
        known = _REGISTRY[category].get(kind)
        if known is not None and known.__qualname__ != cls.__qualname__:
            raise ModelError(f"{category} kind {kind!r} is taken by {known.__qualname__}; "
                             f"register {cls.__name__} under another name")
        _REGISTRY[category][kind] = cls
        cls.kind = kind
        return cls

    return decorate


def kinds(category: str) -> list[str]:
    """The registered kinds of ``category``, sorted."""
    return sorted(_REGISTRY[category])


def lookup(category: str, kind) -> type:
    """The class registered as ``kind`` in ``category``; ModelError listing the known kinds."""
    table = _REGISTRY.get(category)
    if table is None:
        raise ModelError(f"unknown registry category {category!r}; choose one of {CATEGORIES}")
    if not isinstance(kind, str) or kind not in table:
        raise ModelError(f"unknown {category} kind {kind!r:.80}; registered kinds: "
                         f"{kinds(category)} (a class of your own must be registered with "
                         f"models.registry.register({category!r}, name) before it is loaded)")
    return table[kind]


def build(category: str, description, *args, **kwargs):
    """Rebuild an object from its description: ``lookup(category, description["kind"])``'s
    ``from_description(description, *args, **kwargs)``."""
    if not isinstance(description, dict):
        raise ModelError(f"a {category} description must be a JSON object with a 'kind', got "
                         f"{description!r:.80}")
    return lookup(category, description.get("kind")).from_description(description, *args,
                                                                        **kwargs)
