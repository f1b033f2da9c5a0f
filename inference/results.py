"""Fit results on disk: :func:`save_fit` writes one JSON file, :func:`load_fit` reads it back.

Format: a single JSON object (one top-level key per line), written atomically (temporary file
beside the target, then rename), so a reader sees the old file or the new one, never half of
one. It is plain, standard JSON, readable with any JSON parser and without this package:

* ``format`` (``"policy-recognition fit"``) and ``format_version`` (1);
* the :class:`~inference.EMResult` fields ``policy`` (list of ints), ``log_likelihood``,
  ``log_posterior``, ``history``, ``soft_history``, ``restarts``, ``converged``, ``n_iter``,
  ``initial``, ``seed``, ``seconds`` and ``prior_state`` (``null``, a list, or
  ``{"labels": [...], "actions": [...]}`` for a regions prior);
* ``model``: :meth:`PolicyRecognition.describe` (``FitRecord.model()`` rebuilds it) and
  ``action_names``;
* ``prior``: ``{"class": ..., "module": ..., "params": {...}}``, the prior's class and its
  simple hyperparameters (best effort, for the reader; ``null`` for maximum likelihood);
* ``versions`` (python, torch, pyro-ppl, numpy, policy-recognition) and ``timestamp`` (UTC);
* any ``extra`` entries given to :func:`save_fit` (e.g. ``accuracy``, ``true_policy``), at the
  top level.

**Exactness.** Why no ``.npz`` beside the JSON: Python's :mod:`json` writes a float with
``repr``, the shortest decimal string that parses back to the same float64, so every finite
float64 (log-likelihoods, ``history``, ``initial``) round-trips bit for bit, and integers are
exact at any size. One file also means one atomic write: a JSON/array pair could be left
mismatched by a crash between the two renames. Standard JSON has no infinities: a log
probability of ``-inf`` (an impossible restart in ``restarts``, an infeasible objective) is
written as ``null`` and read back as ``-inf``; NaN and ``+inf`` are never valid results and
:func:`save_fit` refuses them. In ``extra`` non-finite floats become ``null`` (and stay
``None``).

**Safety.** :func:`load_fit` only parses JSON (no pickle, no code) and validates every field;
a truncated, corrupt or mistyped file raises :class:`pgm.ModelError` naming the file and the
field. Unknown top-level keys are kept in :attr:`FitRecord.extra`.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from models.demonstrations import atomic_write
from models.priors import Prior
from models.recognition import PolicyRecognition, model_from_description
from pgm.errors import ModelError

from .em import EMResult

__all__ = ["FORMAT", "FORMAT_VERSION", "FitRecord", "describe_prior", "fit_to_dict", "load_fit",
           "save_fit"]

#: The ``format`` entry of every fit file.
FORMAT = "policy-recognition fit"
#: The ``format_version`` entry this module writes (and the newest it reads).
FORMAT_VERSION = 1
#: Tensors with more entries than this are left out of the prior's description.
_MAX_PARAM_SIZE = 10_000

_RESULT_KEYS = ("policy", "log_likelihood", "log_posterior", "history", "soft_history",
                "restarts", "converged", "n_iter", "initial", "seed", "seconds", "prior_state")
_RESERVED = frozenset(("format", "format_version", "model", "action_names", "prior",
                       "versions", "timestamp") + _RESULT_KEYS)


@dataclass
class FitRecord(EMResult):
    """A fit read back by :func:`load_fit`: the :class:`~inference.EMResult` fields, the
    model's description and the provenance of the fit.

    Attributes:
        policy: (S,) int64 fitted action per state.
        log_likelihood, log_posterior: as in :class:`~inference.EMResult` (float64, exact).
        history, soft_history, restarts: lists of floats (``-inf`` where the file has null).
        converged, n_iter, seed, seconds: as in :class:`~inference.EMResult`.
        initial: (S,) float64 initial distribution used by the fit.
        prior_state: the prior's latent state (a :class:`~models.priors.RegionState` for a
            regions prior, else the stored JSON value or None).
        model_description: :meth:`PolicyRecognition.describe` of the fitted model.
        action_names: the environment's action names (or None if the file has none).
        prior: the prior's description ``{"class", "module", "params"}``, or None.
        versions: library versions that made the fit (name -> version string or None).
        timestamp: when the file was written (ISO 8601, UTC), or None.
        extra: every other top-level entry of the file (e.g. ``accuracy``, ``true_policy``).
        path: the file it was read from.
    """

    model_description: dict = field(default_factory=dict)
    action_names: list[str] | None = None
    prior: dict | None = None
    versions: dict = field(default_factory=dict)
    timestamp: str | None = None
    extra: dict = field(default_factory=dict)
    path: Path | None = None

    def model(self) -> PolicyRecognition:
        """The fitted model, rebuilt from its description (``models.model_from_description``)."""
        try:
            return model_from_description(self.model_description)
        except ModelError as exc:
            where = f"{self.path}: " if self.path is not None else ""
            raise ModelError(f"{where}the 'model' entry does not describe a model ({exc})") \
                from exc

    def fitted_model(self) -> PolicyRecognition:
        """:meth:`model` with the fit's initial distribution (they differ if it was learned)."""
        return self.model().with_initial(self.initial)

    def result(self) -> EMResult:
        """The record as an :class:`~inference.EMResult` (e.g. to report or refit from it)."""
        return EMResult(policy=self.policy.clone(), log_likelihood=self.log_likelihood,
                        log_posterior=self.log_posterior, history=list(self.history),
                        converged=self.converged, n_iter=self.n_iter,
                        initial=self.initial.clone(), soft_history=list(self.soft_history),
                        restarts=list(self.restarts), seed=self.seed, seconds=self.seconds,
                        prior_state=self.prior_state)


# ----------------------------------------------------------------------------- writing
def _log_prob(x: Any, what: str) -> float | None:
    """A log probability for the file: the float, or None for -inf; NaN / +inf refused."""
    try:
        value = float(x)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"cannot save the fit: {what} is {x!r}, not a number") from exc
    if value == -math.inf:
        return None
    if not math.isfinite(value):
        raise ModelError(f"cannot save the fit: {what} is {value}; a fit holds finite log "
                         f"probabilities (or -inf), so this result is broken")
    return value


def _log_probs(values: Any, what: str) -> list[float | None]:
    try:
        items = list(values)
    except TypeError as exc:
        raise ModelError(f"cannot save the fit: {what} is not a list of numbers") from exc
    return [_log_prob(v, f"{what}[{i}]") for i, v in enumerate(items)]


def _plain(x: Any, what: str) -> Any:
    """``x`` as JSON types: tensors and arrays to lists, numpy scalars to Python ones, paths
    to strings, non-finite floats to None. ModelError naming ``what`` for anything else."""
    if isinstance(x, Tensor):
        x = x.detach().cpu().tolist()
    elif isinstance(x, np.ndarray):
        if x.dtype == object:
            raise ModelError(f"cannot save {what}: an object array is not JSON data")
        x = x.tolist()
    elif isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, (bool, int, str)) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise ModelError(f"cannot save {what}: key {k!r} is not a string")
            out[k] = _plain(v, f"{what}[{k!r}]")
        return out
    if isinstance(x, (list, tuple)):
        return [_plain(v, f"{what}[{i}]") for i, v in enumerate(x)]
    raise ModelError(f"cannot save {what}: {type(x).__name__} is not JSON data (use numbers, "
                     f"strings, lists, dicts or tensors)")


def _prior_state(state: Any) -> Any:
    if state is None:
        return None
    labels, actions = getattr(state, "labels", None), getattr(state, "actions", None)
    if isinstance(labels, Tensor) and isinstance(actions, Tensor):  # a regions prior's state
        return {"labels": labels.tolist(), "actions": actions.tolist()}
    try:
        return _plain(state, "prior_state")
    except ModelError:
        return repr(state)  # best effort: the reader sees what it was


def describe_prior(prior: Prior | None) -> dict | None:
    """The prior's class and its simple hyperparameters (numbers, strings, small tables)."""
    if prior is None:
        return None
    params = {}
    for name, value in sorted(vars(prior).items()):
        if name.startswith("_"):
            continue
        if isinstance(value, Tensor | np.ndarray) and \
                int(np.prod(value.shape)) > _MAX_PARAM_SIZE:
            continue
        try:
            params[name] = _plain(value, name)
        except ModelError:
            continue  # not a simple hyperparameter
    return {"class": type(prior).__qualname__, "module": type(prior).__module__,
            "params": params}


def _versions() -> dict[str, str | None]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("torch", "pyro-ppl", "numpy", "policy-recognition"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def fit_to_dict(result: EMResult, model: PolicyRecognition, *, prior: Prior | None = None,
                extra: dict | None = None) -> dict:
    """The JSON object that :func:`save_fit` writes (plain JSON types; -inf as None)."""
    if not isinstance(result, EMResult):
        raise ModelError(f"save_fit needs an inference.EMResult, got {type(result).__name__}")
    if not isinstance(model, PolicyRecognition):
        raise ModelError(f"save_fit needs the PolicyRecognition model that was fitted, got "
                         f"{type(model).__name__}")
    policy = torch.as_tensor(result.policy)
    if policy.shape != (model.n_states,) or policy.is_floating_point() or \
            policy.dtype == torch.bool:
        raise ModelError(f"cannot save the fit: result.policy has shape "
                         f"{tuple(policy.shape)} and dtype {policy.dtype}; the model needs "
                         f"({model.n_states},) integer actions")
    initial = torch.as_tensor(result.initial, dtype=torch.float64)
    if initial.shape != (model.n_states,) or not torch.isfinite(initial).all():
        raise ModelError(f"cannot save the fit: result.initial must be ({model.n_states},) "
                         f"finite probabilities, got shape {tuple(initial.shape)}")
    seed = result.seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise ModelError(f"cannot save the fit: result.seed is {seed!r}, not an integer")
    seconds = float(result.seconds)
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ModelError(f"cannot save the fit: result.seconds is {seconds}")
    record = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "policy": [int(a) for a in policy.tolist()],
        "action_names": model.env.action_names,
        "log_likelihood": _log_prob(result.log_likelihood, "result.log_likelihood"),
        "log_posterior": _log_prob(result.log_posterior, "result.log_posterior"),
        "history": _log_probs(result.history, "result.history"),
        "soft_history": _log_probs(result.soft_history, "result.soft_history"),
        "restarts": _log_probs(result.restarts, "result.restarts"),
        "converged": bool(result.converged),
        "n_iter": int(result.n_iter),
        "seed": None if seed is None else int(seed),
        "seconds": seconds,
        "initial": initial.tolist(),
        "prior_state": _prior_state(result.prior_state),
        "model": model.describe(),
        "prior": describe_prior(prior),
        "versions": _versions(),
        "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    if extra:
        if not isinstance(extra, dict):
            raise ModelError(f"extra must be a dict of JSON-able entries, got "
                             f"{type(extra).__name__}")
        clash = sorted(set(extra) & _RESERVED)
        if clash:
            raise ModelError(f"extra entries {clash} would overwrite the fit's own fields; "
                             f"rename them")
        record.update(_plain(extra, "extra"))
    return record


def _dumps(record: dict) -> str:
    """One top-level key per line, each value compact: readable without a line per number."""
    body = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v, allow_nan=False)}"
                      for k, v in record.items())
    return "{\n" + body + "\n}\n"


def _write(f, text: str) -> None:
    f.write(text.encode("utf-8"))


def save_fit(path: str | os.PathLike, result: EMResult, model: PolicyRecognition, *,
             prior: Prior | None = None, extra: dict | None = None) -> Path:
    """Write ``result`` (fitted on ``model``, under ``prior``) to the JSON file ``path``.

    The write is atomic: on any error (or Ctrl-C) the previous file, if any, is left intact and
    no temporary file remains. ``extra`` entries (JSON-able: numbers, strings, lists, dicts,
    tensors) are stored at the top level and come back in :attr:`FitRecord.extra`. Returns the
    path written.
    """
    path = Path(path)
    # everything that can fail does so before the disk is touched
    text = _dumps(fit_to_dict(result, model, prior=prior, extra=extra))
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ModelError(f"cannot write {path}: the directory {parent} does not exist")
    atomic_write(path, lambda f: _write(f, text))
    return path


# ----------------------------------------------------------------------------- reading
class _Reader:
    """Typed access to the fields of a parsed fit file; ModelError naming file and field."""

    def __init__(self, path: Path, data: dict):
        self.path, self.data = path, data

    def fail(self, key: str, problem: str) -> ModelError:
        return ModelError(f"{self.path}: field {key!r} {problem}; the file is corrupt or was not "
                          f"written by inference.save_fit; refit and save it again")

    def get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "is missing")
            return default
        return self.data[key]

    def log_prob(self, key: str, value: Any = ..., where: str = "") -> float:
        value = self.get(key) if value is ... else value
        if value is None:
            return -math.inf
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"{where}is {_short(value)}, not a number")
        value = float(value)
        if math.isnan(value) or value == math.inf:
            raise self.fail(key, f"{where}is {value}, not a log probability")
        return value

    def log_probs(self, key: str, default: Any = ...) -> list[float]:
        values = self.get(key, default)
        if not isinstance(values, list):
            raise self.fail(key, f"is {_short(values)}, not a list of numbers")
        return [self.log_prob(key, v, f"entry {i} ") for i, v in enumerate(values)]

    def integer(self, key: str, low: int | None = None, value: Any = ..., where: str = "") -> int:
        value = self.get(key) if value is ... else value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"{where}is {_short(value)}, not an integer")
        if low is not None and value < low:
            raise self.fail(key, f"{where}is {value}, expected >= {low}")
        return value

    def boolean(self, key: str) -> bool:
        value = self.get(key)
        if not isinstance(value, bool):
            raise self.fail(key, f"is {_short(value)}, not true or false")
        return value

    def mapping(self, key: str, default: Any = ...) -> dict | None:
        value = self.get(key, default)
        if value is not None and not isinstance(value, dict):
            raise self.fail(key, f"is {_short(value)}, not an object")
        return value


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _parse(path: Path) -> dict:
    if not path.exists():
        raise ModelError(f"no such fit file: {path}")
    if path.is_dir():
        raise ModelError(f"{path} is a directory, not a fit file (.json written by save_fit)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path} is not a JSON fit file: it is not UTF-8 text ({exc})") from exc
    except OSError as exc:
        raise ModelError(f"cannot read the fit file {path}: {exc.strerror or exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        hint = (" (the file ends early: it was truncated)" if exc.pos >= len(text.rstrip())
                else "")
        raise ModelError(f"{path} is not valid JSON at line {exc.lineno}, column {exc.colno}: "
                         f"{exc.msg}{hint}; it is not a complete fit file") from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of > 4300 digits, deep nesting
        raise ModelError(f"{path} is not a readable JSON fit file ({exc})") from exc
    if not isinstance(data, dict):
        raise ModelError(f"{path} holds a JSON {type(data).__name__}, not the object that "
                         f"save_fit writes")
    return data


def load_fit(path: str | os.PathLike) -> FitRecord:
    """Read a fit written by :func:`save_fit` (or the ``fit.json`` of ``pgm fit`` / ``pgm
    demo``), validating every field; never runs code (JSON parsing only).

    Raises ModelError naming the file and the missing or corrupt field.
    """
    path = Path(path)
    data = _parse(path)
    r = _Reader(path, data)
    fmt = data.get("format", FORMAT)
    if fmt != FORMAT:
        raise r.fail("format", f"is {_short(fmt)}, expected {FORMAT!r}")
    if "format_version" in data:
        version = r.integer("format_version", 1)
        if version > FORMAT_VERSION:
            raise ModelError(f"{path} has format_version {version}, newer than this "
                             f"policy-recognition reads ({FORMAT_VERSION}); upgrade the package")

    policy = r.get("policy")
    if not isinstance(policy, list) or not policy:
        raise r.fail("policy", f"is {_short(policy)}, not a non-empty list of actions")
    actions = [r.integer("policy", 0, a, f"entry {s} ") for s, a in enumerate(policy)]
    initial = r.get("initial")
    if not isinstance(initial, list) or len(initial) != len(actions):
        raise r.fail("initial", f"must be a list of {len(actions)} probabilities (one per "
                     f"state of the policy), got {_short(initial)}")
    probs = []
    for s, p in enumerate(initial):
        if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 1:
            raise r.fail("initial", f"entry {s} is {_short(p)}, not a probability")
        probs.append(float(p))

    model = r.mapping("model")
    if model is None:
        raise r.fail("model", "is null, not the model's description")
    for part in ("environment", "observation"):
        if not isinstance(model.get(part), dict) or "kind" not in model[part]:
            raise r.fail("model", f"has no {part!r} description (an object with a 'kind')")
    names = r.get("action_names", None)
    if names is not None and (not isinstance(names, list)
                              or not all(isinstance(n, str) for n in names)):
        raise r.fail("action_names", f"is {_short(names)}, not a list of strings")
    versions = r.mapping("versions", {}) or {}
    if not all(isinstance(v, str) or v is None for v in versions.values()):
        raise r.fail("versions", "must map names to version strings")
    timestamp = r.get("timestamp", None)
    if timestamp is not None and not isinstance(timestamp, str):
        raise r.fail("timestamp", f"is {_short(timestamp)}, not a string")
    seed = r.get("seed", None)
    if seed is not None:
        seed = r.integer("seed")
    seconds = r.get("seconds", 0.0)
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) or \
            not (math.isfinite(seconds) and seconds >= 0):
        raise r.fail("seconds", f"is {_short(seconds)}, not a non-negative number")

    return FitRecord(
        policy=torch.tensor(actions, dtype=torch.long),
        log_likelihood=r.log_prob("log_likelihood"),
        log_posterior=r.log_prob("log_posterior"),
        history=r.log_probs("history"),
        converged=r.boolean("converged"),
        n_iter=r.integer("n_iter", 0),
        initial=torch.tensor(probs, dtype=torch.float64),
        soft_history=r.log_probs("soft_history", []),
        restarts=r.log_probs("restarts", []),
        seed=seed,
        seconds=float(seconds),
        prior_state=_read_prior_state(r),
        model_description=model,
        action_names=names,
        prior=r.mapping("prior", None),
        versions=dict(versions),
        timestamp=timestamp,
        extra={k: v for k, v in data.items() if k not in _RESERVED},
        path=path,
    )


def _read_prior_state(r: _Reader) -> object:
    state = r.get("prior_state", None)
    if isinstance(state, dict) and set(state) == {"labels", "actions"}:
        parts = []
        for key in ("labels", "actions"):
            values = state[key]
            if not isinstance(values, list):
                raise r.fail("prior_state", f"{key} is {_short(values)}, not a list of ints")
            parts.append(torch.tensor([r.integer("prior_state", 0, v, f"{key}[{i}] ")
                                       for i, v in enumerate(values)], dtype=torch.long))
        try:
            from models.priors import RegionState
        except ImportError:  # a package without regions priors: keep the plain lists
            return {"labels": parts[0], "actions": parts[1]}
        return RegionState(*parts)
    return state
