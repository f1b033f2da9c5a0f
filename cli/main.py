"""The ``pgm`` command line: demo, simulate, fit, sample, report and render.

``main(argv)`` returns the exit status: 0 on success; 1 for a model, data or file error (one
line ``pgm: error: ...`` on stderr; ``--verbose`` prints the traceback instead), for lack of
memory (``pgm: error: not enough memory``) and for a bug (``pgm: internal error: ...``); 2 for a
usage error (an option that does not apply, contradictory options, a bad value); 130 when
interrupted (Ctrl-C) and 143 when terminated (SIGTERM). ``pgm fit --output`` keeps the best fit
so far on either signal. Warnings are one ``pgm: warning: ...`` line each.

The commands live in :mod:`cli.simulate`, :mod:`cli.fit`, :mod:`cli.sample`, :mod:`cli.report`
and :mod:`cli.demo` (demo, render); argument types and caps in :mod:`cli.args`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import traceback
import warnings

import torch

from pgm.errors import ModelError

from .args import UsageError, bounded_int, cpu_count, join_negative_values
from .common import PROG
from .compare import add_compare_parser
from .demo import add_demo_parser, add_render_parser, demo_layout
from .fit import add_fit_parser
from .report import add_report_parser
from .sample import add_sample_parser
from .simulate import add_simulate_parser

__all__ = ["build_parser", "demo_layout", "main"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C raises KeyboardInterrupt."""

    signal_number = 15


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Within: SIGTERM raises :class:`Terminated` (main thread only), so that it gets the
    message, the kept checkpoint and the clean-up that Ctrl-C gets."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the ``pgm`` command and its subcommands."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars or chatter (tables and results only)")
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback on errors")
    parser = argparse.ArgumentParser(
        prog=PROG, description="Policy recognition: simulate demonstrations, recover the "
        "policy behind them (EM, variational Bayes, Gibbs sampling), draw the Figure 3.1 "
        "network.",
        epilog=f"Start with `{PROG} demo`; `{PROG} COMMAND --help` for each command's options.")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="show the full traceback on errors")
    parser.add_argument("--threads", type=bounded_int(1, cpu_count(), f"a number of threads "
                                                      f"in 1..{cpu_count()} (the CPUs)"),
                        metavar="N", help="torch threads (default 1, or as OMP_NUM_THREADS "
                        "says; at most the number of CPUs)")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_demo_parser(sub, common)
    add_simulate_parser(sub, common)
    add_fit_parser(sub, common)
    add_sample_parser(sub, common)
    add_report_parser(sub, common)
    add_compare_parser(sub, common)
    add_render_parser(sub, common)
    return parser


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("policy-recognition")
    except Exception:  # not installed as a distribution
        return "unknown"


def _error_message(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return " ".join(str(exc).split()) or type(exc).__name__


def _failure(args, exc: BaseException) -> int:
    """Report an exception that ended a command: one line (``--verbose``: the traceback)."""
    if getattr(args, "verbose", False):
        traceback.print_exception(exc)
        return 1
    if isinstance(exc, ModelError | OSError):
        line = f"error: {_error_message(exc)}"
    elif isinstance(exc, MemoryError | torch.OutOfMemoryError):
        line = (f"error: not enough memory ({_error_message(exc)[:200]}); try smaller inputs "
                f"(--verbose for the traceback)")
    else:
        line = (f"internal error: {type(exc).__name__}: {_error_message(exc)[:300]} (a bug; "
                f"--verbose shows the traceback, please report it)")
    print(f"{PROG}: {line}", file=sys.stderr, flush=True)
    return 1


def _run(args) -> int:
    try:
        if args.check is not None:
            args.check(args)
        return args.func(args)
    except UsageError as exc:
        args.parser.error(str(exc))  # usage and the message on stderr, SystemExit(2)
    except KeyboardInterrupt as exc:
        from .fit import interrupt_status

        status, what = interrupt_status(exc)
        print(f"{PROG}: {what}", file=sys.stderr, flush=True)
        return status
    except Exception as exc:  # every other failure becomes one line
        return _failure(args, exc)
    return 1  # not reached: parser.error exits


def main(argv: list[str] | None = None) -> int:
    """Run the ``pgm`` command line with ``argv`` (default ``sys.argv[1:]``); the exit status."""
    parser = build_parser()
    argv = join_negative_values(list(sys.argv[1:] if argv is None else argv))
    threads = torch.get_num_threads()
    try:
        with _sigterm_as_interrupt():
            args = parser.parse_args(argv)
            if args.threads is not None:
                torch.set_num_threads(args.threads)
            elif "OMP_NUM_THREADS" not in os.environ:
                # the models are small: one thread is as fast alone and far faster on a busy
                # machine (spinning OpenMP workers fighting other processes slow EM by 10x)
                torch.set_num_threads(1)
            with warnings.catch_warnings():
                warnings.showwarning = _show_warning
                return _run(args)
    except SystemExit as exc:  # --help, --version or a usage error (status 2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt as exc:  # while parsing
        from .fit import interrupt_status

        status, what = interrupt_status(exc)
        print(f"{PROG}: {what}", file=sys.stderr, flush=True)
        return status
    finally:
        torch.set_num_threads(threads)
