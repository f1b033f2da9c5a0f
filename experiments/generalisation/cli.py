"""The command line: ``python -m experiments.generalisation [options]``."""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import time
from datetime import datetime, timezone

from . import __doc__ as DOC
from .cache import load_cache, run
from .config import EXPERTS, PRIORS, QUICK, RESULTS, ROOT, Study, fingerprint
from .plot import plot
from .report import build_report
from .runlog import git_commit, log_invocation, machine, read_log


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments.generalisation",
                                description=DOC.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..SEEDS-1 (default 20)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 20], help="grid sides")
    p.add_argument("--n-traj", type=int, nargs="+", default=[1, 2, 5, 10, 20],
                   help="numbers of training trajectories")
    p.add_argument("--n-traj-large", type=int, nargs="+", default=None,
                   help="numbers of trajectories for grids of side >= 20 (default: --n-traj)")
    p.add_argument("--experts", nargs="+", default=list(EXPERTS), choices=EXPERTS)
    p.add_argument("--priors", nargs="+", default=list(PRIORS), choices=PRIORS)
    p.add_argument("--workers", type=int, default=2,
                   help="processes (at most 2 without --address)")
    p.add_argument("--address", default=None,
                   help="run the fits on Ray: 'local', 'auto' or 'ray://HOST:PORT' (the ray "
                        "extra; default: a local process pool)")
    p.add_argument("--quick", action="store_true",
                   help="tiny smoke configuration: 6x6 and 8x8, N = 1, 3, 2 seeds")
    p.add_argument("--resume", action="store_true",
                   help="keep the cached results of the same settings and add the rest")
    p.add_argument("--name", default=None,
                   help="basename of the .jsonl/.md/.png/.runs.json under experiments/results "
                        "(default generalisation, generalisation-quick with --quick)")
    p.add_argument("--reduction", default="",
                   help="a sentence for the report describing how this run was reduced")
    p.add_argument("--report-only", action="store_true",
                   help="no fitting: rebuild the report and plot from the cache")
    return p


def parse_args(argv=None) -> tuple[Study, argparse.Namespace]:
    """(the study, the remaining options incl. ``command``, the invocation as text)."""
    args = _parser().parse_args(argv)
    if args.quick:
        study = QUICK if args.name is None else Study(**{**QUICK.__dict__, "name": args.name})
    else:
        study = Study(sizes=tuple(args.sizes), n_traj=tuple(args.n_traj),
                      n_traj_large=tuple(args.n_traj_large) if args.n_traj_large else None,
                      experts=tuple(args.experts), priors=tuple(args.priors), seeds=args.seeds,
                      name=args.name or "generalisation")
    args.workers = max(1, args.workers if args.address else min(args.workers, 2))
    args.command = "python -m experiments.generalisation " + shlex.join(
        sys.argv[1:] if argv is None else list(argv))
    return study, args


def _terminate(signum, frame):
    raise SystemExit(128 + signum)  # unwinds through the pool, which stops its workers


def main(argv=None) -> int:
    """Fit (or with ``--report-only`` just read) the study's results; write the report, the
    plot and, after fitting, the run log."""
    study, args = parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    fp, cache = fingerprint(), RESULTS / f"{study.name}.jsonl"
    log_path = RESULTS / f"{study.name}.runs.json"
    start = time.perf_counter()
    if args.report_only:
        records = load_cache(cache, fp)
    else:
        started = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        commit, where = git_commit(), machine()
        before = sum(study.covers(r) for r in load_cache(cache, fp)) if args.resume else 0
        records = run(study, fp, cache, args.resume, args.workers, address=args.address)
        new = sum(study.covers(r) for r in records) - before
        log_invocation(log_path, {
            "command": args.command, "started": started, "commit": commit, "machine": where,
            "workers": args.workers, "minutes": round((time.perf_counter() - start) / 60, 1),
            "new_results": new, "reduction": args.reduction}, keep=args.resume)
    log = read_log(log_path)
    # the reduction of the latest invocation that fitted (a full rerun has none)
    reduction = args.reduction if not args.report_only or not log else \
        log[-1].get("reduction", "")
    md = RESULTS / f"{study.name}.md"
    md.write_text(build_report(study, records, log, args.command, reduction))
    png = plot(study, records, RESULTS / f"{study.name}.png")
    print(f"{sum(study.covers(r) for r in records)} results; wrote "
          f"{os.path.relpath(md, ROOT)} and {os.path.relpath(png, ROOT)} in "
          f"{time.perf_counter() - start:.0f} s")
    return 0
