"""Run one workload in this (fresh) process: ``python -m bench._worker W1 --json``.

The thread count is fixed before torch or numpy is imported; with ``--json`` the result is
printed as one JSON line on stdout (progress goes to stderr), else as a table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from . import WORKLOADS
from ._timing import available_cores, set_thread_env


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench._worker", description=__doc__)
    ap.add_argument("workload", choices=WORKLOADS)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    ap.add_argument("--quick", action="store_true", help="seconds-long smoke sizes")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs (median) after a warm-up")
    ap.add_argument("--threads", type=int, default=available_cores())
    ap.add_argument("--budget", type=float, default=60.0,
                    help="seconds one measurement may take before fewer runs are made")
    args = ap.parse_args(argv)
    set_thread_env(args.threads)

    import warnings

    warnings.simplefilter("ignore")
    from ._timing import apply_threads, peak_rss_mb
    from .workloads import WORKLOAD_FUNCTIONS, Config

    threads = apply_threads(args.threads)
    start = time.perf_counter()
    result = WORKLOAD_FUNCTIONS[args.workload](
        Config(quick=args.quick, repeat=args.repeat, budget=args.budget))
    result["wall_seconds"] = time.perf_counter() - start
    result["threads"] = threads
    result["peak_rss_mb"] = max([peak_rss_mb()] + [m["peak"] for m in result["memory"].values()])
    if args.json:
        print(json.dumps(result))
    else:
        from .report import format_text

        print(format_text(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
