"""The workloads W1-W5. Each is a function ``(Config) -> dict`` run in its own process.

A result dict holds ``cases``: for each, our timing and each peer's timing on the same inputs
with the ratio peer/ours and the agreement of the log-likelihoods; ``info`` (sizes, per-step
times, GFLOP/s, scaling fits), ``metrics`` (the numbers the targets are judged on), ``memory``
(peak RSS per phase, MiB) and ``notes``. Peers too slow to run at full size run on a prefix of
the data and are scaled linearly (marked ``extrapolated``); their log-likelihood is compared
with ours on that same prefix.
"""

from __future__ import annotations

import math
import sys
import time
from contextlib import nullcontext as _nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import pgm

from . import TITLES
from . import engines as E
from ._timing import Phase, Timing, measure, rel_diff
from .problems import ChainProblem, gridworld, random_dense, renormalised


@dataclass
class Config:
    quick: bool = False
    repeat: int = 3
    #: seconds one measurement (warm-up excluded) may take before fewer runs are made
    budget: float = 60.0


def log(msg: str) -> None:
    print(f"  [{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _kind(log_trans) -> str:
    if isinstance(log_trans, torch.Tensor):
        return "dense"
    K = getattr(getattr(log_trans, "index", None), "shape", (0, "?"))[1]
    return f"{type(log_trans).__name__} (K = {K})"


class Result:
    """Collects one workload's numbers (see the module docstring)."""

    def __init__(self, name: str, cfg: Config, setup: str):
        self.data: dict[str, Any] = {
            "workload": name, "title": TITLES[name], "setup": setup, "quick": cfg.quick,
            "repeat": cfg.repeat, "cases": [], "info": {}, "metrics": {}, "memory": {},
            "notes": []}
        self.memory = self.data["memory"]
        self.info = self.data["info"]
        self.metrics = self.data["metrics"]

    def phase(self, name: str) -> Phase:
        return Phase(self.memory, name)

    def note(self, text: str) -> None:
        self.data["notes"].append(text)

    def case(self, name: str, ours: Timing, engine: str, log_lik: float | None = None,
             phase: str | None = None) -> dict:
        case = {"case": name, "engine": engine, "ours": ours.as_dict(), "log_lik": log_lik,
                "memory": phase, "peers": []}
        self.data["cases"].append(case)
        log(f"{name}: ours ({engine}) {ours.seconds:.4g} s")
        return case

    def peer(self, case: dict, name: str, timing: Timing, log_lik: float | None = None,
             ours_log_lik: float | None = None, checks: dict | None = None,
             phase: str | None = None) -> dict:
        """Add a peer; its log-likelihood is compared with ``ours_log_lik`` (default the case's,
        or pass ours on the peer's sub-problem)."""
        ref = case["log_lik"] if ours_log_lik is None else ours_log_lik
        peer = {"peer": name, "timing": timing.as_dict(),
                "ratio": timing.seconds / case["ours"]["seconds"],
                "rel_diff": None if log_lik is None or ref is None else rel_diff(ref, log_lik),
                "checks": checks or {}, "memory": phase}
        case["peers"].append(peer)
        extra = f" ({timing.extrapolated})" if timing.extrapolated else ""
        diff = "" if peer["rel_diff"] is None else f", rel diff {peer['rel_diff']:.1e}"
        log(f"  {name}: {timing.seconds:.4g} s{extra}, ratio {peer['ratio']:.3g}{diff}")
        return peer


def _hmm_peers(r: Result, cases: list[dict], p: ChainProblem, cfg: Config, *,
               posterior: bool = True, xi: bool = False, loglik_case: dict | None = None,
               n: int | None = None, T: int | None = None, ours_post=None) -> dict:
    """hmmlearn's score_samples (and its xi E-step) as peers of the posterior ``cases``, and
    score as the peer of ``loglik_case``, on the first ``n`` trajectories x ``T`` steps scaled
    to the whole problem. Returns the timings by name."""
    B, T_full = p.observations.shape
    n_run = B if n is None else min(n, B)
    T_run = T_full if T is None else min(T, T_full)
    scale = B * T_full / (n_run * T_run)
    how = None if scale == 1 else (f"extrapolated x{scale:.4g} from {n_run} trajectories x "
                                   f"{T_run} steps (linear in steps)")
    ours_sub = None
    if how is not None:
        ours_sub = E.ours_loglik(p, "auto", n_run, T_run)
    S = p.emission.shape[0]
    out = {}

    def timing(t: Timing) -> Timing:
        return t if how is None else t.scaled(scale, how)

    if loglik_case is not None:
        m = E.hmm_model(p)
        with r.phase("hmmlearn score"):
            t, ll = measure(lambda: E.hmm_score(m, p, n_run, T_run), cfg.repeat,
                            warmup=0, budget=cfg.budget)
        out["score"] = timing(t)
        r.peer(loglik_case, "hmmlearn score", timing(t), ll, ours_sub, phase="hmmlearn score")
    if posterior:
        m = E.hmm_model(p)
        with r.phase("hmmlearn score_samples"):
            t, (ll, gamma) = measure(lambda: E.hmm_posterior(m, p, n_run, T_run), cfg.repeat,
                                     warmup=0, budget=cfg.budget)
        checks = {}
        if ours_post is not None and how is None:
            checks["max |marginal diff|"] = E.max_abs(
                gamma, ours_post.state_marginals.reshape(-1, S).numpy())
        out["score_samples"] = timing(t)
        for case in cases:
            r.peer(case, "hmmlearn score_samples", timing(t), ll, ours_sub, checks,
                   phase="hmmlearn score_samples")
    if xi:
        m = E.hmm_model(p, params="st")
        with r.phase("hmmlearn E-step (xi)"):
            t, (ll, stats) = measure(lambda: E.hmm_estep(m, p, n_run, T_run), cfg.repeat,
                                     warmup=0, budget=cfg.budget)
        checks = {}
        if ours_post is not None and how is None:
            counts = E.dense_counts(ours_post.transition_counts).numpy()
            checks["max |count diff| / max count"] = \
                E.max_abs(stats["trans"], counts) / max(float(np.abs(counts).max()), 1e-300)
        out["estep"] = timing(t)
        for case in cases:
            r.peer(case, "hmmlearn E-step (xi)", timing(t), ll, ours_sub, checks,
                   phase="hmmlearn E-step (xi)")
    return out


class _Counter:
    """Counts and times calls of pgm.expected_counts / pgm.log_likelihood (patched in place:
    inference.em and inference.scoring look them up on the pgm module at call time)."""

    names = ("expected_counts", "log_likelihood")

    def __init__(self):
        self.calls = dict.fromkeys(self.names, 0)
        self.seconds = dict.fromkeys(self.names, 0.0)
        self.saved = {}

    def reset(self):
        for name in self.names:
            self.calls[name], self.seconds[name] = 0, 0.0

    def __enter__(self):
        for name in self.names:
            original = getattr(pgm, name)
            self.saved[name] = original

            def wrapped(*args, _name=name, _original=original, **kwargs):
                start = time.perf_counter()
                try:
                    return _original(*args, **kwargs)
                finally:
                    self.calls[_name] += 1
                    self.seconds[_name] += time.perf_counter() - start
            setattr(pgm, name, wrapped)
        return self

    def __exit__(self, *exc):
        for name, original in self.saved.items():
            setattr(pgm, name, original)
        return False


# ------------------------------------------------------------------------------------- W1
def w1(cfg: Config) -> dict:
    n, B, T = (8, 10, 30) if cfg.quick else (20, 50, 100)
    p = gridworld(n, B, T)
    r = Result("W1", cfg, p.label)
    auto = _kind(p.log_trans("auto"))
    r.info["our transitions (auto)"] = auto
    r.info["setup seconds"] = {k: round(v, 3) for k, v in p.setup.items()}

    with r.phase("ours E-step (auto)"):
        t, post = measure(lambda: E.ours_posterior(p, "auto"), cfg.repeat, budget=cfg.budget)
    ll = float(post.log_likelihood.sum())
    estep_cases = [r.case("E-step (forward-backward)", t, f"auto: {auto}", ll,
                          "ours E-step (auto)")]
    for variant in ("dense", "sparse"):
        if variant not in p.transitions or _kind(p.log_trans(variant)) == auto:
            continue
        with r.phase(f"ours E-step ({variant})"):
            tv, pv = measure(lambda v=variant: E.ours_posterior(p, v), cfg.repeat,
                             budget=cfg.budget)
        estep_cases.append(r.case(f"E-step (forward-backward), {variant}", tv,
                                  _kind(p.log_trans(variant)),
                                  float(pv.log_likelihood.sum()), f"ours E-step ({variant})"))
    with r.phase("ours E-step, sparse evidence"):
        ts, stats = measure(lambda: E.ours_sparse_evidence(p), cfg.repeat, budget=cfg.budget)
    estep_cases.append(r.case("E-step (expected counts), sparse evidence", ts,
                              f"auto: {auto}, pgm.SparseEvidence",
                              float(stats.log_likelihood.sum()),
                              "ours E-step, sparse evidence"))
    with r.phase("ours log-likelihood"):
        tl, ll_only = measure(lambda: E.ours_loglik(p, "auto"), cfg.repeat, budget=cfg.budget)
    ll_case = r.case("log-likelihood (forward)", tl, f"auto: {auto}", ll_only,
                     "ours log-likelihood")
    hm = _hmm_peers(r, estep_cases, p, cfg, xi=True, loglik_case=ll_case, ours_post=post)

    # full EM fit
    from inference.em import em

    with _Counter() as counter:
        def fit():
            counter.reset()
            return em(p.model, p.demos, n_restarts=1, seed=0)
        with r.phase("ours EM"):
            t_em, res = measure(fit, cfg.repeat, warmup=0, budget=cfg.budget)
    n_e = counter.calls["expected_counts"]
    r.info["EM"] = {
        "E-steps (expected_counts calls)": n_e,
        "soft iterations": len(res.soft_history), "hard iterations (n_iter)": res.n_iter,
        "converged": bool(res.converged),
        "log_likelihood calls (polish scoring)": counter.calls["log_likelihood"],
        "seconds in expected_counts": round(counter.seconds["expected_counts"], 3),
        "seconds in log_likelihood": round(counter.seconds["log_likelihood"], 3),
        "seconds elsewhere (M-steps, potentials, bookkeeping)": round(
            t_em.runs[-1] - counter.seconds["expected_counts"]
            - counter.seconds["log_likelihood"], 3),
        "mean seconds per E-step inside EM": round(
            counter.seconds["expected_counts"] / max(n_e, 1), 4)}
    em_case = r.case(f"EM fit ({n_e} E-steps)", t_em, "inference.em, n_restarts=1",
                     float(res.log_likelihood), "ours EM")
    # the fitted policy's log-likelihood by hmmlearn: the EM result is checked too
    fitted = E.hmm_model(p)
    fitted.transmat_ = renormalised(p.model.transition_matrix(res.policy).numpy())
    ll_fit = E.hmm_score(fitted, p)
    for key, label in (("score_samples", "hmmlearn score_samples"),
                       ("estep", "hmmlearn E-step (xi)")):
        r.peer(em_case, f"{label} x {n_e}",
               hm[key].scaled(n_e, f"computed: hmmlearn's E-step time x {n_e} E-steps"),
               ll_fit)
    r.metrics = r.data["metrics"] = {
        "estep_ratio": estep_cases[0]["peers"][0]["ratio"],
        "estep_ratio_xi": estep_cases[0]["peers"][1]["ratio"],
        "loglik_ratio": ll_case["peers"][0]["ratio"],
        "em_ratio": em_case["peers"][0]["ratio"],
        "em_ratio_xi": em_case["peers"][1]["ratio"],
        "em_seconds": t_em.seconds, "estep_seconds": t.seconds}
    r.note("Ours times pgm.forward_backward on precomputed potentials (log_obs cached), and "
           "pgm.expected_counts on the model's sparse evidence built inside the timed call (what "
           "EM runs for this model); hmmlearn's score_samples computes its frame likelihoods "
           "inside. score_samples returns posteriors but no pairwise (xi) counts, so it is a lower "
           "bound on hmmlearn's E-step; 'E-step (xi)' is hmmlearn's own fit E-step "
           "(_do_estep with params='st').")
    return r.data


# ------------------------------------------------------------------------------------- W2
def w2(cfg: Config) -> dict:
    Ts = (1000, 3000, 10000) if cfg.quick else (10000, 30000, 100000)
    T_max = Ts[-1]
    p = gridworld(10, 1, T_max, fast=True)
    r = Result("W2", cfg, p.label)
    auto = _kind(p.log_trans("auto"))
    r.info["our transitions (auto)"] = auto
    series: dict[str, dict[int, float]] = {"log-likelihood": {}, "posterior": {}}
    runs: dict[tuple[str, int], list[float]] = {}
    results: dict[str, Any] = {}
    E.ours_loglik(p, "auto", T=Ts[0])  # warm-up
    E.ours_posterior(p, "auto", T=Ts[0])
    # interleaved rounds over T (not all runs of one T in a row), so that a burst of load
    # from other jobs spreads over the lengths instead of bending the fit in T
    per_round = sum(Ts) * 3e-4  # a rough first guess, replaced by the first round's time
    for k in range(max(cfg.repeat, 1)):
        if k > 0 and per_round * (k + 1) > 4 * cfg.budget:
            break
        start = time.perf_counter()
        for T in Ts:
            for kind, fn in (("log-likelihood", E.ours_loglik), ("posterior", E.ours_posterior)):
                name = f"ours {kind} T={T}"
                with Phase(r.memory, name) if k == 0 else _nullcontext():
                    t0 = time.perf_counter()
                    out = fn(p, "auto", T=T)
                    runs.setdefault((kind, T), []).append(time.perf_counter() - t0)
                if T == T_max:
                    results[kind] = out
                del out
        per_round = time.perf_counter() - start
        log(f"round {k + 1}: " + ", ".join(f"T = {T}: {runs[('posterior', T)][-1]:.2f} s"
                                           for T in Ts))
    for (kind, T), values in runs.items():
        series[kind][T] = float(np.median(values))
    timings = {"ll": Timing(series["log-likelihood"][T_max], runs[("log-likelihood", T_max)], 1),
               "post": Timing(series["posterior"][T_max], runs[("posterior", T_max)], 1)}
    results["ll"], results["post"] = results["log-likelihood"], results["posterior"]
    fits = {}
    for kind, points in series.items():
        x = np.log(np.array(list(points)))
        y = np.log(np.array(list(points.values())))
        slope = float(np.polyfit(x, y, 1)[0])
        per_step = {T: s / T * 1e6 for T, s in points.items()}
        spread = max(per_step.values()) / min(per_step.values())
        fits[kind] = {"exponent (log-log slope)": round(slope, 3),
                      "us per step": {str(T): round(v, 2) for T, v in per_step.items()},
                      "max/min us per step": round(spread, 3)}
    r.info["scaling in T"] = fits
    ll_case = r.case(f"log-likelihood, T = {T_max}", timings["ll"], f"auto: {auto}",
                     results["ll"], f"ours log-likelihood T={T_max}")
    post_case = r.case(f"posterior (forward-backward), T = {T_max}", timings["post"],
                       f"auto: {auto}", float(results["post"].log_likelihood.sum()),
                       f"ours posterior T={T_max}")
    hm = _hmm_peers(r, [post_case], p, cfg, xi=True, loglik_case=ll_case,
                    ours_post=results["post"])
    roof = E.matmul_roofline(1, 100, seconds=0.5)
    us_fwd = timings["ll"].seconds / T_max * 1e6
    us_post = timings["post"].seconds / T_max * 1e6
    r.info["per step"] = {
        "ours forward us/step": round(us_fwd, 2),
        "ours forward-backward us/step": round(us_post, 2),
        "hmmlearn score us/step": round(hm["score"].seconds / T_max * 1e6, 2),
        "hmmlearn score_samples us/step": round(hm["score_samples"].seconds / T_max * 1e6, 2),
        "one torch (1, 100) @ (100, 100) matvec, us": round(roof["seconds_per_call"] * 1e6, 2),
        "forward step / matvec": round(us_fwd / (roof["seconds_per_call"] * 1e6), 1)}
    prof_T = 500 if cfg.quick else 2000
    r.info[f"op profile, forward-backward T = {prof_T}"] = E.op_profile(
        lambda: E.ours_posterior(p, "auto", T=prof_T), prof_T)
    r.info[f"op profile, log-likelihood T = {prof_T}"] = E.op_profile(
        lambda: E.ours_loglik(p, "auto", T=prof_T), prof_T)
    linear = all(abs(f["exponent (log-log slope)"] - 1) <= 0.15 for f in fits.values())
    r.metrics = r.data["metrics"] = {
        "loglik_seconds": timings["ll"].seconds, "posterior_seconds": timings["post"].seconds,
        "exponent_loglik": fits["log-likelihood"]["exponent (log-log slope)"],
        "exponent_posterior": fits["posterior"]["exponent (log-log slope)"],
        "linear": linear, "T_max": T_max,
        "loglik_ratio": ll_case["peers"][0]["ratio"],
        "posterior_ratio": post_case["peers"][0]["ratio"]}
    r.note("Linear in T means a log-log slope of time against T within 1 +- 0.15 for both the "
           "log-likelihood and the posterior (T = " + ", ".join(map(str, Ts)) + ").")
    return r.data


# ------------------------------------------------------------------------------------- W3
#: dense (S, S) float64 arrays alive at the dense E-step's peak besides the (A, S, S) table:
#: P_pi, log P, the shifted exp, the counts product and its mask (read off pgm.chain).
DENSE_SS_ARRAYS = 5


def w3(cfg: Config) -> dict:
    grids = (10, 15, 20) if cfg.quick else (20, 30, 40, 50)
    B, T = (5, 50) if cfg.quick else (20, 100)
    r = Result("W3", cfg, f"scaling: n x n GridWorld for n in {grids}, B = {B} x T = {T}; "
                          f"full: 100x100 GridWorld, B = 100 x T = 1000")
    scaling = {}
    S_last = None
    p = None
    for n in grids:
        p = gridworld(n, B, T)
        S = n * n
        row: dict[str, Any] = {"S": S}
        for variant in ("dense", "auto"):
            name = f"ours E-step ({variant}) S={S}"
            with r.phase(name):
                tv, post = measure(lambda v=variant, p=p: E.ours_posterior(p, v), cfg.repeat,
                                   budget=cfg.budget)
            row[variant] = {"seconds": tv.seconds, "kind": _kind(p.log_trans(variant)),
                            "peak MiB": r.memory[name]["peak"],
                            "log_lik": float(post.log_likelihood.sum())}
            del post
            log(f"S = {S} {variant}: {tv.seconds:.3f} s")
            if n == grids[-1]:
                if variant == "dense":
                    t_dense = tv
                else:
                    t_auto = tv
        scaling[S] = row
        S_last = S
    Ss = np.array(list(scaling))
    fit = {}
    for variant in ("dense", "auto"):
        y = np.array([scaling[S][variant]["seconds"] for S in Ss])
        fit[variant] = float(np.polyfit(np.log(Ss), np.log(y), 1)[0])
    r.info["scaling in S (seconds; B, T fixed)"] = {
        str(S): {v: round(row[v]["seconds"], 4) for v in ("dense", "auto")} | {
            "auto kind": row["auto"]["kind"], "dense peak MiB": row["dense"]["peak MiB"],
            "auto peak MiB": row["auto"]["peak MiB"]} for S, row in scaling.items()}
    r.info["exponent of S (log-log slope)"] = {k: round(v, 3) for k, v in fit.items()}

    # S = 2500 (or the largest scaling point): ours vs hmmlearn, dense
    last = scaling[S_last]
    auto_case = r.case(f"E-step at S = {S_last}, auto", t_auto, last["auto"]["kind"],
                       last["auto"]["log_lik"], f"ours E-step (auto) S={S_last}")
    dense_case = r.case(f"E-step at S = {S_last}, dense", t_dense, "dense",
                        last["dense"]["log_lik"], f"ours E-step (dense) S={S_last}")
    hmm_T = 20 if cfg.quick else 40
    _hmm_peers(r, [auto_case, dense_case], p, cfg, n=1, T=hmm_T)
    del p

    # the full W3: 100x100, B = 100 x T = 1000 (quick: 50x50, 10 x 100)
    n_full, B_full, T_full, chunk = (50, 10, 100, 5) if cfg.quick else (100, 100, 1000, 5)
    with r.phase("full W3 setup (GridWorld + NeighborNoise + simulate)"):
        full = gridworld(n_full, B_full, T_full, evidence=False)
    S_full = n_full * n_full
    r.info["full W3 setup seconds"] = {k: round(v, 2) for k, v in full.setup.items()}
    kind_full = _kind(full.log_trans("auto"))
    # the target: one E-step on sparse evidence (all trajectories in one call)
    name_sparse = f"ours E-step on sparse evidence S={S_full}, one call"
    with r.phase(name_sparse):
        ts, stats = measure(lambda: E.ours_sparse_evidence(full), cfg.repeat,
                            budget=cfg.budget)
    sparse_case = r.case(
        f"full E-step S = {S_full}, B = {B_full} x T = {T_full}, sparse evidence (one call)",
        ts, f"auto: {kind_full}, pgm.SparseEvidence (K = "
            f"{full.model.sparse_evidence(full.demos[:1]).index.shape[1]})",
        float(stats.log_likelihood.sum()), name_sparse)
    chunks = math.ceil(B_full / chunk)
    name = f"ours chunked E-step (auto) S={S_full}, one chunk of {chunk}"
    with r.phase(name):
        tc, (ll_c, _) = measure(lambda: E.ours_chunked_estep(full, chunk, "auto", n=chunk),
                                cfg.repeat, budget=cfg.budget)
    base = r.memory[name]["start"]
    chunk_elems = chunk * T_full * S_full
    per_elem = (r.memory[name]["peak"] - base) * 2**20 / chunk_elems
    full_case = r.case(
        f"full E-step S = {S_full}, B = {B_full} x T = {T_full}, dense evidence (chunks of "
        f"{chunk})",
        tc.scaled(chunks, f"extrapolated x{chunks} from one chunk of {chunk} trajectories "
                          f"(chunks are independent, equal-cost calls)"),
        f"auto: {kind_full}, chunked", None, name)
    full_case["ours"]["one_chunk_seconds"] = tc.seconds
    first = full.demos[list(range(chunk))]
    ll_sparse = float(pgm.log_likelihood(full.log_init, full.log_trans("auto"),
                                         full.model.sparse_evidence(first),
                                         first.lengths).sum())
    r.info["first chunk: log-likelihood, sparse vs dense evidence (rel diff)"] = \
        f"{abs(ll_sparse - ll_c) / abs(ll_c):.2g}"
    A = full.model.n_actions
    one_call = per_elem * B_full * T_full * S_full
    dense_bytes = (one_call + A * S_full**2 * 8 + DENSE_SS_ARRAYS * S_full**2 * 8)
    try:
        with open("/proc/meminfo") as f:
            mem_total = int(next(line for line in f if line.startswith("MemTotal")).split()[1])
        mem_total *= 1024
    except (OSError, StopIteration, ValueError):
        mem_total = 0
    # the dense E-step's time at the full size, from the dense scaling fit and linear in B T
    t_dense_full = t_dense.seconds * (S_full / S_last) ** fit["dense"] * \
        (B_full * T_full) / (B * T)
    r.info["full W3 memory arithmetic"] = {
        "machine RAM GiB": round(mem_total / 2**30, 1),
        "one (B, T, S) float64 array GiB": round(B_full * T_full * S_full * 8 / 2**30, 2),
        "measured bytes per B*T*S element (one chunk's peak - start)": round(per_elem, 1),
        "one-call E-step (sparse or dense) needs GiB, (B, T, S) arrays alone": round(
            one_call / 2**30, 1),
        "dense (S, S) float64 GiB": round(S_full**2 * 8 / 2**30, 2),
        "dense env (A, S, S) float64 GiB": round(A * S_full**2 * 8 / 2**30, 2),
        "one-call dense E-step needs GiB": round(dense_bytes / 2**30, 1),
        "dense E-step time, extrapolated s": round(t_dense_full, 0),
        "observation model setup s": round(
            full.setup.get("observation model", float("nan")), 2),
        "setup peak RSS MiB": r.memory["full W3 setup (GridWorld + NeighborNoise + simulate)"][
            "peak"]}
    fits = dense_bytes < 0.8 * mem_total
    r.note(f"Dense W3 at S = {S_full} is {'feasible' if fits else 'infeasible'} here: the dense "
           f"E-step would hold ~{dense_bytes / 2**30:.1f} GiB (the (A, S, S) table alone is "
           f"{A * S_full**2 * 8 / 2**30:.1f} GiB) on a {mem_total / 2**30:.0f} GiB machine; its "
           f"time extrapolates to ~{t_dense_full:.0f} s (S^{fit['dense']:.2f} x B T from the "
           f"dense scaling runs). The dense path was not run at this size.")
    r.note(f"One engine call over all {B_full} trajectories materialises (B, T, S) float64 "
           f"arrays of {B_full * T_full * S_full * 8 / 2**30:.2f} GiB each (~{per_elem / 8:.1f} "
           f"alive at the peak, measured on one chunk), ~{one_call / 2**30:.1f} GiB in all, so "
           f"the full W3 runs in chunks of {chunk} trajectories (counts and log-likelihoods add "
           f"up across chunks); each chunk's log_obs is built inside the timed call.")
    r.note("The target row is the E-step on sparse evidence (pgm.SparseEvidence: the K states "
           "each NeighborNoise symbol allows), one call over every trajectory with the "
           "evidence built inside the timed call; it is what inference.em runs for this model. "
           "The dense-evidence row is the same E-step on (B, T, S) log_obs in chunks.")
    r.metrics = r.data["metrics"] = {
        "full_seconds": sparse_case["ours"]["seconds"],
        "chunked_dense_seconds": full_case["ours"]["seconds"], "S_full": S_full,
        "one_call_gib": one_call / 2**30, "dense_gib": dense_bytes / 2**30,
        "ram_gib": mem_total / 2**30, "S_cmp": S_last,
        "cmp_ratio_auto": auto_case["peers"][0]["ratio"],
        "cmp_ratio_dense": dense_case["peers"][0]["ratio"],
        "exponent_dense": fit["dense"], "exponent_auto": fit["auto"],
        "log_lik_chunk": ll_c}
    return r.data


# ------------------------------------------------------------------------------------- W4
def w4(cfg: Config) -> dict:
    sizes = (64, 256) if cfg.quick else (256, 1024)
    B, T = (16, 100) if cfg.quick else (64, 1000)
    #: hmmlearn's share of the data (trajectories, steps): its O(S^2)-per-step C++ loops
    hmm_share = {64: (None, None), 256: (2, None) if cfg.quick else (4, None),
                 1024: (1, 300)}
    r = Result("W4", cfg, f"random dense chains (rows ~ Dirichlet(1)), Y = 16 symbols, "
                          f"S in {sizes}, B = {B} x T = {T}")
    r.info["square GEMM peak GFLOP/s (2048^2, float64)"] = round(E.gemm_peak(2048, 1.0), 2)
    for S in sizes:
        p = random_dense(S, B, T)
        with r.phase(f"ours forward-backward S={S}"):
            tf, post = measure(lambda p=p: E.ours_posterior(p), cfg.repeat,
                               budget=cfg.budget)
        fb_case = r.case(f"S = {S}: forward-backward", tf, "dense",
                         float(post.log_likelihood.sum()), f"ours forward-backward S={S}")
        # the forward and the roofline interleaved: each run of ours is followed by a block of
        # the same matmuls (T_roof of them, scaled to T), so both see the same load
        T_roof = T if S < 1024 else T // 4
        x, P, out = E.matmul_operands(B, S)
        E.matmul_block(x, P, out, 3)
        ll_runs, roof_runs, pairs = [], [], []
        with r.phase(f"ours log-likelihood S={S}"):
            ll = E.ours_loglik(p)  # warm-up
            for k in range(max(cfg.repeat, 1)):
                if k > 0 and (sum(ll_runs) + sum(roof_runs)) * (k + 1) / k > cfg.budget * 2:
                    break
                start = time.perf_counter()
                ll = E.ours_loglik(p)
                ll_runs.append(time.perf_counter() - start)
                roof_runs.append(E.matmul_block(x, P, out, T_roof) * T / T_roof)
                pairs.append(roof_runs[-1] / ll_runs[-1])
        del x, P, out
        tl = Timing(float(np.median(ll_runs)), ll_runs, 1)
        ll_case = r.case(f"S = {S}: forward (log-likelihood)", tl, "dense", ll,
                         f"ours log-likelihood S={S}")
        n, Th = hmm_share[S]
        _hmm_peers(r, [fb_case], p, cfg, loglik_case=ll_case, n=n, T=Th,
                   ours_post=post if n is None and Th is None else None)
        del post
        roof_s = float(np.median(roof_runs))
        shape = f"({B}, {S}) @ ({S}, {S}) float64"
        scaled = "" if T_roof == T else f", {T_roof} timed and scaled x{T // T_roof}"
        r.peer(ll_case, "roofline: T x matmul", Timing(
            roof_s, roof_runs, 1, f"roofline: {T} matmuls {shape}, timed right after each run "
                                  f"of ours{scaled}"))
        r.peer(fb_case, "roofline: 3T x matmul", Timing(
            3 * roof_s, [3 * x for x in roof_runs], 1,
            "computed: 3 x the forward's roofline (the flops of forward, backward and counts)"))
        roof_gflops = 2 * B * S * S * T / roof_s / 1e9
        fwd_gflops = 2 * B * S * S * T / tl.seconds / 1e9
        fb_gflops = 6 * B * S * S * T / tf.seconds / 1e9
        r.info[f"S = {S}"] = {
            "matmul roofline GFLOP/s": round(roof_gflops, 2),
            "ours forward GFLOP/s (2 B S^2 T flops)": round(fwd_gflops, 2),
            "ours forward / roofline (median of paired runs)": round(float(np.median(pairs)), 3),
            "ours forward-backward GFLOP/s (6 B S^2 T flops)": round(fb_gflops, 2),
            "ours forward-backward / roofline": round(fb_gflops / roof_gflops, 3)}
        r.metrics[f"S{S}_fb_ratio"] = fb_case["peers"][0]["ratio"]
        r.metrics[f"S{S}_ll_ratio"] = ll_case["peers"][0]["ratio"]
        r.metrics[f"S{S}_roofline_fraction"] = float(np.median(pairs))
        del p
    r.metrics["sizes"] = list(sizes)
    r.note("The roofline peer is T float64 (B, S) @ (S, S) matmuls into a preallocated buffer "
           "(the forward's matvec flops and nothing else), timed right after each run of our "
           "forward so both see the same machine load; 'peer/ours' is then our fraction of the "
           "roofline. The forward-backward row compares with 3x that (forward, backward and the "
           "counts product have equal flops); the counts product is one large GEMM, faster "
           "than matvec-shaped calls, so that fraction can exceed 1.")
    return r.data


# ------------------------------------------------------------------------------------- W5
def w5(cfg: Config) -> dict:
    T = 100 if cfg.quick else 1000
    p = gridworld(10, 1, T)
    r = Result("W5", cfg, p.label)
    auto = _kind(p.log_trans("auto"))
    with r.phase("ours log-likelihood"):
        tl, ll = measure(lambda: E.ours_loglik(p), cfg.repeat, budget=cfg.budget)
    ll_case = r.case("log-likelihood", tl, f"auto: {auto}", ll, "ours log-likelihood")
    with r.phase("ours E-step"):
        te, stats = measure(lambda: E.chain_estep(p), cfg.repeat, budget=cfg.budget)
    e_case = r.case("E-step (expected counts)", te, f"expected_counts(engine='chain'), {auto}",
                    stats.log_likelihood, "ours E-step")
    with r.phase("ours log-likelihood, sparse evidence"):
        tls, ll_s = measure(lambda: E.ours_sparse_evidence(p, counts=False), cfg.repeat,
                            budget=cfg.budget)
    lls_case = r.case("log-likelihood, sparse evidence", tls,
                      f"auto: {auto}, pgm.SparseEvidence", ll_s,
                      "ours log-likelihood, sparse evidence")
    with r.phase("ours E-step, sparse evidence"):
        tes, stats_s = measure(lambda: E.ours_sparse_evidence(p), cfg.repeat,
                               budget=cfg.budget)
    es_case = r.case("E-step (expected counts), sparse evidence", tes,
                     f"pgm.expected_counts, {auto}, pgm.SparseEvidence",
                     float(stats_s.log_likelihood.sum()), "ours E-step, sparse evidence")

    # TraceEnum is linear in T (pyro.markov); extrapolate only if the full run would be long
    probe_T = min(T, 100)
    probe = gridworld(10, 1, probe_T) if probe_T < T else p
    start = time.perf_counter()
    E.enum_loglik(probe)
    estimate = (time.perf_counter() - start) * T / probe_T
    target = p if estimate < 60 else gridworld(10, 1, max(probe_T, int(T * 60 / estimate)))
    scale = T / target.observations.shape[1]
    how = None if scale == 1 else f"extrapolated x{scale:.3g} from T = {T / scale:.0f}"
    ours_ref = ll if scale == 1 else E.ours_loglik(target)
    with r.phase("TraceEnum log-likelihood"):
        t, ll_enum = measure(lambda: E.enum_loglik(target), cfg.repeat, budget=cfg.budget)
    for case in (ll_case, lls_case):
        r.peer(case, "TraceEnum_ELBO (pgm.enum.log_likelihood)",
               t if how is None else t.scaled(scale, how), ll_enum, ours_ref,
               phase="TraceEnum log-likelihood")
    with r.phase("TraceEnum E-step"):
        t2, enum_stats = measure(lambda: E.enum_estep(target), cfg.repeat, budget=cfg.budget)
    checks = {}
    if scale == 1:
        ours_counts = E.dense_counts(stats.transition_counts).numpy()
        checks["max |count diff| / max count"] = E.max_abs(
            enum_stats.transition_counts.numpy(), ours_counts) / float(np.abs(ours_counts).max())
    for case in (e_case, es_case):
        r.peer(case, "TraceEnum E-step (autograd of the tilted log-likelihood)",
               t2 if how is None else t2.scaled(scale, how), enum_stats.log_likelihood,
               stats.log_likelihood if scale == 1 else None, checks, phase="TraceEnum E-step")
    r.note("The sparse-evidence rows run the same exact recursions on pgm.SparseEvidence (the "
           "states each NeighborNoise symbol allows, built inside the timed call); "
           "PolicyRecognition.log_likelihood and inference.em use it for this model, so they "
           "are the target rows.")
    r.metrics = r.data["metrics"] = {"loglik_ratio": lls_case["peers"][0]["ratio"],
                                     "estep_ratio": es_case["peers"][0]["ratio"],
                                     "loglik_ratio_dense": ll_case["peers"][0]["ratio"],
                                     "estep_ratio_dense": e_case["peers"][0]["ratio"],
                                     "rel_diff": max(ll_case["peers"][0]["rel_diff"],
                                                     lls_case["peers"][0]["rel_diff"])}
    return r.data


WORKLOAD_FUNCTIONS = {"W1": w1, "W2": w2, "W3": w3, "W4": w4, "W5": w5}
