"""``pgm fit``: recover a deterministic policy by (MAP-)EM from a demonstrations file that
describes its model.

Everything that can be checked is checked before the fit starts: the options, the outputs
(suffix, not the input, not a device, directory writable), the file, the model it describes,
the true actions and states it carries, ``meta['true_policy']`` (range and type; a true policy
that cannot explain the data is reported, with log-likelihood -inf), the plot's size, the
folds and the prior's hyperparameters against the data. With ``--output`` the best fit so far
is saved after every restart; on Ctrl-C or SIGTERM that file is kept and one line says where.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from pgm.errors import ModelError

from . import priors, report
from .args import MAX_RESTARTS, bounded_int, seed
from .common import (
    PROG,
    Console,
    accuracies,
    check_outputs,
    label,
    load_demos,
    title,
    true_log_likelihood,
    true_policy,
    wrote,
)

__all__ = ["add_fit_parser", "check_fit", "cmd_fit", "interrupt_status"]

PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def check_fit(args) -> None:
    """Options that do not apply or contradict each other: UsageError before any work."""
    priors.check_prior_options(args)


@dataclass
class _Job:
    """A fit's inputs, all checked: the model, the data, the truth and the plot's goal."""

    path: Path
    model: object
    demos: object
    true: torch.Tensor | None
    true_ll: float | None
    visited: torch.Tensor | None
    goal: tuple[int, int] | None


def _goal(meta: dict, path: Path) -> tuple[int, int] | None:
    """meta["goal"] as a (row, col) cell to mark on the plot, or None; ModelError if malformed."""
    goal = meta.get("goal")
    if goal is None:
        return None
    if not (isinstance(goal, list) and len(goal) == 2 and
            all(isinstance(v, int) and not isinstance(v, bool) for v in goal)):
        raise ModelError(f"{path}: meta['goal'] must be a [row, col] pair of integers, got "
                         f"{json.dumps(goal)[:60]}")
    return goal[0], goal[1]


def _prepare(args) -> _Job:
    """Load and check everything the fit needs (ModelError before any long work)."""
    from models import model_from_description

    from .plots import check_plottable

    path = Path(args.demos)
    check_outputs({"--output": (args.output, (".json",)), "--plot": (args.plot, PLOT_SUFFIXES)},
                  inputs=(path,))
    demos = load_demos(path)
    description = demos.meta.get("model")
    if not description:
        raise ModelError(f"{path} carries no model description (meta['model']), so the model "
                         f"cannot be rebuilt; write the file with `{PROG} simulate`, or save "
                         f"Demonstrations with meta={{'model': model.describe()}}")
    model = model_from_description(description)
    model.check(demos)
    demos.check_truth(model.n_states, model.n_actions)
    if args.plot:
        if model.env.coords is None:
            raise ModelError(f"--plot needs an environment with (row, col) coordinates; "
                             f"{label(model.env)} has none")
        check_plottable(model.env)
    priors.check_prior_for_data(args, model.env, len(demos))
    true = true_policy(demos.meta, model.n_states, model.n_actions)
    true_ll = None if true is None else true_log_likelihood(model, demos, true)
    visited = demos.visited(model.n_states) if demos.states is not None else None
    goal = _goal(demos.meta, path) if args.plot else None
    return _Job(path, model, demos, true, true_ll, visited, goal)


def interrupt_status(exc: KeyboardInterrupt) -> tuple[int, str]:
    """(exit status, what happened) of Ctrl-C (130) or SIGTERM (143)."""
    number = getattr(exc, "signal_number", 2)
    return 128 + number, "terminated (SIGTERM)" if number == 15 else "interrupted"


def _choose_beta(args, job: _Job, make_prior, con: Console) -> float:
    if not args.cv:
        return args.beta
    import inference

    selection = inference.cross_validate(job.model, job.demos, make_prior, args.cv,
                                         n_folds=args.folds, seed=args.seed,
                                         n_restarts=args.restarts, max_iter=args.max_iter)
    con.say(selection.table())
    return selection.best


def _run(args, job: _Job, prior) -> object | int:
    """EM with a checkpoint after each restart; the result, or the exit status when
    interrupted after a checkpoint."""
    import inference

    saved = []  # restarts done at each checkpoint

    def checkpoint(best, done: int) -> None:
        """Save the best fit so far (atomically): an interruption then loses at most the
        restart it interrupts. The last one is the final file."""
        if not args.output:
            return
        extra = {"source": str(job.path)}
        if job.true is not None:
            extra.update(true_policy=job.true.tolist(),
                         accuracy=accuracies(best.policy, job.true, job.visited))
        if done < args.restarts:
            extra["partial"] = {"restarts_done": done, "restarts_requested": args.restarts}
        report.write_fit(args.output, job.model, best, prior=prior, **extra)
        saved.append(done)

    try:
        return inference.em(job.model, job.demos, prior, n_restarts=args.restarts,
                            seed=args.seed, on_restart=checkpoint, max_iter=args.max_iter,
                            learn_initial=args.learn_initial, engine=args.engine,
                            progress=not args.quiet)
    except KeyboardInterrupt as exc:
        if not saved:
            raise
        status, what = interrupt_status(exc)
        print(f"{PROG}: {what} after {saved[-1]} of {args.restarts} restarts; the best fit "
              f"so far is in {args.output}", file=sys.stderr, flush=True)
        return status


def cmd_fit(args) -> int:
    """Fit a deterministic policy by EM to a demonstrations file that describes its model."""
    con = Console(args.quiet)
    job = _prepare(args)
    make_prior = priors.prior_factory(args, job.model.env)
    beta = _choose_beta(args, job, make_prior, con)
    prior = make_prior(beta)
    con.say(f"{job.path}: {len(job.demos)} trajectories; model {job.model!r}; prior "
            f"{priors.describe_prior(args, beta)}; fitting by EM with {args.restarts} "
            f"restart(s), engine {args.engine}...")
    result = _run(args, job, prior)
    if isinstance(result, int):
        return result
    report.print_table(report.summary_rows(job.model, job.demos, result, job.true,
                                           true_log_likelihood=job.true_ll),
                       title=title(job.model, job.demos))
    if args.output:  # written by the last checkpoint
        con.say(wrote(args.output))
    if args.plot:
        from .plots import plot_policies

        plot_policies(job.model.env, job.true, result.policy, job.visited, args.plot,
                      goal=job.goal)
        con.say(wrote(args.plot))
    return 0


def add_fit_parser(sub, common) -> argparse.ArgumentParser:
    """The ``fit`` subcommand's parser."""
    fit = sub.add_parser("fit", parents=[common], help="recover a policy by EM from a file",
                         description="Fit a deterministic policy by EM to demonstrations whose "
                         f"file carries a model description (as written by `{PROG} simulate` "
                         f"or `{PROG} demo`).")
    fit.add_argument("demos", help="demonstrations file (.npz or .csv)")
    fit.add_argument("--restarts", type=bounded_int(1, MAX_RESTARTS), default=5,
                     help=f"EM restarts (default 5, at most {MAX_RESTARTS})")
    fit.add_argument("--seed", type=seed, default=0,
                     help="seed of the random restarts (default 0)")
    fit.add_argument("--max-iter", type=bounded_int(1, 10**6), default=100,
                     help="hard-EM iterations per restart (default 100)")
    fit.add_argument("--learn-initial", action="store_true",
                     help="also estimate the initial-state distribution")
    fit.add_argument("--engine", choices=("chain", "enum"), default="chain",
                     help="E-step engine: chain (fast) or enum (Pyro TraceEnum) (default chain)")
    fit.add_argument("--output", help="write the fit as JSON here (.json)")
    fit.add_argument("--plot", help="draw the recovered (and true) policy here (.png/.svg/.pdf)")
    priors.add_prior_arguments(fit)
    fit.set_defaults(func=cmd_fit, check=check_fit, parser=fit)
    return fit

