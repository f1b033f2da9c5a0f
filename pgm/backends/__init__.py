"""Backends of the scaled recursions, chosen by argument: ``backend="auto" | "numba" | "torch" |
"scan"`` on every public function of :mod:`pgm.chain` (no global flag).

A backend is an object with

* ``name``;
* ``supports(trans, like) -> str | None``: why it cannot run the transition operator
  ``trans`` on tensors like ``like`` (device, dtype); ``None``: it can;
* ``forward(chain, store) -> (alpha (B, T, S) or None, scale (B, T))``: the scaled forward
  pass, alpha_t ∝ (alpha_{t-1} @ P_t) * e_t with c_t its normaliser (c = 1, alpha frozen past
  the length);
* ``smooth(chain, alpha, scale) -> (gamma (B, T, S), w (B, T - 1, S))``: gamma = alpha beta
  and the pairwise weights w_t = e_t beta_t / c_t of steps t >= 1 (zero past the length);
* optionally ``statistics(chain, alpha, scale, marginals) -> (gamma or None, counts, initial
  (S,), wmax (B,)) or None``: the EM statistics in one backward pass that stores gamma only if
  ``marginals`` (it may write them over ``alpha``) and no pairwise weights
  (:func:`pgm.kernels.backward_counts`); ``None`` (or no such method): they are computed from
  ``smooth``'s output;
* ``evidence(like)``: None, or a pass on :class:`pgm.SparseEvidence` for tensors like
  ``like`` (:func:`pgm.kernels.evidence_pass`'s signature); without one sparse evidence is
  expanded to the dense array.

:func:`register` adds one (one module each: :mod:`.torch`, :mod:`.numba`, :mod:`.scan`);
:func:`resolve` picks one for prepared potentials, ``"auto"`` taking the first of
:data:`AUTO` that supports them.
"""

from __future__ import annotations

from ..errors import ModelError

__all__ = ["AUTO", "names", "register", "resolve"]

_REGISTRY: dict = {}

#: the order in which ``backend="auto"`` tries the registered backends
AUTO = ("numba", "torch")  # numba itself runs torch's loops off CPU float32/64


def register(backend):
    """Add ``backend`` (an object with the attributes of the module docstring) under its name."""
    _REGISTRY[backend.name] = backend
    return backend


def names() -> tuple[str, ...]:
    """The registered backend names (``"auto"`` aside)."""
    return tuple(_REGISTRY)


def resolve(name, trans, like):
    """The backend called ``name`` for the transition operator ``trans`` and tensors like
    ``like`` (``"auto"``: the first of :data:`AUTO` that supports them); ModelError for an
    unknown name or potentials it cannot run, saying why."""
    if name == "auto":
        for candidate in AUTO:
            backend = _REGISTRY[candidate]
            if backend.supports(trans, like) is None:
                return backend
        raise ModelError("no backend supports these potentials")  # torch supports all
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ModelError(f"backend must be 'auto' or one of {sorted(_REGISTRY)}, got {name!r}")
    backend = _REGISTRY[name]
    reason = backend.supports(trans, like)
    if reason is not None:
        raise ModelError(f"backend {name!r} cannot run these potentials: {reason}; use "
                         f"backend='auto' or 'torch'")
    return backend


from . import numba, scan, torch  # noqa: E402,F401  (registration)
