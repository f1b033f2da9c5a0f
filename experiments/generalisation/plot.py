"""The study's plot: fair accuracy on unvisited states against N, a panel per grid and expert
(maximum likelihood's raw tie-break dashed beside it)."""

from __future__ import annotations

import math
from pathlib import Path

from .config import PRIORS, Study
from .problems import available_priors
from .report import group, mean_se, value


def _series(study: Study, groups: dict, n: int, kind: str, prior: str, key: str):
    """(xs, means, standard errors) of ``key`` over N (x dodged a little per prior)."""
    xs, ms, ses = [], [], []
    k = PRIORS.index(prior)
    for N in study.n_traj_for(n):
        m, se, cnt = mean_se([value(r, key) for r in groups.get((n, kind, N, prior), [])])
        if cnt:
            xs.append(N * (1 + 0.03 * (k - 2)))
            ms.append(m)
            ses.append(0.0 if math.isnan(se) else se)
    return xs, ms, ses


def _panel(ax, study: Study, groups: dict, n: int, kind: str) -> None:
    from matplotlib.ticker import NullFormatter

    for prior in available_priors(kind):
        if prior not in study.priors:
            continue
        color = f"C{PRIORS.index(prior)}"
        xs, ms, ses = _series(study, groups, n, kind, prior, "acc_unvisited")
        if xs:
            ax.errorbar(xs, ms, yerr=ses, marker="o", ms=4, capsize=3, label=prior, color=color)
        if prior == "uniform":
            xs, ms, _ = _series(study, groups, n, kind, prior, "raw_unvisited")
            ax.plot(xs, ms, ls="--", color=color, alpha=0.6, label="uniform, raw tie-break")
    ax.axhline(0.25, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xticks(study.n_traj_for(n))
    ax.set_xticklabels([str(x) for x in study.n_traj_for(n)])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_title(f"{n}x{n}, {kind} expert")
    ax.set_xlabel("N trajectories")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot(study: Study, records: list[dict], path: Path) -> Path:
    """Write the figure to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = group([r for r in records if study.covers(r)])
    rows, cols = len(study.sizes), len(study.experts)
    fig, axes = plt.subplots(rows, cols, squeeze=False, figsize=(5.2 * cols, 3.8 * rows),
                             sharey=True)
    for i, n in enumerate(study.sizes):
        for j, kind in enumerate(study.experts):
            _panel(axes[i, j], study, groups, n, kind)
        axes[i, 0].set_ylabel("accuracy on unvisited states")
    fig.suptitle(f"Generalisation off the data (undetermined states at chance; mean ± s.e. "
                 f"over {study.seeds} seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
