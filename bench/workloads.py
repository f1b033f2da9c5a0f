"""The workloads W1, W2, W5 and W6, and the table of every workload by name.

Each is a function ``(Config) -> dict`` run in its own process (see :mod:`bench.harness` for
what the dict holds). Peers too slow or too large to run at full size run on a share of the
data (:class:`bench.peer_rows.Share`) and are scaled linearly (marked ``extrapolated``); their
log-likelihood and marginals are compared with ours on that same share. W3 and W4 live in
:mod:`bench.workloads_scale`; estimator workloads (error against a reference) in
:mod:`bench.estimators`.
"""

from __future__ import annotations

import time
from contextlib import nullcontext as _nullcontext
from typing import Any

import numpy as np

import pgm

from . import engines as E
from ._timing import Phase, Timing, measure
from .estimators import ESTIMATOR_WORKLOADS
from .harness import CallCounter, Config, Result, kind, log, ratio
from .peer_rows import Share, hmm_peers, missing, run_peers
from .peers import THREAD_RESETS, dynamax_flag_check, dynamax_peer, pomegranate_peer
from .problems import ChainProblem, gridworld, renormalised
from .workloads_gpu import g1
from .workloads_scale import w3, w4
from .workloads_start import c1

#: the note every workload with dynamax/pomegranate rows carries
PEER_NOTE = ("dynamax and pomegranate get our start vector, dense transition matrix and (B, T, "
             "S) log_obs (converted outside the timed call); dynamax runs jit(vmap(...)) over "
             "trajectories (plain jit for B = 1) in float64, timed after one untimed compile "
             "call with block_until_ready; pomegranate is called with emissions= and "
             "ends = 1 (see bench/peers.py).")


def _smoother_peers(post_case: dict, whole: Share, parallel: Share) -> list:
    """dynamax's smoothers as peers of ``post_case`` (the parallel one on its own share)."""
    jobs = [(dynamax_peer(w), [post_case], whole)
            for w in ("smoother", "smoother+pairwise", "two-filter+pairwise")]
    return jobs + [(dynamax_peer("parallel"), [post_case], parallel)]


def _pomegranate_jobs(kinds: tuple[str, ...], ll_case: dict, post_case: dict, whole: Share,
                      estep: Share) -> list:
    """pomegranate ``kinds``: forward (log-likelihood), forward + backward, forward_backward
    (the dense one on ``estep``: it holds (B, T, S, S))."""
    jobs = []
    for k in kinds:
        jobs += [(pomegranate_peer(k, "forward"), [ll_case], whole),
                 (pomegranate_peer(k, "messages"), [post_case], whole),
                 (pomegranate_peer(k, "estep"), [post_case], estep if k == "dense" else whole)]
    return jobs


def _peer_info(r: Result) -> None:
    """What the peers did besides their rows: dynamax's flag, thread counts reset by imports."""
    if missing("dynamax") is None:
        r.info["dynamax hmm_smoother(compute_trans_probs=False) as shipped"] = \
            dynamax_flag_check()
    if THREAD_RESETS:
        r.info["torch threads changed by importing (set back before timing)"] = {
            module: f"{n} -> {after}" for module, (n, after) in THREAD_RESETS.items()}


# ------------------------------------------------------------------------------------- W1
def _w1_esteps(r: Result, cfg: Config, p: ChainProblem, auto: str):
    """Our E-steps (auto, the other variants, sparse evidence) and log-likelihood: the E-step
    cases, the auto posterior and the log-likelihood case."""
    with r.phase("ours E-step (auto)"):
        t, post = measure(lambda: E.ours_posterior(p, "auto"), cfg.repeat, budget=cfg.budget)
    estep_cases = [r.case("E-step (forward-backward)", t, f"auto: {auto}",
                          float(post.log_likelihood.sum()), "ours E-step (auto)")]
    for variant in ("dense", "sparse"):
        if variant not in p.transitions or kind(p.log_trans(variant)) == auto:
            continue
        with r.phase(f"ours E-step ({variant})"):
            tv, pv = measure(lambda v=variant: E.ours_posterior(p, v), cfg.repeat,
                             budget=cfg.budget)
        estep_cases.append(r.case(f"E-step (forward-backward), {variant}", tv,
                                  kind(p.log_trans(variant)),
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
    return estep_cases, post, ll_case


def _w1_em(r: Result, cfg: Config, p: ChainProblem, hm: dict[str, Timing]) -> dict:
    """A full EM fit, its E-steps counted; hmmlearn's E-step time x that count as peers, with
    hmmlearn's score of the fitted policy as the check. Returns the EM case."""
    from inference.em import em

    with CallCounter() as counter:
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
    if not hm:
        return em_case
    fitted = E.hmm_model(p)
    fitted.transmat_ = renormalised(p.model.transition_matrix(res.policy).numpy())
    ll_fit = E.hmm_score(fitted, p)
    for key, label in (("score_samples", "hmmlearn score_samples"),
                       ("estep", "hmmlearn E-step (xi)")):
        r.peer(em_case, f"{label} x {n_e}",
               hm[key].scaled(n_e, f"computed: hmmlearn's E-step time x {n_e} E-steps"),
               ll_fit)
    return em_case


def w1(cfg: Config) -> dict:
    n, B, T = (8, 10, 30) if cfg.quick else (20, 50, 100)
    p = gridworld(n, B, T)
    r = Result("W1", cfg, p.label)
    auto = kind(p.log_trans("auto"))
    r.info["our transitions (auto)"] = auto
    r.info["setup seconds"] = {k: round(v, 3) for k, v in p.setup.items()}
    estep_cases, post, ll_case = _w1_esteps(r, cfg, p, auto)
    hm = hmm_peers(r, estep_cases, p, cfg, xi=True, loglik_case=ll_case, ours_post=post)
    whole = Share.of(p, post=post)
    run_peers(r, cfg, [(dynamax_peer("filter"), [ll_case], whole)]
              + _smoother_peers(estep_cases[0], whole, Share.of(p, n=1))
              + _pomegranate_jobs(("dense", "sparse"), ll_case, estep_cases[0], whole,
                                  Share.of(p, n=5)))
    _peer_info(r)
    em_case = _w1_em(r, cfg, p, hm)
    r.metrics = r.data["metrics"] = {
        "estep_ratio": ratio(estep_cases[0], "hmmlearn score_samples"),
        "estep_ratio_xi": ratio(estep_cases[0], "hmmlearn E-step"),
        "loglik_ratio": ratio(ll_case, "hmmlearn score"),
        "em_ratio": ratio(em_case, "hmmlearn score_samples"),
        "em_ratio_xi": ratio(em_case, "hmmlearn E-step"),
        "em_seconds": em_case["ours"]["seconds"],
        "estep_seconds": estep_cases[0]["ours"]["seconds"]}
    r.note("Ours times pgm.forward_backward on precomputed potentials (log_obs cached), and "
           "pgm.expected_counts on the model's sparse evidence built inside the timed call (what "
           "EM runs for this model); hmmlearn's score_samples computes its frame likelihoods "
           "inside. score_samples returns posteriors but no pairwise (xi) counts, so it is a lower "
           "bound on hmmlearn's E-step; 'E-step (xi)' is hmmlearn's own fit E-step "
           "(_do_estep with params='st').")
    r.note(PEER_NOTE)
    return r.data


# ------------------------------------------------------------------------------------- W2
def _w2_runs(r: Result, cfg: Config, p: ChainProblem, Ts: tuple[int, ...]):
    """Our log-likelihood and posterior at each T, in interleaved rounds (not all runs of one
    T in a row, so that a burst of load from other jobs spreads over the lengths instead of
    bending the fit in T). Every timed call starts with no earlier output alive (holding the
    last 80 MB posterior at the largest T only would make that T's call page in fresh memory
    that the smaller ones reuse). Returns {kind: {T: runs}} and the outputs at the largest T."""
    runs: dict[str, dict[int, list[float]]] = {"log-likelihood": {}, "posterior": {}}
    results: dict[str, Any] = {}
    E.ours_loglik(p, "auto", T=Ts[0])  # warm-up
    E.ours_posterior(p, "auto", T=Ts[0])
    per_round = sum(Ts) * 3e-4  # a rough first guess, replaced by the first round's time
    for k in range(max(cfg.repeat, 1)):
        if k > 0 and per_round * (k + 1) > 4 * cfg.budget:
            break
        start = time.perf_counter()
        for T in Ts:
            for what, fn in (("log-likelihood", E.ours_loglik), ("posterior", E.ours_posterior)):
                results.pop(what, None)  # no earlier output alive during any timed call
                with Phase(r.memory, f"ours {what} T={T}") if k == 0 else _nullcontext():
                    t0 = time.perf_counter()
                    out = fn(p, "auto", T=T)
                    runs[what].setdefault(T, []).append(time.perf_counter() - t0)
                if T == Ts[-1]:
                    results[what] = out
                del out
        per_round = time.perf_counter() - start
        log(f"round {k + 1}: " + ", ".join(f"T = {T}: {runs['posterior'][T][-1]:.2f} s"
                                           for T in Ts))
    return runs, results


def _w2_fits(runs: dict[str, dict[int, list[float]]]) -> dict[str, dict]:
    """Log-log slope of the median time against T, and the time per step, per kind."""
    fits = {}
    for what, by_T in runs.items():
        points = {T: float(np.median(v)) for T, v in by_T.items()}
        slope = float(np.polyfit(np.log(list(points)), np.log(list(points.values())), 1)[0])
        per_step = {T: s / T * 1e6 for T, s in points.items()}
        fits[what] = {"exponent (log-log slope)": round(slope, 3),
                      "us per step": {str(T): round(v, 2) for T, v in per_step.items()},
                      "max/min us per step": round(max(per_step.values())
                                                   / min(per_step.values()), 3)}
    return fits


def _w2_per_step(r: Result, cfg: Config, p: ChainProblem, timings: dict[str, Timing],
                 hm: dict[str, Timing], T_max: int) -> None:
    roof = E.matmul_roofline(1, 100, seconds=0.5)
    us = {k: t.seconds / T_max * 1e6 for k, t in timings.items()}
    r.info["per step"] = {
        "ours forward us/step": round(us["ll"], 2),
        "ours forward-backward us/step": round(us["post"], 2),
        **{f"hmmlearn {k} us/step": round(hm[k].seconds / T_max * 1e6, 2)
           for k in ("score", "score_samples") if k in hm},
        "one torch (1, 100) @ (100, 100) matvec, us": round(roof["seconds_per_call"] * 1e6, 2),
        "forward step / matvec": round(us["ll"] / (roof["seconds_per_call"] * 1e6), 1)}
    prof_T = 500 if cfg.quick else 2000
    r.info[f"op profile, forward-backward T = {prof_T}"] = E.op_profile(
        lambda: E.ours_posterior(p, "auto", T=prof_T), prof_T)
    r.info[f"op profile, log-likelihood T = {prof_T}"] = E.op_profile(
        lambda: E.ours_loglik(p, "auto", T=prof_T), prof_T)


def _w2_memory(r: Result, p: ChainProblem) -> None:
    """Peak memory of the dense-evidence E-step beyond its input, in (B, T, S) float64 arrays:
    numba's one-pass statistics (alpha only), with the marginals (written over alpha), and
    torch's loops (gamma, w and the counts product: the E-step's memory before the one-pass
    kernel)."""
    args = p.potentials("auto", None, None)
    array_mib = args[2].numel() * 8 / 2**20
    runs = {"expected_counts, numba (counts only)": ("expected_counts", "numba"),
            "forward_backward, numba (marginals)": ("forward_backward", "numba"),
            "expected_counts, torch loops": ("expected_counts", "torch")}
    out = {}
    for label, (fn, backend) in runs.items():
        memory: dict = {}
        for _ in range(2):  # the second run: without first-call allocations
            with Phase(memory, label):
                result = getattr(pgm, fn)(*args, backend=backend)
            del result
        peak = memory[label]
        out[label] = round((peak["peak"] - peak["start"]) / array_mib, 2)
    r.info["E-step peak memory beyond the input, in (B, T, S) float64 arrays"] = out
    r.metrics["estep_memory_arrays"] = out


def w2(cfg: Config) -> dict:
    Ts = (1000, 3000, 10000) if cfg.quick else (10000, 30000, 100000)
    T_max = Ts[-1]
    p = gridworld(10, 1, T_max, fast=True)
    r = Result("W2", cfg, p.label)
    auto = kind(p.log_trans("auto"))
    r.info["our transitions (auto)"] = auto
    runs, results = _w2_runs(r, cfg, p, Ts)
    fits = _w2_fits(runs)
    r.info["scaling in T"] = fits
    timings = {k: Timing(float(np.median(runs[what][T_max])), runs[what][T_max], 1)
               for k, what in (("ll", "log-likelihood"), ("post", "posterior"))}
    post = results["posterior"]
    ll_case = r.case(f"log-likelihood, T = {T_max}", timings["ll"], f"auto: {auto}",
                     results["log-likelihood"], f"ours log-likelihood T={T_max}")
    post_case = r.case(f"posterior (forward-backward), T = {T_max}", timings["post"],
                       f"auto: {auto}", float(post.log_likelihood.sum()),
                       f"ours posterior T={T_max}")
    hm = hmm_peers(r, [post_case], p, cfg, xi=True, loglik_case=ll_case, ours_post=post)
    whole = Share.of(p, post=post)
    run_peers(r, cfg, [(dynamax_peer("filter"), [ll_case], whole)]
              + _smoother_peers(post_case, whole, Share.of(p, T=100))
              + _pomegranate_jobs(("dense",), ll_case, post_case, whole, Share.of(p, T=5000)))
    _peer_info(r)
    _w2_per_step(r, cfg, p, timings, hm, T_max)
    r.metrics = r.data["metrics"] = {
        "loglik_seconds": timings["ll"].seconds, "posterior_seconds": timings["post"].seconds,
        "exponent_loglik": fits["log-likelihood"]["exponent (log-log slope)"],
        "exponent_posterior": fits["posterior"]["exponent (log-log slope)"],
        "linear": all(abs(f["exponent (log-log slope)"] - 1) <= 0.15 for f in fits.values()),
        "T_max": T_max,
        "loglik_ratio": ratio(ll_case, "hmmlearn score"),
        "posterior_ratio": ratio(post_case, "hmmlearn score_samples"),
        "dynamax_loglik_ratio": ratio(ll_case, "dynamax hmm_filter"),
        "dynamax_smoother_ratio": ratio(post_case, "dynamax hmm_smoother"),
        "dynamax_pairwise_ratio": ratio(post_case, "dynamax hmm_smoother + trans_probs")}
    _w2_memory(r, p)
    r.note("Linear in T means a log-log slope of time against T within 1 +- 0.15 for both the "
           "log-likelihood and the posterior (T = " + ", ".join(map(str, Ts)) + ").")
    r.note(PEER_NOTE)
    return r.data


# ------------------------------------------------------------------------------------- W5
def _loglik_cases(r: Result, cfg: Config, p: ChainProblem, auto: str) -> tuple[dict, dict]:
    """Our log-likelihood on dense log_obs and on sparse evidence (built inside the timed
    call), as two cases."""
    with r.phase("ours log-likelihood"):
        tl, ll = measure(lambda: E.ours_loglik(p), cfg.repeat, budget=cfg.budget)
    ll_case = r.case("log-likelihood", tl, f"auto: {auto}", ll, "ours log-likelihood")
    with r.phase("ours log-likelihood, sparse evidence"):
        ts, ll_s = measure(lambda: E.ours_sparse_evidence(p, counts=False), cfg.repeat,
                           budget=cfg.budget)
    lls_case = r.case("log-likelihood, sparse evidence", ts, f"auto: {auto}, pgm.SparseEvidence",
                      ll_s, "ours log-likelihood, sparse evidence")
    return ll_case, lls_case


def _w5_enum(r: Result, cfg: Config, p: ChainProblem, T: int, ll: float, stats,
             ll_cases: tuple[dict, ...], e_cases: tuple[dict, ...]) -> None:
    """TraceEnum's log-likelihood and E-step as peers (on a shorter T, scaled, when the full
    run would take over a minute)."""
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
    for case in ll_cases:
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
    for case in e_cases:
        r.peer(case, "TraceEnum E-step (autograd of the tilted log-likelihood)",
               t2 if how is None else t2.scaled(scale, how), enum_stats.log_likelihood,
               stats.log_likelihood if scale == 1 else None, checks, phase="TraceEnum E-step")


def w5(cfg: Config) -> dict:
    T = 100 if cfg.quick else 1000
    p = gridworld(10, 1, T)
    r = Result("W5", cfg, p.label)
    auto = kind(p.log_trans("auto"))
    ll_case, lls_case = _loglik_cases(r, cfg, p, auto)
    with r.phase("ours E-step"):
        te, stats = measure(lambda: E.chain_estep(p), cfg.repeat, budget=cfg.budget)
    e_case = r.case("E-step (expected counts)", te, f"expected_counts(engine='chain'), {auto}",
                    stats.log_likelihood, "ours E-step")
    with r.phase("ours E-step, sparse evidence"):
        tes, stats_s = measure(lambda: E.ours_sparse_evidence(p), cfg.repeat,
                               budget=cfg.budget)
    es_case = r.case("E-step (expected counts), sparse evidence", tes,
                     f"pgm.expected_counts, {auto}, pgm.SparseEvidence",
                     float(stats_s.log_likelihood.sum()), "ours E-step, sparse evidence")

    _w5_enum(r, cfg, p, T, ll_case["log_lik"], stats, (ll_case, lls_case), (e_case, es_case))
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


# ------------------------------------------------------------------------------------- W6
def w6(cfg: Config) -> dict:
    n, B, T = (10, 3, 100) if cfg.quick else (50, 10, 1000)
    p = gridworld(n, B, T, fast=True)
    r = Result("W6", cfg, p.label)
    ll_case, lls_case = _loglik_cases(r, cfg, p, kind(p.log_trans("auto")))
    whole = Share.of(p)
    part = Share.of(p, T=T // 4)  # the dense peers: a (B, S) @ (S, S) product a step
    run_peers(r, cfg, [(pomegranate_peer("sparse", "forward"), [ll_case, lls_case], whole),
                       (pomegranate_peer("sparse32", "forward"), [ll_case], whole),
                       (pomegranate_peer("dense", "forward"), [ll_case], part),
                       (dynamax_peer("filter"), [ll_case], part)])
    _peer_info(r)
    r.metrics = r.data["metrics"] = {
        "sparse_ratio": ratio(ll_case, "pomegranate SparseHMM (float64"),
        "sparse_ratio_evidence": ratio(lls_case, "pomegranate SparseHMM (float64")}
    r.note("The like-for-like row is ours on dense log_obs (row-sparse transitions, as "
           "SparseHMM's edge list); the sparse-evidence row also uses that each NeighborNoise "
           "symbol allows at most 5 states, which no peer does.")
    r.note(PEER_NOTE)
    return r.data


WORKLOAD_FUNCTIONS = {"W1": w1, "W2": w2, "W3": w3, "W4": w4, "W5": w5, "W6": w6,
                      **ESTIMATOR_WORKLOADS, "G1": g1, "C1": c1}
