"""Choosing a prior's hyperparameters by held-out log-likelihood over whole trajectories.

K-fold cross-validation over trajectories: for each candidate value ``v`` the prior
``make_prior(v)`` is fitted by :func:`inference.em` on K - 1 folds, and the fitted policy scores
the held-out fold by its exact log-likelihood ``sum_b log p(y_b | pi_hat)`` (the fast engine).
The value with the highest mean held-out score wins; :func:`fit_with_selection` then refits on
all the trajectories with it.

A held-out trajectory that is impossible under the fitted policy (zero probability, e.g. with
exact observations and no slip: the policy never takes the move the data show) scores ``-inf``;
the selection goes on, and the result counts such trajectories (``n_impossible``).
"""

from __future__ import annotations

import inspect
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from models.demonstrations import Demonstrations
from models.priors import Prior
from models.protocol import PolicyModel
from pgm.errors import ImpossibleData, ModelError

from .em import EMResult, em

__all__ = ["SelectionResult", "cross_validate", "fit_with_selection", "held_out_log_likelihood",
           "score_trajectories", "trajectory_folds"]

#: keyword arguments of :func:`inference.em` that the selection functions pass through (all but
#: the data, the prior, the seed and the progress bar, which the selection sets itself).
EM_KWARGS = tuple(name for name in inspect.signature(em).parameters
                  if name not in ("model", "demos", "prior", "seed", "progress"))


@dataclass
class SelectionResult:
    """The outcome of :func:`cross_validate`: V candidate values scored on K folds.

    Attributes:
        values: the V candidate values, in the order given.
        fold_scores: (V, K) float64, held-out log-likelihood ``sum_{b in fold k} log p(y_b |
            pi_hat)`` of fold k under the policy fitted with value v on the other folds; -inf
            where some held-out trajectory is impossible under that policy.
        folds: K lists of trajectory indices (a partition of ``range(len(demos))``).
        fold_steps: (K,) int64 number of held-out time steps per fold.
        n_impossible: (V, K) int64 held-out trajectories scored -inf.
        seconds: wall time of all V * K fits.

    Derived (properties): ``mean`` (V,) and ``stderr`` (V,) of the per-fold scores, ``best``
    (the value with the highest mean; ties go to the first), ``best_index`` and ``per_step``
    (V,), the total held-out log-likelihood per held-out time step.
    """

    values: list
    fold_scores: np.ndarray
    folds: list[list[int]]
    fold_steps: np.ndarray
    n_impossible: np.ndarray
    seconds: float = 0.0

    @property
    def mean(self) -> np.ndarray:
        """(V,) mean over folds of the held-out log-likelihood of a fold (-inf if any is)."""
        return self.fold_scores.mean(axis=1)

    @property
    def stderr(self) -> np.ndarray:
        """(V,) standard error of :attr:`mean` over the K folds (NaN where a fold is -inf)."""
        scores = self.fold_scores
        K = scores.shape[1]
        finite = np.isfinite(scores).all(axis=1)
        out = np.full(len(scores), math.nan)
        if K > 1:
            out[finite] = scores[finite].std(axis=1, ddof=1) / math.sqrt(K)
        return out

    @property
    def per_step(self) -> np.ndarray:
        """(V,) total held-out log-likelihood divided by the number of held-out time steps."""
        return self.fold_scores.sum(axis=1) / self.fold_steps.sum()

    @property
    def best_index(self) -> int:
        """Index of the value with the highest mean (the first among exact ties)."""
        return int(np.argmax(self.mean))

    @property
    def best(self):
        """The value with the highest mean held-out log-likelihood (ties: the first)."""
        return self.values[self.best_index]

    def table(self) -> str:
        """A plain-text table: value, mean ± stderr, per-step score and each fold's score."""
        K = self.fold_scores.shape[1]
        header = ["value", "mean", "stderr", "per step"] + [f"fold {k}" for k in range(K)]
        rows = []
        for i, v in enumerate(self.values):
            mark = " *" if i == self.best_index else ""
            row = [f"{v}{mark}", _fmt(self.mean[i]), _fmt(self.stderr[i]),
                   _fmt(self.per_step[i], 4)]
            row += [_fmt(x) + ("!" if n else "")
                    for x, n in zip(self.fold_scores[i], self.n_impossible[i], strict=True)]
            rows.append(row)
        widths = [max(len(r[c]) for r in [header] + rows) for c in range(len(header))]
        lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
        lines.append("  ".join("-" * w for w in widths))
        lines += ["  ".join(x.rjust(w) for x, w in zip(r, widths, strict=True)) for r in rows]
        sizes = ", ".join(str(len(f)) for f in self.folds)
        lines.append(f"* best: {self.best}   ({K} folds of {sizes} trajectories, "
                     f"{self.seconds:.1f} s)")
        n_bad = int(self.n_impossible.sum())
        if n_bad:
            lines.append(f"! {n_bad} held-out trajectory score(s) are -inf: impossible under "
                         f"the policy fitted on the other folds")
        return "\n".join(lines)


def _fmt(x: float, digits: int = 2) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "-inf" if x < 0 else "inf"
    return f"{x:.{digits}f}"


def trajectory_folds(n_trajectories: int, n_folds: int, seed: int | None = None) -> list[list[int]]:
    """Shuffle ``range(n_trajectories)`` with ``seed`` and cut it into ``min(n_folds, n)``
    folds of near-equal size (sizes differ by at most one; each fold sorted).

    Returns:
        K lists of trajectory indices that partition ``range(n_trajectories)``.
    """
    n = _integer(n_trajectories, "n_trajectories", 1)
    k = min(_integer(n_folds, "n_folds", 2), n)
    order = np.random.default_rng(seed).permutation(n)
    return [sorted(int(i) for i in part) for part in np.array_split(order, k)]


def score_trajectories(model: PolicyModel, demos: Demonstrations, policy) -> Tensor:
    """(B,) ``log p(y_b | policy)`` (``model.score``, on the model's own evidence choice);
    ``-inf`` for a trajectory impossible under the policy (where ``model.log_likelihood`` would
    raise :class:`pgm.ImpossibleData` for the whole batch)."""
    return model.score(demos, torch.as_tensor(policy)[None])[0]


def _held_out(model, train, test, prior, seed, em_kwargs) -> tuple[Tensor, EMResult]:
    fit = em(model, train, prior, seed=seed, **em_kwargs)
    return score_trajectories(fit.model, test, fit.policy), fit


def held_out_log_likelihood(model: PolicyModel, train: Demonstrations,
                            test: Demonstrations, prior: Prior | None = None,
                            **em_kwargs) -> float:
    """Fit on ``train`` by :func:`inference.em` and return ``sum_b log p(test_b | pi_hat)``.

    Args:
        model: the policy-recognition model.
        train, test: trajectories to fit on and to score (any numbers, any lengths).
        prior: the prior of the fit (None = Uniform, maximum likelihood).
        **em_kwargs: passed to :func:`inference.em` (``seed``, ``n_restarts``, ``max_iter``, ...).

    Returns:
        The held-out log-likelihood (a float); ``-inf``, with a ``RuntimeWarning`` that says how
        many test trajectories, when some test trajectory is impossible under the fitted policy.
    """
    unknown = sorted(set(em_kwargs) - set(EM_KWARGS) - {"seed"})
    if unknown:
        raise ModelError(f"unknown keyword argument(s) {unknown} for inference.em; allowed: "
                         f"{list(EM_KWARGS) + ['seed']}")
    seed = em_kwargs.pop("seed", None)
    scores, _ = _held_out(model, train, test, prior, seed, em_kwargs)
    n_bad = int(torch.isneginf(scores).sum())
    if n_bad:
        warnings.warn(f"{n_bad} of {len(test)} held-out trajectories are impossible under the "
                      f"fitted policy; the held-out log-likelihood is -inf", RuntimeWarning,
                      stacklevel=2)
    return float(scores.sum())


def _integer(value, name: str, low: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise ModelError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_selection_args(model, demos, make_prior, values, n_folds, seed, em_kwargs) -> list:
    if not isinstance(model, PolicyModel):
        raise ModelError(f"model must implement models.PolicyModel, got {type(model).__name__}")
    if not isinstance(demos, Demonstrations):
        raise ModelError(f"demos must be Demonstrations, got {type(demos).__name__}")
    model.check(demos)
    if len(demos) < 2:
        raise ModelError(f"cross-validation over trajectories needs at least 2 trajectories, got "
                         f"{len(demos)}; fix the hyperparameter instead, or record more "
                         f"demonstrations")
    if not callable(make_prior):
        raise ModelError(f"make_prior must be a callable value -> Prior, got "
                         f"{type(make_prior).__name__}")
    if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
        raise ModelError(f"values must be a sequence of candidate values, got {values!r}")
    values = list(values)
    if not values:
        raise ModelError("values is empty: give at least one candidate value")
    _integer(n_folds, "n_folds", 2)
    if seed is not None:
        _integer(seed, "seed", 0)
    unknown = sorted(set(em_kwargs) - set(EM_KWARGS))
    if unknown:
        raise ModelError(f"unknown keyword argument(s) {unknown} for inference.em; allowed: "
                         f"{list(EM_KWARGS)} (seed is cross_validate's own)")
    return values


def _make(make_prior, value) -> Prior | None:
    prior = make_prior(value)
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"make_prior({value!r}) returned a {type(prior).__name__}, not a "
                         f"models.priors.Prior (or None for Uniform)")
    return prior


def _splits(demos: Demonstrations, folds: list[list[int]]):
    """(training, held-out) demonstrations of each fold."""
    out = []
    for fold in folds:
        held = set(fold)
        out.append((demos[[b for b in range(len(demos)) if b not in held]], demos[fold]))
    return out


def cross_validate(model: PolicyModel, demos: Demonstrations,
                   make_prior: Callable[[object], Prior | None], values: Sequence, *,
                   n_folds: int = 5, seed: int | None = None, progress: bool = False,
                   **em_kwargs) -> SelectionResult:
    """K-fold cross-validation of a prior's hyperparameter over trajectories.

    The B trajectories are shuffled with ``seed`` and cut into ``K = min(n_folds, B)`` folds
    (:func:`trajectory_folds`). For each value ``v`` and fold ``k``, :func:`inference.em` fits
    ``make_prior(v)`` on the other folds and the fitted policy scores fold ``k`` by its exact
    log-likelihood (:func:`score_trajectories`; -inf for impossible trajectories, counted in
    ``n_impossible``).

    Args:
        model: the policy-recognition model.
        demos: B >= 2 trajectories.
        make_prior: ``value -> Prior`` (or None for Uniform), e.g.
            ``lambda beta: Potts(env.neighbors, beta)``.
        values: the V candidate values.
        n_folds: K >= 2 (capped at B; B = K is leave-one-trajectory-out).
        seed: shuffles the folds and seeds EM's random restarts (one seed for every fit).
        progress: a progress bar over the V * K fits.
        **em_kwargs: passed to :func:`inference.em` (``n_restarts``, ``max_iter``, ``tol``,
            ``soft_iter``, ``learn_initial``, ``engine``, ``init``, ...: :data:`EM_KWARGS`).

    Returns:
        :class:`SelectionResult` with ``fold_scores`` (V, K), ``mean`` and ``stderr`` (V,) and
        ``best``.

    Raises:
        ModelError: fewer than 2 trajectories, no values, n_folds < 2, a make_prior result that
            is not a Prior, an unknown EM keyword; :class:`pgm.ImpossibleData` (naming the value
            and fold) when EM cannot fit the training folds at all.
    """
    values = _check_selection_args(model, demos, make_prior, values, n_folds, seed, em_kwargs)
    start = time.perf_counter()
    folds = trajectory_folds(len(demos), n_folds, seed)
    K, V = len(folds), len(values)
    lengths = demos.lengths
    fold_steps = np.array([int(lengths[f].sum()) for f in folds], dtype=np.int64)
    scores = np.zeros((V, K))
    n_impossible = np.zeros((V, K), dtype=np.int64)
    splits = _splits(demos, folds)
    with tqdm(total=V * K, disable=not progress, desc="cross-validation", unit="fit",
              leave=False) as bar:
        for i, value in enumerate(values):
            prior = _make(make_prior, value)
            for k, (train, test) in enumerate(splits):
                try:
                    per_traj, _ = _held_out(model, train, test, prior, seed, em_kwargs)
                except ImpossibleData as exc:
                    raise ImpossibleData(f"value {value!r}, fold {k}: EM found no policy under "
                                         f"which the training folds are possible: {exc}") from exc
                n_impossible[i, k] = int(torch.isneginf(per_traj).sum())
                scores[i, k] = float(per_traj.sum())
                bar.update()
    return SelectionResult(values=values, fold_scores=scores, folds=folds, fold_steps=fold_steps,
                           n_impossible=n_impossible, seconds=time.perf_counter() - start)


def fit_with_selection(model: PolicyModel, demos: Demonstrations,
                       make_prior: Callable[[object], Prior | None], values: Sequence, *,
                       n_folds: int = 5, seed: int | None = None, progress: bool = False,
                       **em_kwargs) -> tuple[EMResult, SelectionResult]:
    """:func:`cross_validate`, then :func:`inference.em` on all of ``demos`` with the best value.

    Arguments as in :func:`cross_validate`. Returns ``(fit, selection)``: the
    :class:`~inference.EMResult` of the refit (policy (S,)) and the :class:`SelectionResult`.
    """
    selection = cross_validate(model, demos, make_prior, values, n_folds=n_folds, seed=seed,
                               progress=progress, **em_kwargs)
    fit = em(model, demos, _make(make_prior, selection.best), seed=seed, **em_kwargs)
    return fit, selection
