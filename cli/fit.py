"""``pgm fit``: estimate the policy behind a demonstrations file that describes its model.

``--method em`` (default): (MAP-)EM, a deterministic (S,) policy, or a stochastic (S, A) one
under ``--prior dirichlet[:ALPHA]`` (its MAP; alpha = 1 is stochastic maximum likelihood);
``--method vb``: variational Bayes under ``--prior dirichlet[:ALPHA]``, the Dirichlet
posterior q(pi) and its ELBO (:func:`inference.vb`); ``--method gibbs``: posterior samples
(:func:`inference.sample_posterior`, as ``pgm sample``), the action marginals and the mode.
``--model SPEC`` fits a variant (:func:`models.variants.from_spec`) on the file's environment
and sensor; a file whose description names a variant is fitted as that variant. Every result
is saved by :func:`inference.save` and read back by :func:`inference.load` (``pgm report``).

Everything that can be checked is checked before the fit starts: the options, the outputs
(suffix, not the input, not a device, directory writable), the file, the model it describes,
the true actions and states it carries, ``meta['true_policy']`` (range and type; a true policy
that cannot explain the data is reported, with log-likelihood -inf), the plot's size, the
folds and the prior's hyperparameters against the data. With ``--output`` the best EM fit so
far is saved after every restart; on Ctrl-C or SIGTERM that file is kept and one line says
where.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys

from pgm.errors import ModelError

from . import priors, report
from .args import MAX_RESTARTS, UsageError, bounded_int, seed
from .common import PROG, Console, accuracies, add_import_argument, title, wrote
from .job import PLOT_SUFFIXES, Job, prepare
from .sample import SAMPLING_OPTIONS, add_sampling_arguments, check_sampling_options

__all__ = ["METHODS", "add_fit_parser", "check_fit", "cmd_fit", "interrupt_status"]

#: The estimators of ``--method`` and what each does.
METHODS = {"em": "(MAP-)EM: the most probable policy (deterministic, or (S, A) under dirichlet)",
           "vb": "variational Bayes under --prior dirichlet: the posterior q(pi) and its ELBO",
           "gibbs": "posterior samples (MCMC): action marginals, R-hat, ESS, the mode"}
#: The methods each option applies to (the options whose default is None until checked).
APPLIES = {"--restarts": ("em",), "--max-iter": ("em", "vb"), "--engine": ("em",),
           "--learn-initial": ("em",), "--cv": ("em",), "--seed": ("em", "gibbs"),
           **{option: ("gibbs",) for option in SAMPLING_OPTIONS}}
#: Defaults of the options above, per method.
DEFAULTS = {"restarts": 5, "max_iter": {"em": 100, "vb": 500}, "engine": "chain", "seed": 0}


def _given(args, option: str) -> bool:
    value = getattr(args, option[2:].replace("-", "_"))
    return value not in (None, False)


def check_fit(args) -> None:
    """Options that do not apply or contradict each other: UsageError before any work."""
    priors.check_prior_options(args)
    for option, methods in APPLIES.items():
        if _given(args, option) and args.method not in methods:
            raise UsageError(f"{option} does not apply to --method {args.method} (only to "
                             f"{', '.join(methods)})")
    if args.method == "vb" and args.prior != "dirichlet":
        raise UsageError(f"--method vb fits a Dirichlet posterior over a stochastic policy: "
                         f"give --prior dirichlet[:ALPHA] (e.g. dirichlet:1.0), not "
                         f"--prior {args.prior}")
    if args.prior in priors.STOCHASTIC and _given(args, "--restarts"):
        raise UsageError("--restarts does not apply to --prior dirichlet (its MAP-EM runs once, "
                         "from the uniform table)")
    if args.method == "gibbs":
        check_sampling_options(args)
    if args.prior in priors.STOCHASTIC:
        args.restarts = 1
    for key, value in DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value.get(args.method) if isinstance(value, dict) else value)


def _plot_check(args):
    """The check that ``--plot`` can be drawn (None without ``--plot``): policy arrows for a
    deterministic EM fit, action probabilities otherwise."""
    if not args.plot:
        return None
    from .plots import check_plottable
    from .sample import plot_check

    if args.method != "em" or args.prior in priors.STOCHASTIC:
        return plot_check(args)

    def check(model) -> None:
        if getattr(model, "n_policies", 1) != 1:
            raise ModelError(f"--plot draws one policy; the model has {model.n_policies}")
        check_plottable(model.env)

    return check


@contextlib.contextmanager
def signals_held():
    """Defer SIGINT and SIGTERM (delivered on exit) where the platform allows it."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def interrupt_status(exc: KeyboardInterrupt) -> tuple[int, str]:
    """(exit status, what happened) of Ctrl-C (130) or SIGTERM (143)."""
    number = getattr(exc, "signal_number", 2)
    return 128 + number, "terminated (SIGTERM)" if number == 15 else "interrupted"


def _choose_beta(args, job: Job, make_prior, con: Console) -> float:
    if not args.cv:
        return args.beta
    import inference

    selection = inference.cross_validate(job.model, job.demos, make_prior, args.cv,
                                         n_folds=args.folds, seed=args.seed,
                                         n_restarts=args.restarts, max_iter=args.max_iter)
    con.say(selection.table())
    return selection.best


def _run(args, job: Job, prior) -> object | int:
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
        with signals_held():  # a signal lands after ``saved`` knows about the new file
            report.write_fit(args.output, job.model, best, prior=prior, **extra)
            saved.append(done)

    try:
        result = inference.em(job.model, job.demos, prior, n_restarts=args.restarts,
                              seed=args.seed, on_restart=checkpoint, max_iter=args.max_iter,
                              learn_initial=args.learn_initial, engine=args.engine,
                              progress=not args.quiet)
        if not saved:  # a stochastic fit has no restarts, so no checkpoint
            checkpoint(result, args.restarts)
        return result
    except KeyboardInterrupt as exc:
        if not saved:
            raise
        status, what = interrupt_status(exc)
        print(f"{PROG}: {what} after {saved[-1]} of {args.restarts} restarts; the best fit "
              f"so far is in {args.output}", file=sys.stderr, flush=True)
        return status


def _em(args, job: Job, con: Console) -> int:
    """(MAP-)EM: fit, print the summary, plot; the exit status."""
    make_prior = priors.prior_factory(args, job.model.env)
    beta = _choose_beta(args, job, make_prior, con)
    prior = make_prior(beta)
    con.say(f"{job.path}: {len(job.demos)} trajectories; model {job.model!r}; prior "
            f"{priors.describe_prior(args, beta)}; fitting by "
            + (f"MAP-EM, engine {args.engine}..." if args.prior in priors.STOCHASTIC else
               f"EM with {args.restarts} restart(s), engine {args.engine}..."))
    result = _run(args, job, prior)
    if isinstance(result, int):
        return result
    fitted = result.model or job.model
    report.print_table(report.summary_rows(fitted, job.demos, result, job.true,
                                           true_log_likelihood=job.true_ll)
                       + report.model_rows(fitted), title=title(job.model, job.demos))
    if result.stochastic:
        report.print_table(report.marginal_rows(result.policy, fitted),
                           title="fitted action probabilities, least certain states first")
    if args.output:  # written by the last checkpoint
        con.say(wrote(args.output))
    if args.plot:
        _plot(args, job, result.policy, result.stochastic)
        con.say(wrote(args.plot))
    return 0


def _plot(args, job: Job, policy, stochastic: bool) -> None:
    from .plots import plot_marginals, plot_policies

    if stochastic:
        plot_marginals(job.model.env, policy, args.plot, title="fitted P(action | state)")
    else:
        plot_policies(job.model.env, job.true, policy, job.visited, args.plot, goal=job.goal)


def _vb(args, job: Job, con: Console) -> int:
    """Variational Bayes: fit, print, save, plot; the exit status."""
    import inference

    prior = priors.prior_factory(args, job.model.env)(None)
    con.say(f"{job.path}: {len(job.demos)} trajectories; model {job.model!r}; prior "
            f"{priors.describe_prior(args, 0.0)}; variational Bayes...")
    result = inference.vb(job.model, job.demos, prior, max_iter=args.max_iter)
    rows = [("ELBO (<= log evidence)", f"{result.elbo:.3f}"),
            ("VB iterations", f"{result.n_iter}" + ("" if result.converged
                                                   else " (not converged)"))]
    if job.true is not None:
        rows += [(f"{name} (posterior mean)", value)
                 for name, value in report.accuracy_rows(result.policy, job.true, job.visited)]
    rows.append(("wall time", f"{result.seconds:.2f} s"))
    report.print_table(rows, title=title(job.model, job.demos, "VB posterior"))
    report.print_table(report.marginal_rows(result.policy, job.model),
                       title="posterior mean of pi(s, .), least certain states first")
    if args.output:
        extra = {"source": str(job.path)}
        if job.true is not None:
            extra.update(true_policy=job.true.tolist(),
                         accuracy=accuracies(result.policy, job.true, job.visited))
        inference.save(args.output, result, job.model, prior=prior, extra=extra)
        con.say(wrote(args.output))
    if args.plot:
        _plot(args, job, result.policy, True)
        con.say(wrote(args.plot))
    return 0


def cmd_fit(args) -> int:
    """Estimate the policy of a demonstrations file by ``--method`` (module docstring)."""
    con = Console(args.quiet)
    outputs = {"--output": (args.output, (".json",)), "--plot": (args.plot, PLOT_SUFFIXES)}
    job = prepare(args, outputs, _plot_check(args))
    priors.check_prior_for_data(args, job.model.env, len(job.demos))
    if args.method == "vb":
        return _vb(args, job, con)
    if args.method == "gibbs":
        from .sample import run_sampler

        return run_sampler(args, job, priors.prior_factory(args, job.model.env)(args.beta), con)
    return _em(args, job, con)


def add_fit_parser(sub, common) -> argparse.ArgumentParser:
    """The ``fit`` subcommand's parser."""
    from models.variants import SPECS

    fit = sub.add_parser("fit", parents=[common], help="estimate a policy from a file (EM, VB, "
                         "Gibbs)", description="Estimate the policy behind demonstrations whose "
                         f"file carries a model description (as written by `{PROG} simulate` "
                         f"or `{PROG} demo`), by EM (default), variational Bayes or Gibbs "
                         "sampling.")
    fit.add_argument("demos", help="demonstrations file (.npz or .csv)")
    fit.add_argument("--method", choices=tuple(METHODS), default="em",
                     help="; ".join(f"{k}: {v}" for k, v in METHODS.items()) + " (default em)")
    fit.add_argument("--model", metavar="SPEC",
                     help="fit this variant on the file's environment and sensor (default: the "
                          "model the file describes): " + "; ".join(SPECS))
    fit.add_argument("--restarts", type=bounded_int(1, MAX_RESTARTS),
                     help=f"EM restarts (default 5, at most {MAX_RESTARTS}; em)")
    fit.add_argument("--seed", type=seed,
                     help="seed of the random restarts or of the chains (default 0; em, gibbs)")
    fit.add_argument("--max-iter", type=bounded_int(1, 10**6),
                     help="iterations per restart (default 100 for em, 500 for vb)")
    fit.add_argument("--learn-initial", action="store_true",
                     help="also estimate the initial-state distribution (em)")
    fit.add_argument("--engine", choices=("chain", "enum"),
                     help="E-step engine: chain (fast) or enum (Pyro TraceEnum) (default chain; "
                          "em)")
    fit.add_argument("--output", help="write the result as JSON here (.json)")
    fit.add_argument("--plot", help="draw the recovered (and true) policy, or the action "
                                    "probabilities, here (.png/.svg/.pdf)")
    add_import_argument(fit)
    add_sampling_arguments(fit)
    priors.add_prior_arguments(fit)
    fit.set_defaults(func=cmd_fit, check=check_fit, parser=fit)
    return fit
