"""Tables (terminal and Markdown), the merge of repeated rounds, and the issue's targets."""

from __future__ import annotations

import math
import statistics
from typing import Any

from ._timing import XLA_ONE_THREAD

#: the peers of the bench-peers extra (their rows also appear in the peers section)
PEERS = ("dynamax", "pomegranate")

HEADER = ["case", "ours: engine", "ours (s)", "peer", "peer (s)", "peer/ours",
          "max rel diff (log-lik)", "other checks", "peak RSS ours / peer (MiB)"]


# ------------------------------------------------------------------------------ formatting
def fmt_s(x: float | None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if x >= 100:
        return f"{x:.0f}"
    if x >= 0.1:
        return f"{x:.3g}"
    return f"{x:.2g}" if x >= 1e-3 else f"{x:.2e}"


def fmt_ratio(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:.3g}x" if x < 1000 else f"{x:.0f}x"


def fmt_diff(x: float | None) -> str:
    return "-" if x is None else f"{x:.1e}"


def _peak(result: dict, phase: str | None) -> str:
    if phase is None or phase not in result["memory"]:
        return "-"
    return f"{result['memory'][phase]['peak']:.0f}"


def case_rows(result: dict, only: tuple[str, ...] | None = None
              ) -> tuple[list[list[str]], list[str]]:
    """Table rows of a workload and its footnotes (how extrapolated numbers were obtained);
    ``only``: keep just the peers whose names start with one of these (and their cases)."""
    rows, notes = [], []

    def mark(timing: dict) -> str:
        how = timing.get("extrapolated")
        if not how:
            return ""
        if how not in notes:
            notes.append(how)
        return f" [{notes.index(how) + 1}]"

    for case in result["cases"]:
        ours = case["ours"]
        ours_s = fmt_s(ours["seconds"]) + mark(ours)
        if len(ours.get("runs", [])) > 1:
            ours_s += f" (n={len(ours['runs'])})"
        peers = case["peers"] or [None]
        if only is not None:
            peers = [p for p in case["peers"] if p["peer"].startswith(only)]
        for peer in peers:
            if peer is None:
                rows.append([case["case"], case["engine"], ours_s, "-", "-", "-", "-", "-",
                             f"{_peak(result, case['memory'])} / -"])
                continue
            ratio = fmt_ratio(peer["ratio"])
            if len(peer.get("ratio_rounds", [])) > 1:
                lo, hi = min(peer["ratio_rounds"]), max(peer["ratio_rounds"])
                ratio += f" ({lo:.3g}-{hi:.3g})"
            checks = "; ".join(f"{k} {v:.1e}" for k, v in peer["checks"].items()) or "-"
            rows.append([case["case"], case["engine"], ours_s, peer["peer"],
                         fmt_s(peer["timing"]["seconds"]) + mark(peer["timing"]), ratio,
                         fmt_diff(peer["rel_diff"]), checks,
                         f"{_peak(result, case['memory'])} / {_peak(result, peer['memory'])}"])
    return rows, notes


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_value(x)}" for k, x in v.items())
    if isinstance(v, list):
        return ", ".join(_value(x) for x in v)
    return str(v)


def info_lines(result: dict) -> list[str]:
    lines = []
    for key, value in result["info"].items():
        if isinstance(value, dict) and any(isinstance(v, dict) for v in value.values()):
            lines.append(f"{key}:")
            lines += [f"    {k}: {_value(v)}" for k, v in value.items()]
        else:
            lines.append(f"{key}: {_value(value)}")
    return lines


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    def esc(cell: str) -> str:
        return cell.replace("|", "\\|")

    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def text_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def format_text(result: dict) -> str:
    if "error" in result:
        return f"== {result['workload']}: FAILED\n{result['error']}"
    rows, notes = case_rows(result)
    out = [f"== {result['workload']}: {result['title']}", f"   {result['setup']}",
           text_table(HEADER, rows)]
    out += [f"   [{i + 1}] {n}" for i, n in enumerate(notes)]
    out += ["   " + line for line in info_lines(result)]
    out += [f"   note: {n}" for n in result["notes"]]
    out += [f"   skipped: {n}" for n in result.get("skipped", [])]
    out.append(f"   wall {result['wall_seconds']:.1f} s, peak RSS {result['peak_rss_mb']:.0f} MiB, "
               f"threads {result['threads']}")
    return "\n".join(out)


def format_markdown(result: dict) -> str:
    if "error" in result:
        return f"## {result['workload']}\n\nFAILED:\n\n```\n{result['error']}\n```\n"
    rows, notes = case_rows(result)
    out = [f"## {result['workload']}: {result['title']}", "", f"Setup: {result['setup']}.", "",
           markdown_table(HEADER, rows), ""]
    out += [f"[{i + 1}] {n}  " for i, n in enumerate(notes)]
    if notes:
        out.append("")
    out += [f"- {line.strip()}" if not line.startswith("    ") else f"  - {line.strip()}"
            for line in info_lines(result)]
    out += [f"- Note: {n}" for n in result["notes"]]
    out += [f"- Skipped: {n}" for n in result.get("skipped", [])]
    out.append(f"- Wall time of the workload process {result['wall_seconds']:.0f} s (median over "
               f"rounds), peak RSS {result['peak_rss_mb']:.0f} MiB; the per-row peaks are each "
               f"phase's own high-water mark (reset before it), inputs included.")
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------ rounds
_MAX_KEYS = ("rel_diff", "peak", "start", "peak_rss_mb")


def _merge(values: list, key: str = "") -> Any:
    first = values[0]
    if isinstance(first, dict):
        keys = list(first)
        return {k: _merge([v[k] for v in values if isinstance(v, dict) and k in v], k)
                for k in keys}
    if isinstance(first, list):
        if key == "runs":
            return [x for v in values for x in v]
        if all(isinstance(v, list) and len(v) == len(first) for v in values):
            return [_merge([v[i] for v in values], key) for i in range(len(first))]
        return first
    if isinstance(first, bool):
        return all(values)
    if isinstance(first, (int, float)):
        nums = [v for v in values if isinstance(v, (int, float)) and v is not None]
        if any(k in key for k in _MAX_KEYS) or key.startswith("max "):
            return max(nums)
        if isinstance(first, int) and key not in ("seconds",):
            return int(statistics.median(nums)) if all(isinstance(v, int) for v in nums) \
                else statistics.median(nums)
        return statistics.median(nums)
    return first


def merge_rounds(rounds: list[dict]) -> dict:
    """One result from the same workload run in several rounds: medians of times and ratios,
    maxima of differences and memory; each peer keeps its per-round ratios."""
    ok = [r for r in rounds if "error" not in r]
    if not ok:
        return rounds[0]
    merged = _merge(ok)
    merged["rounds"] = len(ok)
    merged["notes"] = [
        note if all(i < len(r["notes"]) and r["notes"][i] == note for r in ok)
        else f"{note} (numbers of round 1 of {len(ok)})"
        for i, note in enumerate(ok[0]["notes"])]
    for c, case in enumerate(merged["cases"]):
        for p, peer in enumerate(case["peers"]):
            peer["ratio_rounds"] = [r["cases"][c]["peers"][p]["ratio"] for r in ok
                                    if c < len(r["cases"]) and p < len(r["cases"][c]["peers"])]
    return merged


# ------------------------------------------------------------------------------ targets
def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("met" if ok else "NOT met")


def targets(results: dict[str, dict]) -> list[list[str]]:
    """[target, measured, verdict] for each of the issue's targets present in ``results``."""
    rows = []

    def m(name):
        r = results.get(name)
        return None if r is None or "error" in r else r["metrics"]

    if (w := m("W5")) is not None:
        rows.append(["W5: >= 1000x TraceEnum (log-likelihood, same model)",
                     f"sparse evidence {fmt_ratio(w['loglik_ratio'])} (E-step "
                     f"{fmt_ratio(w['estep_ratio'])}); dense evidence "
                     f"{fmt_ratio(w['loglik_ratio_dense'])} (E-step "
                     f"{fmt_ratio(w['estep_ratio_dense'])}), "
                     f"rel diff {fmt_diff(w['rel_diff'])}",
                     _verdict(w["loglik_ratio"] >= 1000 and w["rel_diff"] <= 1e-9)])
    if (w := m("W1")) is not None:
        rows.append(["W1: >= 5x hmmlearn throughput (E-step)",
                     f"vs score_samples {fmt_ratio(w['estep_ratio'])}, vs hmmlearn E-step (xi) "
                     f"{fmt_ratio(w['estep_ratio_xi'])}; EM fit vs hmmlearn-equivalent "
                     f"{fmt_ratio(w['em_ratio'])} / {fmt_ratio(w['em_ratio_xi'])}",
                     _verdict(w["estep_ratio"] >= 5)])
    if (w := m("W4")) is not None:
        sizes = w["sizes"]
        rows.append(["W4: >= 5x hmmlearn throughput (forward-backward)",
                     ", ".join(f"S = {S}: {fmt_ratio(w[f'S{S}_fb_ratio'])}" for S in sizes),
                     _verdict(all(w[f"S{S}_fb_ratio"] >= 5 for S in sizes))])
        rows.append(["W4: forward at >= 50% of the matmul roofline",
                     ", ".join(f"S = {S}: {100 * w[f'S{S}_roofline_fraction']:.0f}%"
                               for S in sizes),
                     _verdict(all(w[f"S{S}_roofline_fraction"] >= 0.5 for S in sizes))])
    if (w := m("W3")) is not None:
        rows.append([f"W3: sparse one E-step < 5 s (S = {w['S_full']})",
                     f"{fmt_s(w['full_seconds'])} s (sparse evidence, one call; on dense "
                     f"evidence {fmt_s(w['chunked_dense_seconds'])} s in chunks, as one call "
                     f"it would need {w['one_call_gib']:.0f} GiB of {w['ram_gib']:.0f} GiB)",
                     _verdict(w["full_seconds"] < 5)])
        rows.append([f"W3: at S = {w['S_cmp']} >= 50x hmmlearn (dense)",
                     f"ours auto {fmt_ratio(w['cmp_ratio_auto'])}, ours dense "
                     f"{fmt_ratio(w['cmp_ratio_dense'])}",
                     _verdict(w["cmp_ratio_auto"] >= 50)])
    if (w := m("W2")) is not None:
        rows += _w2_targets(w)
    return rows + _first_call_and_gpu_targets(m("C1"), m("G1")) + _peer_targets(results, m("W2"))


def _w2_targets(w: dict) -> list[list[str]]:
    """W2's targets: linear in T, 10^5 steps in under 2 s, the E-step's peak memory."""
    linear = abs(w["exponent_loglik"] - 1) <= 0.15 and abs(w["exponent_posterior"] - 1) <= 0.15
    rows = [["W2: linear in T", f"exponents: log-lik {w['exponent_loglik']:.2f}, "
             f"posterior {w['exponent_posterior']:.2f}", _verdict(linear)],
            [f"W2: {w['T_max']} steps < 2 s", f"log-lik {fmt_s(w['loglik_seconds'])} s, "
             f"posterior {fmt_s(w['posterior_seconds'])} s",
             _verdict(w["posterior_seconds"] < 2 and w["loglik_seconds"] < 2)]]
    if "estep_memory_arrays" in w:
        memory = w["estep_memory_arrays"]
        rows.append(["W2: the dense-evidence E-step holds at most alpha and the evidence "
                     "(<= 3 (B, T, S) arrays beyond its input)",
                     "; ".join(f"{k} {v:.1f}" for k, v in memory.items())
                     + " arrays beyond the input",
                     _verdict(memory["expected_counts, numba (counts only)"] <= 3)])
    return rows


def _first_call_and_gpu_targets(c1: dict | None, g1: dict | None) -> list[list[str]]:
    """Issue 16's items 3 (no first-call surprise) and 4 (GPU rows, or why not measured)."""
    rows = []
    if c1 is not None:
        rows.append(["No first-call surprise: kernels compiled at setup (cold against warm "
                     "pgm demo)", f"warm {fmt_s(c1['warm_seconds'])} s, empty numba cache "
                     f"{fmt_s(c1['cold_seconds'])} s",
                     _verdict(c1["warm_seconds"] < c1["cold_seconds"])])
    if g1 is not None:
        rows.append(["GPU: the torch and scan backends on CUDA (issue 16, item 4)",
                     ", ".join(f"{k}: {fmt_ratio(v)} numba on the CPU"
                               for k, v in g1["ratios"].items()) if g1["measured"] else
                     "not measured: no CUDA device on this machine",
                     "measured" if g1["measured"] else "not measured"])
    return rows


def _peer_targets(results: dict[str, dict], w2: dict | None) -> list[list[str]]:
    """The targets against dynamax and pomegranate (issue 16)."""
    rows = []
    if w2 is not None and "dynamax_loglik_ratio" in w2:
        pair = (w2["dynamax_loglik_ratio"], w2["dynamax_smoother_ratio"])
        rows.append(["W2: >= 1.5x dynamax (hmm_filter, hmm_smoother without pairwise)",
                     "dynamax not installed" if None in pair else
                     f"log-lik {fmt_ratio(pair[0])}, smoother {fmt_ratio(pair[1])} (smoother + "
                     f"trans_probs {fmt_ratio(w2['dynamax_pairwise_ratio'])})",
                     _verdict(None if None in pair else min(pair) >= 1.5)])
    slowest = _slowest_peer_row(results)
    if slowest is not None:
        rows.append(["ahead of every dynamax and pomegranate row (W1, W2, W6)",
                     f"slowest ratio {fmt_ratio(slowest[0])}: {slowest[1]}",
                     _verdict(slowest[0] >= 1)])
    return rows


def peer_rows(results: dict[str, dict]) -> list[tuple[str, dict, dict]]:
    """(workload, case, peer) for every dynamax and pomegranate row."""
    return [(name, case, peer) for name, result in results.items() if "error" not in result
            for case in result["cases"] for peer in case["peers"]
            if peer["peer"].startswith(PEERS)]


def _slowest_peer_row(results: dict[str, dict]) -> tuple[float, str] | None:
    rows = peer_rows(results)
    if not rows:
        return None
    name, case, peer = min(rows, key=lambda row: row[2]["ratio"])
    return peer["ratio"], f"{name} {case['case']} vs {peer['peer']}"


# ------------------------------------------------------------------------------ peers section
#: info keys of a workload that belong in the peers section
_PEER_INFO = ("first call seconds", "dynamax", "torch threads changed")


def peers_markdown(results: dict[str, dict], meta: dict) -> str:
    """The "Peers: dynamax and pomegranate" section: every dynamax and pomegranate row, per
    workload, with its provenance (command, date, commit, load, versions)."""
    v = meta["versions"]
    load = ", ".join(f"{x:.2f}" for x in meta["load_average"])
    load_end = ", ".join(f"{x:.2f}" for x in meta.get("load_average_end", meta["load_average"]))
    out = ["## Peers: dynamax and pomegranate", "",
           f"From `{meta['command']}` on {meta['date']} (UTC), commit {meta['commit']}, load "
           f"average {load} at the start and {load_end} at the end ({meta['cpu']}, "
           f"{meta['nproc']} cores, shared). dynamax {v.get('dynamax', '?')} on jax "
           f"{v.get('jax', '?')} (CPU, float64 by JAX_ENABLE_X64=1, one thread by XLA_FLAGS="
           f"\"{XLA_ONE_THREAD}\" when threads = 1); pomegranate "
           f"{v.get('pomegranate', '?')} on torch {v.get('torch', '?')}. Install them with "
           f"`pip install '.[bench-peers]'`; without them these rows are skipped with a note. "
           f"`peer/ours` > 1 means ours is faster; 'max rel diff (log-lik)' and the checks "
           f"compare each peer with our engine on the same inputs (on the same share of them "
           f"where a peer ran on a share).", ""]
    for name, result in results.items():
        if "error" in result:
            continue
        rows, notes = case_rows(result, PEERS)
        extra = [f"- {k}: {_value(x)}" for k, x in result["info"].items()
                 if k.startswith(_PEER_INFO)]
        skipped = [f"- Skipped: {n}" for n in result.get("skipped", [])
                   if n.startswith(PEERS)]
        if not (rows or skipped):
            continue
        out += [f"### {name}: {result['title']}", "", f"Setup: {result['setup']}.", ""]
        if rows:
            out += [markdown_table(HEADER, rows), ""]
        out += [f"[{i + 1}] {n}  " for i, n in enumerate(notes)] + ([""] if notes else [])
        out += extra + skipped + [""]
    return "\n".join(out).rstrip() + "\n"
