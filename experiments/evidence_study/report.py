"""Summaries, markdown and plots of the evidence study (reliability bins, log BF against N)."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

__all__ = ["reliability", "reliability_markdown", "tell_markdown", "tell_summary"]

#: Bin edges of the reliability table (10 equal bins of P(model 0 | y)).
EDGES = np.linspace(0.0, 1.0, 11)


def reliability(p: np.ndarray, truth0: np.ndarray) -> dict:
    """Binned predicted P(model 0 | y) against the observed frequency of model 0, with the
    binomial standard error ``sqrt(f (1 - f) / n)``; Brier score, mean log score, expected
    calibration error ``sum_bins n_b / n |mean p_b - f_b|``."""
    p, truth0 = np.asarray(p, dtype=float), np.asarray(truth0, dtype=float)
    idx = np.clip(np.digitize(p, EDGES[1:-1]), 0, len(EDGES) - 2)
    bins = []
    for b in range(len(EDGES) - 1):
        m = idx == b
        n = int(m.sum())
        if not n:
            continue
        f = float(truth0[m].mean())
        bins.append({"low": float(EDGES[b]), "high": float(EDGES[b + 1]), "n": n,
                     "predicted": float(p[m].mean()), "observed": f,
                     "stderr": math.sqrt(max(f * (1 - f), 1e-12) / n)})
    eps = 1e-12
    log_score = np.where(truth0 == 1, np.log(np.clip(p, eps, 1)), np.log(np.clip(1 - p, eps, 1)))
    ece = sum(b["n"] * abs(b["predicted"] - b["observed"]) for b in bins) / len(p)
    return {"n": len(p), "bins": bins, "brier": float(((p - truth0) ** 2).mean()),
            "log_score": float(log_score.mean()), "ece": float(ece),
            "accuracy": float(((p > 0.5) == (truth0 == 1)).mean())}


def reliability_markdown(name: str, summary: dict) -> str:
    """One pair's reliability: evidence and plug-in side by side."""
    lines = [f"### {name}: {summary['description']}", "",
             f"{summary['n']} data sets ({summary['n'] // 2} from each model). "
             f"Evidence: ECE {summary['evidence']['ece']:.3f}, Brier "
             f"{summary['evidence']['brier']:.3f}, log score "
             f"{summary['evidence']['log_score']:.3f}. Plug-in ({summary['plugin_name']}): "
             f"ECE {summary['plugin']['ece']:.3f}, Brier {summary['plugin']['brier']:.3f}, "
             f"log score {summary['plugin']['log_score']:.3f}.", "",
             "| P(model 0 \\| y) bin | evidence: n | mean predicted | observed ± se | "
             "plug-in: n | mean predicted | observed ± se |", "|---|---|---|---|---|---|---|"]
    by_bin = defaultdict(dict)
    for key in ("evidence", "plugin"):
        for b in summary[key]["bins"]:
            by_bin[(b["low"], b["high"])][key] = b
    for (lo, hi), row in sorted(by_bin.items()):
        cells = [f"[{lo:.1f}, {hi:.1f})"]
        for key in ("evidence", "plugin"):
            b = row.get(key)
            cells += ([str(b["n"]), f"{b['predicted']:.3f}",
                       f"{b['observed']:.3f} ± {b['stderr']:.3f}"] if b else ["0", "", ""])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tell_summary(records: list[dict]) -> dict:
    """question -> N -> mean log BF, its standard error over seeds, the mean estimator error,
    and the fraction of data sets whose log BF favours the truth (> 0) and decides (> 3)."""
    groups = defaultdict(list)
    for r in records:
        groups[(r["question"], r["n_traj"])].append(r)
    out = defaultdict(dict)
    for (q, n), rs in sorted(groups.items()):
        bf = np.array([r["log_bf"] for r in rs])
        out[q][n] = {"mean": float(bf.mean()),
                     "stderr": float(bf.std(ddof=1) / math.sqrt(len(bf))) if len(bf) > 1 else 0.0,
                     "estimator_stderr": float(np.mean([r["stderr"] for r in rs])),
                     "favours_truth": float((bf > 0).mean()), "decisive": float((bf > 3).mean()),
                     "seeds": len(rs), "methods": sorted({m for r in rs for m in r["methods"]})}
    return dict(out)


def tell_markdown(summary: dict, questions: dict) -> str:
    lines = []
    for q, per_n in summary.items():
        lines += [f"### {q}", "", questions[q]["text"], "",
                  "| N trajectories | mean log BF ± se (seeds) | mean estimator se | "
                  "log BF > 0 | log BF > 3 | method |", "|---|---|---|---|---|---|"]
        for n, s in per_n.items():
            lines.append(f"| {n} | {s['mean']:.2f} ± {s['stderr']:.2f} ({s['seeds']}) | "
                         f"{s['estimator_stderr']:.3f} | {s['favours_truth']:.0%} | "
                         f"{s['decisive']:.0%} | {', '.join(s['methods'])} |")
        lines.append("")
    return "\n".join(lines)


def plot(calibration: dict, tell: dict, path) -> None:
    """Reliability diagrams (one per pair) and log BF against N; written to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(calibration) + (1 if tell else 0)
    fig, axes = plt.subplots(1, n, figsize=(4 * n, 3.8))
    axes = np.atleast_1d(axes)
    for ax, (name, s) in zip(axes, calibration.items(), strict=False):
        for key, style in (("evidence", "o-"), ("plugin", "s--")):
            b = s[key]["bins"]
            ax.errorbar([x["predicted"] for x in b], [x["observed"] for x in b],
                        yerr=[2 * x["stderr"] for x in b], fmt=style, capsize=2,
                        label=f"{key} (ECE {s[key]['ece']:.2f})")
        ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
        ax.set(title=name, xlabel="predicted P(model 0 | y)", ylabel="observed frequency")
        ax.legend(fontsize=7)
    if tell:
        ax = axes[-1]
        for q, per_n in tell.items():
            ns = list(per_n)
            ax.errorbar(ns, [per_n[k]["mean"] for k in ns],
                        yerr=[2 * per_n[k]["stderr"] for k in ns], fmt="o-", capsize=2, label=q)
        ax.set(xscale="log", xlabel="N trajectories", ylabel="log BF for the truth (± 2 se)")
        ax.axhline(0, color="grey", lw=0.8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
