"""The result of :func:`inference.compare`: evidence, Bayes factors and model probabilities.

For candidates ``m`` with log evidence ``l_m = log p(y | m)`` (standard error ``se_m``, 0 when
exact) and model prior ``p(m)``:

* ``log p(m | y) = log p(m) + l_m - logsumexp_k (log p(k) + l_k)``;
* ``log BF(a, b) = l_a - l_b`` with ``se = sqrt(se_a^2 + se_b^2)`` (independent estimates);
* the standard error of ``p(m | y)`` by the delta method,
  ``var p_m = sum_j (p_m (delta_mj - p_j) se_j)^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pgm.errors import ModelError

__all__ = ["Comparison", "LogBayesFactor"]


class LogBayesFactor(float):
    """``log p(y | a) - log p(y | b)`` (a float) with its standard error ``.stderr``."""

    stderr: float

    def __new__(cls, value: float, stderr: float):
        out = super().__new__(cls, value)
        out.stderr = float(stderr)
        return out

    def __neg__(self) -> LogBayesFactor:
        return LogBayesFactor(-float(self), self.stderr)

    def __repr__(self) -> str:
        return f"LogBayesFactor({float(self):.4f} ± {self.stderr:.4f})"


def _logsumexp(values) -> float:
    top = max(values)
    if top == -math.inf:
        return -math.inf
    return top + math.log(sum(math.exp(v - top) for v in values))


@dataclass
class Comparison:
    """Candidates scored by their evidence (module docstring).

    Attributes:
        names: the candidates, in the order given.
        log_evidence: name -> ``log p(y | model, prior)`` (the policy integrated out).
        stderr: name -> its standard error (0 for exact).
        methods: name -> the evidence method used (``"exact"``, ``"chib"``, ...).
        log_model_prior: name -> ``log p(m)`` (normalised; uniform unless given).
        predictive: name -> Bayesian held-out predictive log-likelihood summed over the K folds,
            ``sum_k log p(y_k | y_{-k}, m)`` (posterior-averaged), or None when not computed.
        predictive_stderr: name -> its standard error over folds (and Monte Carlo), or None.
        predictive_folds: name -> the K per-fold values; folds: the K lists of trajectories.
        descriptions: name -> ``{"model": describe(), "prior": describe()}``.
        diagnostics: name -> the evidence estimator's diagnostics.
        seconds: wall time.
    """

    names: list[str]
    log_evidence: dict[str, float]
    stderr: dict[str, float]
    methods: dict[str, str]
    log_model_prior: dict[str, float]
    predictive: dict[str, float] | None = None
    predictive_stderr: dict[str, float] | None = None
    predictive_folds: dict[str, list[float]] | None = None
    folds: list[list[int]] | None = None
    descriptions: dict[str, dict] = field(default_factory=dict)
    diagnostics: dict[str, dict] = field(default_factory=dict)
    seconds: float = 0.0

    # ------------------------------------------------------------------ probabilities
    @property
    def log_probabilities(self) -> dict[str, float]:
        """name -> ``log p(m | y)``."""
        joint = {n: self.log_model_prior[n] + self.log_evidence[n] for n in self.names}
        norm = _logsumexp(list(joint.values()))
        return {n: joint[n] - norm for n in self.names}

    @property
    def probabilities(self) -> dict[str, float]:
        """name -> posterior model probability ``p(m | y)`` (they sum to one)."""
        return {n: math.exp(v) for n, v in self.log_probabilities.items()}

    @property
    def probability_stderr(self) -> dict[str, float]:
        """name -> standard error of ``p(m | y)`` from the evidence errors (delta method)."""
        p = self.probabilities
        out = {}
        for m in self.names:
            var = sum((p[m] * ((m == j) - p[j]) * self.stderr[j]) ** 2 for j in self.names)
            out[m] = math.sqrt(var)
        return out

    @property
    def best(self) -> str:
        """The candidate of highest posterior probability (the first among ties)."""
        lp = self.log_probabilities
        return max(self.names, key=lambda n: (lp[n], -self.names.index(n)))

    def log_bayes_factor(self, a: str, b: str) -> LogBayesFactor:
        """``log p(y | a) - log p(y | b)`` with ``.stderr`` (module docstring)."""
        for name in (a, b):
            if name not in self.log_evidence:
                raise KeyError(f"no candidate {name!r}; the candidates are {self.names}")
        se = math.hypot(self.stderr[a], self.stderr[b])
        return LogBayesFactor(self.log_evidence[a] - self.log_evidence[b], se)

    # ------------------------------------------------------------------ display
    def rows(self) -> list[dict]:
        """One dict per candidate (the table's columns), best first."""
        best, p, pse = self.best, self.probabilities, self.probability_stderr
        order = sorted(self.names, key=lambda n: -self.log_probabilities[n])
        out = []
        for n in order:
            bf = self.log_bayes_factor(n, best)
            row = {"candidate": n, "method": self.methods[n], "log_evidence":
                   self.log_evidence[n], "stderr": self.stderr[n], "log_bf_vs_best": float(bf),
                   "log_bf_stderr": bf.stderr, "probability": p[n], "probability_stderr": pse[n]}
            if self.predictive is not None:
                row["predictive"] = self.predictive[n]
                row["predictive_stderr"] = self.predictive_stderr[n]
            out.append(row)
        return out

    def table(self) -> str:
        """A plain-text table: log evidence ± se, log BF against the best ± se, probability."""
        header = ["candidate", "method", "log evidence", "log BF vs best", "P(m | y)"]
        if self.predictive is not None:
            header.append(f"held-out ({len(self.folds)} folds)")
        lines = []
        for r in self.rows():
            cells = [r["candidate"], r["method"], _pm(r["log_evidence"], r["stderr"]),
                     _pm(r["log_bf_vs_best"], r["log_bf_stderr"]),
                     _pm(r["probability"], r["probability_stderr"], 3)]
            if self.predictive is not None:
                cells.append(_pm(r["predictive"], r["predictive_stderr"]))
            lines.append(cells)
        widths = [max(len(x) for x in col) for col in zip(header, *lines, strict=True)]
        fmt = [header] + lines
        text = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                          for i, (c, w) in enumerate(zip(row, widths, strict=True)))
                for row in fmt]
        text.insert(1, "  ".join("-" * w for w in widths))
        prior = "uniform" if len(set(self.log_model_prior.values())) == 1 else "as given"
        text.append(f"best: {self.best}; model prior {prior}; {self.seconds:.1f} s")
        return "\n".join(text)

    def __str__(self) -> str:
        return self.table()

    def plot(self, ax=None):
        """Log Bayes factor against the best with 2-standard-error bars, and the probabilities
        (and the held-out predictive, when computed) beside it. Returns the figure."""
        import matplotlib.pyplot as plt

        rows = self.rows()[::-1]
        n_panels = 3 if self.predictive is not None else 2
        if ax is None:
            fig, axes = plt.subplots(1, n_panels, figsize=(3.6 * n_panels, 0.5 * len(rows) + 1.6),
                                     sharey=True)
        else:
            axes, fig = list(ax), list(ax)[0].figure
        y = range(len(rows))
        axes[0].errorbar([r["log_bf_vs_best"] for r in rows], y, fmt="o",
                         xerr=[2 * r["log_bf_stderr"] for r in rows], capsize=3)
        axes[0].axvline(0, color="grey", lw=0.8)
        axes[0].set(yticks=list(y), yticklabels=[r["candidate"] for r in rows],
                    xlabel="log BF against the best (± 2 se)")
        axes[1].barh(list(y), [r["probability"] for r in rows],
                     xerr=[2 * r["probability_stderr"] for r in rows], color="tab:blue")
        axes[1].set(xlim=(0, 1), xlabel="P(m | y)")
        if n_panels == 3:
            axes[2].errorbar([r["predictive"] for r in rows], y, fmt="s", color="tab:green",
                             xerr=[2 * r["predictive_stderr"] for r in rows], capsize=3)
            axes[2].set(xlabel="held-out log p(y_k | y_-k) (± 2 se)")
        fig.tight_layout()
        return fig

    # ------------------------------------------------------------------ files
    def save(self, path) -> object:
        """Write the comparison as a result file (:func:`inference.save`, kind
        ``"comparison"``; :func:`inference.load` reads it back). The file's ``model`` entry is
        the first candidate's model; every candidate's description is in the result."""
        from models.recognition import model_from_description

        from ..results import save

        first = self.descriptions.get(self.names[0], {}).get("model")
        if first is None:
            raise ModelError("cannot save this comparison: it has no model descriptions (it was "
                             "not made by inference.compare)")
        return save(path, self, model_from_description(first))


def _pm(value: float, se: float, digits: int = 2) -> str:
    if math.isinf(value):
        return "-inf" if value < 0 else "inf"
    if se == 0:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {se:.{digits}f}"
