"""The markdown report of a study's records: the tables, with the invocations that fitted them.

:func:`build_report` is pure (records and the run log in, markdown out); every cell is a mean
± standard error over seeds, or a median for wall times.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from .config import Study
from .problems import available_priors
from .prose import FAIRNESS, header, setup

#: (record key, column label) of the main tables; accuracies with undetermined states at chance
COLUMNS = (("acc_visited", "visited"), ("acc_unvisited", "unvisited"),
           ("acc_none", "unvisited, zero evidence"), ("acc_faint", "unvisited, faint"),
           ("acc_some", "unvisited, some evidence"))
TAIL = (("heldout_ll_per_step", "held-out LL / step"), ("total_seconds", "fit s (median)"))
#: the state classes as fractions of all states
FRACTIONS = (("n_visited", "visited"), ("n_none", "unvisited, zero evidence"),
             ("n_faint", "unvisited, faint (< 0.1)"), ("n_some", "unvisited, some (>= 0.1)"))


def value(rec: dict, key: str) -> float:
    """A record's field as a float (NaN when missing or null; "inf" strings parsed)."""
    v = rec.get(key)
    return math.nan if v is None else float(v)


def mean_se(xs) -> tuple[float, float, int]:
    """(mean, standard error, count) of the non-NaN values (NaN s.e. for fewer than two)."""
    xs = np.asarray([x for x in xs if not math.isnan(x)], dtype=float)
    if len(xs) == 0:
        return math.nan, math.nan, 0
    se = xs.std(ddof=1) / math.sqrt(len(xs)) if len(xs) > 1 else math.nan
    return float(xs.mean()), float(se), len(xs)


def cell(xs, total: int, digits: int = 3) -> str:
    """"mean ± s.e." of ``xs``, with "(k)" when only k of ``total`` seeds had a value."""
    m, se, k = mean_se(xs)
    if k == 0:
        return "—"
    text = f"{m:.{digits}f}" + (f" ± {se:.{digits}f}" if not math.isnan(se) else "")
    return text + (f" ({k})" if k != total else "")


def group(records: list[dict]) -> dict:
    """(size, expert, n_traj, prior) -> the records without an error."""
    out = defaultdict(list)
    for rec in records:
        if "error" not in rec:
            out[rec["size"], rec["expert"], rec["n_traj"], rec["prior"]].append(rec)
    return out


def _notes(recs: list[dict], prior: str) -> str:
    notes = []
    if prior == "potts-cv":
        betas = [r["beta"] for r in recs if "beta" in r]
        notes.append(f"beta {np.mean(betas):.2f} (median {np.median(betas):.1f})")
    if prior == "goal-marginal":
        found = [r["goal_found"] for r in recs if r.get("goal_found") is not None]
        text = f"{recs[0].get('n_goals')} goals"
        if found and recs[0]["expert"] == "goal":
            text += f"; MAP goal right {np.mean(found):.0%}"
        notes.append(text)
    tie, _, _ = mean_se([value(r, "undetermined_unvisited") for r in recs])
    if tie > 0:
        share = f"{tie:.0%}" if tie >= 0.01 else f"{tie:.1%}"
        notes.append(f"undetermined on {share} of unvisited states (scored at chance)")
    return "; ".join(notes)


def panel(study: Study, groups: dict, n: int, kind: str) -> list[str]:
    """The table of one grid size and expert: a row per N and prior."""
    columns = list(COLUMNS) + ([("sp_unvisited", "shortest-path, unvisited")]
                               if kind == "goal" else []) + list(TAIL)
    labels = ["N", "prior"] + [label for _, label in columns] + ["notes"]
    lines = ["| " + " | ".join(labels) + " |", "|" + "|".join(["---"] * len(labels)) + "|"]
    for N in study.n_traj_for(n):
        for prior in available_priors(kind):
            recs = groups.get((n, kind, N, prior), [])
            if prior not in study.priors or not recs:
                continue
            cells = [str(N), "uniform (ML)" if prior == "uniform" else prior]
            for key, _ in columns:
                xs = [value(r, key) for r in recs]
                cells.append(f"{np.median(xs):.2f}" if key == "total_seconds"
                             else cell(xs, len(recs)))
            lines.append("| " + " | ".join(cells + [_notes(recs, prior)]) + " |")
    return lines


def _one_per_data_set(groups: dict, n: int, kind: str, N: int) -> list[dict]:
    """One record per seed of a data set (its state classes are the same for every prior)."""
    by_seed = {}
    for (n_, kind_, N_, _), recs in groups.items():
        if (n_, kind_, N_) == (n, kind, N):
            by_seed.update({r["seed"]: r for r in recs if r["seed"] not in by_seed})
    return list(by_seed.values())


def evidence_table(study: Study, groups: dict) -> list[str]:
    """Per grid, expert and N: the fraction of all states in each evidence class."""
    labels = ["grid", "expert", "N"] + [label for _, label in FRACTIONS]
    lines = ["| " + " | ".join(labels) + " |", "|" + "|".join(["---"] * len(labels)) + "|"]
    for n in study.sizes:
        for kind in study.experts:
            for N in study.n_traj_for(n):
                recs = _one_per_data_set(groups, n, kind, N)
                if recs:
                    cells = [cell([value(r, key) / r["n_states"] for r in recs], len(recs))
                             for key, _ in FRACTIONS]
                    lines.append(f"| {n}x{n} | {kind} | {N} | " + " | ".join(cells) + " |")
    return lines


ML_COLUMNS = (("acc_unvisited", "fair: unvisited"), ("raw_unvisited", "raw: unvisited"),
              ("raw_none", "raw: zero evidence"), ("raw_faint", "raw: faint"),
              ("undetermined_unvisited", "undetermined share of unvisited"))


def ml_table(study: Study, groups: dict) -> list[str]:
    """Maximum likelihood's fair accuracy beside its raw tie-break numbers."""
    goal = "goal" in study.experts
    columns = list(ML_COLUMNS) + ([("sp_unvisited", "fair: shortest-path"),
                                   ("sp_unvisited_raw", "raw: shortest-path")] if goal else [])
    labels = ["grid", "expert", "N"] + [label for _, label in columns]
    lines = ["| " + " | ".join(labels) + " |", "|" + "|".join(["---"] * len(labels)) + "|"]
    for n in study.sizes:
        for kind in study.experts:
            for N in study.n_traj_for(n):
                recs = groups.get((n, kind, N, "uniform"), [])
                if recs:
                    cells = [cell([value(r, key) for r in recs], len(recs)) for key, _ in columns]
                    lines.append(f"| {n}x{n} | {kind} | {N} | " + " | ".join(cells) + " |")
    return lines


def _best(groups: dict, n: int, kind: str, N: int, key: str) -> str:
    """The prior with the best mean ``key`` and its paired margin over the runner-up."""
    stats = []
    for prior in available_priors(kind):
        by_seed = {r["seed"]: value(r, key) for r in groups.get((n, kind, N, prior), [])}
        m, _, k = mean_se(list(by_seed.values()))
        if k:
            stats.append((m, prior, by_seed))
    if len(stats) < 2:
        return "—"
    stats.sort(key=lambda x: -x[0])
    (_, p1, s1), (_, p2, s2) = stats[0], stats[1]
    d, se, _ = mean_se([s1[k] - s2[k] for k in s1 if k in s2])
    return f"{p1} (+{d:.3f} ± {se:.3f} over {p2})"


def winners(study: Study, groups: dict, key: str = "acc_unvisited",
            experts=None) -> list[str]:
    """Per grid, expert and N: the best prior by ``key`` (mean ± s.e. of the per-seed
    difference from the runner-up, both fitted on the same data)."""
    lines = ["| grid | expert | " + " | ".join(f"N={N}" for N in study.all_n_traj) + " |",
             "|---|---|" + "|".join(["---"] * len(study.all_n_traj)) + "|"]
    for n in study.sizes:
        for kind in experts or study.experts:
            row = [f"{n}x{n}", kind] + [_best(groups, n, kind, N, key) if N in
                                        study.n_traj_for(n) else "—" for N in study.all_n_traj]
            lines.append("| " + " | ".join(row) + " |")
    return lines


def build_report(study: Study, records: list[dict], log: list[dict], command: str,
                 reduction: str = "") -> str:
    """The markdown report of ``records`` (those ``study`` covers), fitted by the ``log``'s
    invocations, written by ``command``."""
    records = [r for r in records if study.covers(r)]
    groups = group(records)
    errors = [r for r in records if "error" in r]
    lines = header(study, records, log, command) + setup(study, reduction)
    lines += ["", "## How to read the accuracies", "", FAIRNESS]
    for n in study.sizes:
        for kind in study.experts:
            lines += ["", f"## {n}x{n}, {kind} expert", ""] + panel(study, groups, n, kind)
    lines += ["", "## States by evidence", "",
              "Fraction of all states in each class (the same data sets for every prior).", ""]
    lines += evidence_table(study, groups)
    lines += ["", "## Maximum likelihood: fair score and raw tie-break", "",
              "*Raw* numbers score the action EM reports at undetermined states (its tie-break, "
              "action 0, \"up\") as if it were an estimate: they measure how often the expert "
              "happens to go up, not what the data say, and are shown only to compare with the "
              "earlier run.", ""]
    lines += ml_table(study, groups)
    lines += ["", "## Best prior on unvisited states", "",
              "The prior with the highest mean (fair) accuracy on unvisited states, and its "
              "margin over the runner-up: mean ± standard error of the per-seed difference "
              "(both fitted on the same data).", ""] + winners(study, groups)
    if "goal" in study.experts:
        lines += ["", "The same for goal experts by shortest-path accuracy on unvisited states "
                  "(any action that moves one step closer to the goal counts):", ""]
        lines += winners(study, groups, "sp_unvisited", ["goal"])
    if errors:
        lines += ["", f"## Failed fits ({len(errors)})", ""]
        lines += [f"- {r['size']}x{r['size']} {r['expert']} N={r['n_traj']} seed={r['seed']} "
                  f"{r['prior']}: {r['error']}" for r in errors[:20]]
    return "\n".join(lines) + "\n"
