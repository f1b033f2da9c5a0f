"""Results on disk: :func:`save` writes one JSON file, :func:`load` reads it back, for every kind.

Format (``format_version`` 2): a single JSON object, one top-level key per line, written
atomically (temporary file beside the target, then rename), readable with any JSON parser:

* ``format`` (``"policy-recognition result"``), ``format_version``, ``kind`` (the result's
  registered kind, :mod:`inference.results.kinds`) and ``result`` (its fields; arrays as
  ``{"dtype", "shape", "data"}``, exact);
* ``model``: the *fitted* model's ``describe()`` (learned parameters included), rebuilt by
  :meth:`Loaded.model` through :mod:`models.registry`; ``action_names``;
* ``prior``: the prior's ``describe()`` (``null`` for maximum likelihood), rebuilt by
  :meth:`Loaded.rebuild_prior`; the prior's latent state is stored by the prior itself;
* ``versions`` and ``timestamp``; any ``extra`` entries, at the top level.

:func:`load` parses JSON only (no pickle, no code: descriptions name registered kinds only)
and validates every field against the rebuilt model (policy shape and actions, the log
posterior against the log-likelihood plus the prior); files of format version 1
(``"policy-recognition fit"``, the fields at the top level) are read too.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from models.priors import Prior, for_table
from models.protocol import PolicyModel
from models.recognition import model_from_description
from models.registry import build
from pgm.errors import ModelError
from pgm.files import atomic_write, read_bytes

from .codec import Reader, plain, short
from .kinds import kind_of, lookup

__all__ = ["FORMAT", "FORMAT_VERSION", "Loaded", "load", "save", "to_record"]

FORMAT = "policy-recognition result"
FORMAT_VERSION = 2
_V1 = "policy-recognition fit"
_RESERVED = frozenset(("format", "format_version", "kind", "result", "model", "action_names",
                       "prior", "versions", "timestamp"))
#: The largest result file :func:`load` reads.
MAX_BYTES = 256 * 2**20


@dataclass
class Loaded:
    """A result read back by :func:`load`, with what it was fitted on.

    The result's own fields are readable on this object too (``loaded.policy`` is
    ``loaded.result.policy``).

    Attributes:
        result: the result (an :class:`~inference.EMResult`, samples, evidence, ...).
        kind: its registered kind (``"em"``, ...).
        model_description: the fitted model's ``describe()``.
        prior: the prior's ``describe()``, or None (maximum likelihood).
        action_names: the environment's action names, or None.
        versions: library versions that made the result; timestamp: when (ISO 8601, UTC).
        extra: every other top-level entry (e.g. ``accuracy``, ``true_policy``).
        path: the file it was read from.
    """

    result: Any
    kind: str
    model_description: dict
    prior: dict | None = None
    action_names: list[str] | None = None
    versions: dict = field(default_factory=dict)
    timestamp: str | None = None
    extra: dict = field(default_factory=dict)
    path: Path | None = None

    def __getattr__(self, name: str):
        if name.startswith("__") or name == "result":
            raise AttributeError(name)
        return getattr(self.__dict__["result"], name)

    def model(self) -> PolicyModel:
        """The fitted model, rebuilt from its description."""
        return _model(self.model_description, self.path)

    def fitted_model(self) -> PolicyModel:
        """The fitted model (as :meth:`model`: the file describes the fitted one)."""
        return self.model()

    def rebuild_prior(self) -> Prior | None:
        """The prior, rebuilt from its description (None for maximum likelihood)."""
        return _prior(self.prior, self.model(), self.path)


def _model(description, path) -> PolicyModel:
    try:
        return model_from_description(description)
    except ModelError as exc:
        where = f"{path}: " if path is not None else ""
        raise ModelError(f"{where}the 'model' entry does not describe a model ({exc})") from exc


def _prior(description, model, path) -> Prior | None:
    if description is None:
        return None
    try:
        return build("prior", description, env=getattr(model, "env", None))
    except ModelError as exc:
        where = f"{path}: " if path is not None else ""
        raise ModelError(f"{where}the 'prior' entry does not describe a prior ({exc})") from exc


def _versions() -> dict[str, str | None]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("torch", "pyro-ppl", "numpy", "policy-recognition"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def to_record(result, model: PolicyModel | None = None, *, prior: Prior | None = None,
              extra: dict | None = None) -> dict:
    """The JSON object :func:`save` writes. ``model`` defaults to ``result.model`` (the fitted
    model); ``prior`` is the prior of the fit (None: maximum likelihood)."""
    kind = kind_of(result)
    model = getattr(result, "model", None) or model
    if not isinstance(model, PolicyModel):
        raise ModelError(f"saving needs the model that was fitted (a models.PolicyModel), got "
                         f"{type(model).__name__}")
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior or None, got "
                         f"{type(prior).__name__}")
    table_prior = None if prior is None else for_table(prior, model.policy_shape)
    env = getattr(model, "env", None)
    record = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind.name,
              "result": kind.encode(result, table_prior), "model": model.describe(),
              "action_names": getattr(env, "action_names", None),
              "prior": None if table_prior is None else table_prior.describe(),
              "versions": _versions(),
              "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(
                  timespec="seconds")}
    if extra:
        if not isinstance(extra, dict):
            raise ModelError(f"extra must be a dict of JSON-able entries, got "
                             f"{type(extra).__name__}")
        clash = sorted(set(extra) & _RESERVED)
        if clash:
            raise ModelError(f"extra entries {clash} would overwrite the result's own fields; "
                             f"rename them")
        record.update(plain(extra, "extra"))
    return record


def _dumps(record: dict) -> str:
    """One top-level key per line, each value compact."""
    body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v, allow_nan=False)}"
                      for k, v in record.items())
    return "{\n" + body + "\n}\n"


def save(path: str | os.PathLike, result, model: PolicyModel | None = None, *,
         prior: Prior | None = None, extra: dict | None = None) -> Path:
    """Write ``result`` to the JSON file ``path`` atomically (module docstring).

    On any error (or Ctrl-C) the previous file, if any, is left intact and no temporary file
    remains. Returns the path written.
    """
    path = Path(path)
    text = _dumps(to_record(result, model, prior=prior, extra=extra))  # fail before the disk
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))
    return path


def _parse(path: Path) -> dict:
    data = read_bytes(path, MAX_BYTES, "result file")  # regular files only, bounded
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path} is not a JSON result file: not UTF-8 text ({exc})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        hint = " (the file ends early: it was truncated)" if exc.pos >= len(text.rstrip()) \
            else ""
        raise ModelError(f"{path} is not valid JSON at line {exc.lineno}, column {exc.colno}: "
                         f"{exc.msg}{hint}; it is not a complete result file") from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of > 4300 digits
        raise ModelError(f"{path} is not a readable JSON result file ({exc})") from exc
    if not isinstance(data, dict):
        raise ModelError(f"{path} holds a JSON {type(data).__name__}, not the object that "
                         f"inference.save writes")
    return data


def load(path: str | os.PathLike) -> Loaded:
    """Read a result written by :func:`save` (or ``pgm fit`` / ``pgm demo``), validating every
    field; never runs code. Raises ModelError naming the file and the corrupt field."""
    path = Path(path)
    data = _parse(path)
    top = Reader(path, data)
    fmt = data.get("format", FORMAT)
    if fmt == _V1:
        from .legacy import upgrade_v1

        data = upgrade_v1(data, top)
        top = Reader(path, data)
    elif fmt != FORMAT:
        raise top.fail("format", f"is {short(fmt)}, expected {FORMAT!r}")
    version = top.integer("format_version", 1, default=FORMAT_VERSION)
    if version > FORMAT_VERSION:
        raise ModelError(f"{path} has format_version {version}, newer than this "
                         f"policy-recognition reads ({FORMAT_VERSION}); upgrade the package")
    try:
        kind = lookup(data.get("kind"))
    except ModelError as exc:
        raise top.fail("kind", str(exc)) from exc
    description = top.mapping("model")
    if description is None:
        raise top.fail("model", "is null, not the model's description")
    model = _model(description, path)
    prior_description = top.mapping("prior", None)
    prior = _prior(prior_description, model, path)
    fields = top.mapping("result")
    result = kind.decode(Reader(path, fields or {}, "result."), prior, model)
    return Loaded(result=result, kind=kind.name, model_description=description,
                  prior=prior_description, action_names=_names(top),
                  versions=_string_map(top, "versions"), timestamp=_string(top, "timestamp"),
                  extra={k: v for k, v in data.items() if k not in _RESERVED}, path=path)


def _names(r: Reader) -> list[str] | None:
    names = r.get("action_names", None)
    if names is not None and (not isinstance(names, list)
                              or not all(isinstance(n, str) for n in names)):
        raise r.fail("action_names", f"is {short(names)}, not a list of strings")
    return names


def _string_map(r: Reader, key: str) -> dict:
    values = r.mapping(key, {}) or {}
    if not all(isinstance(v, str) or v is None for v in values.values()):
        raise r.fail(key, "must map names to version strings")
    return dict(values)


def _string(r: Reader, key: str) -> str | None:
    value = r.get(key, None)
    if value is not None and not isinstance(value, str):
        raise r.fail(key, f"is {short(value)}, not a string")
    return value
