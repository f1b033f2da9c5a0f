"""The workloads that scale the state space: W3 (large sparse grids) and W4 (dense chains).

Each is a function ``(Config) -> dict`` run in its own process (see :mod:`bench.harness`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

import pgm

from . import engines as E
from ._timing import Timing, measure
from .harness import Config, Result, kind, log
from .peer_rows import hmm_peers
from .problems import gridworld, random_dense

# ------------------------------------------------------------------------------------- W3
#: dense (S, S) float64 arrays alive at the dense E-step's peak besides the (A, S, S) table:
#: P_pi, log P, the shifted exp, the counts product and its mask (read off pgm.chain).
DENSE_SS_ARRAYS = 5


def _w3_scaling(r: Result, cfg: Config, grids: tuple[int, ...], B: int, T: int):
    """Dense and auto E-steps on n x n grids: {S: row}, the log-log slopes in S, the timings at
    the last grid, and its problem."""
    scaling: dict[int, dict[str, Any]] = {}
    last: dict[str, Timing] = {}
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
            row[variant] = {"seconds": tv.seconds, "kind": kind(p.log_trans(variant)),
                            "peak MiB": r.memory[name]["peak"],
                            "log_lik": float(post.log_likelihood.sum())}
            del post
            log(f"S = {S} {variant}: {tv.seconds:.3f} s")
            last[variant] = tv
        scaling[S] = row
    Ss = np.array(list(scaling))
    fit = {variant: float(np.polyfit(np.log(Ss), np.log(np.array(
        [scaling[S][variant]["seconds"] for S in Ss])), 1)[0]) for variant in ("dense", "auto")}
    r.info["scaling in S (seconds; B, T fixed)"] = {
        str(S): {v: round(row[v]["seconds"], 4) for v in ("dense", "auto")} | {
            "auto kind": row["auto"]["kind"], "dense peak MiB": row["dense"]["peak MiB"],
            "auto peak MiB": row["auto"]["peak MiB"]} for S, row in scaling.items()}
    r.info["exponent of S (log-log slope)"] = {k: round(v, 3) for k, v in fit.items()}
    return scaling, fit, last, p


def _mem_total() -> int:
    """The machine's RAM in bytes (0 where /proc/meminfo is missing)."""
    try:
        with open("/proc/meminfo") as f:
            return 1024 * int(next(line for line in f if line.startswith("MemTotal")).split()[1])
    except (OSError, StopIteration, ValueError):
        return 0


def _w3_full(r: Result, cfg: Config) -> dict[str, Any]:
    """The full W3 (100x100, B = 100 x T = 1000; quick: 50x50, 10 x 100): one E-step on sparse
    evidence (the target) and the dense-evidence E-step in chunks. Returns the sizes, the two
    cases, the per-element bytes and the first chunk's log-likelihood."""
    n_full, B_full, T_full, chunk = (50, 10, 100, 5) if cfg.quick else (100, 100, 1000, 5)
    with r.phase("full W3 setup (GridWorld + NeighborNoise + simulate)"):
        full = gridworld(n_full, B_full, T_full, evidence=False)
    S_full = n_full * n_full
    r.info["full W3 setup seconds"] = {k: round(v, 2) for k, v in full.setup.items()}
    kind_full = kind(full.log_trans("auto"))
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
    per_elem = (r.memory[name]["peak"] - r.memory[name]["start"]) * 2**20 / (
        chunk * T_full * S_full)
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
    return {"S": S_full, "B": B_full, "T": T_full, "chunk": chunk, "A": full.model.n_actions,
            "sparse_case": sparse_case, "full_case": full_case, "per_elem": per_elem,
            "ll_chunk": ll_c, "observation setup": full.setup.get("observation model")}


def _w3_memory(r: Result, f: dict[str, Any], t_dense_full: float, exponent: float) -> dict:
    """The memory arithmetic of a one-call and a dense full W3, as info and notes."""
    S, B, T, A, per_elem = f["S"], f["B"], f["T"], f["A"], f["per_elem"]
    mem_total = _mem_total()
    one_call = per_elem * B * T * S
    dense_bytes = one_call + A * S**2 * 8 + DENSE_SS_ARRAYS * S**2 * 8
    r.info["full W3 memory arithmetic"] = {
        "machine RAM GiB": round(mem_total / 2**30, 1),
        "one (B, T, S) float64 array GiB": round(B * T * S * 8 / 2**30, 2),
        "measured bytes per B*T*S element (one chunk's peak - start)": round(per_elem, 1),
        "one-call E-step (sparse or dense) needs GiB, (B, T, S) arrays alone": round(
            one_call / 2**30, 1),
        "dense (S, S) float64 GiB": round(S**2 * 8 / 2**30, 2),
        "dense env (A, S, S) float64 GiB": round(A * S**2 * 8 / 2**30, 2),
        "one-call dense E-step needs GiB": round(dense_bytes / 2**30, 1),
        "dense E-step time, extrapolated s": round(t_dense_full, 0),
        "observation model setup s": round(f["observation setup"] or float("nan"), 2),
        "setup peak RSS MiB": r.memory["full W3 setup (GridWorld + NeighborNoise + simulate)"][
            "peak"]}
    fits = dense_bytes < 0.8 * mem_total
    r.note(f"Dense W3 at S = {S} is {'feasible' if fits else 'infeasible'} here: the dense "
           f"E-step would hold ~{dense_bytes / 2**30:.1f} GiB (the (A, S, S) table alone is "
           f"{A * S**2 * 8 / 2**30:.1f} GiB) on a {mem_total / 2**30:.0f} GiB machine; its "
           f"time extrapolates to ~{t_dense_full:.0f} s (S^{exponent:.2f} x B T from the "
           f"dense scaling runs). The dense path was not run at this size.")
    r.note(f"One engine call over all {B} trajectories materialises (B, T, S) float64 "
           f"arrays of {B * T * S * 8 / 2**30:.2f} GiB each (~{per_elem / 8:.1f} "
           f"alive at the peak, measured on one chunk), ~{one_call / 2**30:.1f} GiB in all, so "
           f"the full W3 runs in chunks of {f['chunk']} trajectories (counts and "
           f"log-likelihoods add up across chunks); each chunk's log_obs is built inside the "
           f"timed call.")
    return {"one_call_gib": one_call / 2**30, "dense_gib": dense_bytes / 2**30,
            "ram_gib": mem_total / 2**30}


def w3(cfg: Config) -> dict:
    grids = (10, 15, 20) if cfg.quick else (20, 30, 40, 50)
    B, T = (5, 50) if cfg.quick else (20, 100)
    r = Result("W3", cfg, f"scaling: n x n GridWorld for n in {grids}, B = {B} x T = {T}; "
                          f"full: 100x100 GridWorld, B = 100 x T = 1000")
    scaling, fit, last, p = _w3_scaling(r, cfg, grids, B, T)
    # the largest scaling point (S = 2500): ours vs hmmlearn, dense
    S_last = list(scaling)[-1]
    row = scaling[S_last]
    auto_case = r.case(f"E-step at S = {S_last}, auto", last["auto"], row["auto"]["kind"],
                       row["auto"]["log_lik"], f"ours E-step (auto) S={S_last}")
    dense_case = r.case(f"E-step at S = {S_last}, dense", last["dense"], "dense",
                        row["dense"]["log_lik"], f"ours E-step (dense) S={S_last}")
    hmm_peers(r, [auto_case, dense_case], p, cfg, n=1, T=20 if cfg.quick else 40)
    del p
    f = _w3_full(r, cfg)
    # the dense E-step's time at the full size, from the dense scaling fit and linear in B T
    t_dense_full = last["dense"].seconds * (f["S"] / S_last) ** fit["dense"] * \
        (f["B"] * f["T"]) / (B * T)
    memory = _w3_memory(r, f, t_dense_full, fit["dense"])
    r.note("The target row is the E-step on sparse evidence (pgm.SparseEvidence: the K states "
           "each NeighborNoise symbol allows), one call over every trajectory with the "
           "evidence built inside the timed call; it is what inference.em runs for this model. "
           "The dense-evidence row is the same E-step on (B, T, S) log_obs in chunks.")
    r.metrics = r.data["metrics"] = {
        "full_seconds": f["sparse_case"]["ours"]["seconds"],
        "chunked_dense_seconds": f["full_case"]["ours"]["seconds"], "S_full": f["S"],
        **memory, "S_cmp": S_last,
        "cmp_ratio_auto": auto_case["peers"][0]["ratio"],
        "cmp_ratio_dense": dense_case["peers"][0]["ratio"],
        "exponent_dense": fit["dense"], "exponent_auto": fit["auto"],
        "log_lik_chunk": f["ll_chunk"]}
    return r.data


# ------------------------------------------------------------------------------------- W4
def _w4_forward(r: Result, cfg: Config, p, B: int, S: int, T: int):
    """Our forward interleaved with the roofline: each run of ours is followed by a block of
    the same matmuls (T_roof of them, scaled to T), so both see the same load. Returns our
    timing, log-likelihood, the roofline runs and the per-run ratios."""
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
    scaled = "" if T_roof == T else f", {T_roof} timed and scaled x{T // T_roof}"
    return Timing(float(np.median(ll_runs)), ll_runs, 1), ll, roof_runs, pairs, scaled


def _w4_size(r: Result, cfg: Config, S: int, B: int, T: int, share: tuple) -> None:
    p = random_dense(S, B, T)
    with r.phase(f"ours forward-backward S={S}"):
        tf, post = measure(lambda p=p: E.ours_posterior(p), cfg.repeat, budget=cfg.budget)
    fb_case = r.case(f"S = {S}: forward-backward", tf, "dense",
                     float(post.log_likelihood.sum()), f"ours forward-backward S={S}")
    tl, ll, roof_runs, pairs, scaled = _w4_forward(r, cfg, p, B, S, T)
    ll_case = r.case(f"S = {S}: forward (log-likelihood)", tl, "dense", ll,
                     f"ours log-likelihood S={S}")
    hmm_peers(r, [fb_case], p, cfg, loglik_case=ll_case, n=share[0], T=share[1],
              ours_post=post)
    del post
    roof_s = float(np.median(roof_runs))
    shape = f"({B}, {S}) @ ({S}, {S}) float64"
    r.peer(ll_case, "roofline: T x matmul", Timing(
        roof_s, roof_runs, 1, f"roofline: {T} matmuls {shape}, timed right after each run "
                              f"of ours{scaled}"))
    r.peer(fb_case, "roofline: 3T x matmul", Timing(
        3 * roof_s, [3 * x for x in roof_runs], 1,
        "computed: 3 x the forward's roofline (the flops of forward, backward and counts)"))
    roof_gflops = 2 * B * S * S * T / roof_s / 1e9
    fb_gflops = 6 * B * S * S * T / tf.seconds / 1e9
    r.info[f"S = {S}"] = {
        "matmul roofline GFLOP/s": round(roof_gflops, 2),
        "ours forward GFLOP/s (2 B S^2 T flops)": round(2 * B * S * S * T / tl.seconds / 1e9, 2),
        "ours forward / roofline (median of paired runs)": round(float(np.median(pairs)), 3),
        "ours forward-backward GFLOP/s (6 B S^2 T flops)": round(fb_gflops, 2),
        "ours forward-backward / roofline": round(fb_gflops / roof_gflops, 3)}
    r.metrics[f"S{S}_fb_ratio"] = fb_case["peers"][0]["ratio"]
    r.metrics[f"S{S}_ll_ratio"] = ll_case["peers"][0]["ratio"]
    r.metrics[f"S{S}_roofline_fraction"] = float(np.median(pairs))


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
        _w4_size(r, cfg, S, B, T, hmm_share[S])
    r.metrics["sizes"] = list(sizes)
    r.note("The roofline peer is T float64 (B, S) @ (S, S) matmuls into a preallocated buffer "
           "(the forward's matvec flops and nothing else), timed right after each run of our "
           "forward so both see the same machine load; 'peer/ours' is then our fraction of the "
           "roofline. The forward-backward row compares with 3x that (forward, backward and the "
           "counts product have equal flops); the counts product is one large GEMM, faster "
           "than matvec-shaped calls, so that fraction can exceed 1.")
    return r.data
