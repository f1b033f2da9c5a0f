"""``pgm sample``: posterior samples of the policy by MCMC (:func:`inference.sample_posterior`),
also ``pgm fit --method gibbs``.

Deterministic-policy priors (uniform, categorical, potts, goal, regions, crp) are sampled by
collapsed Gibbs (``--sampler augmented``: data augmentation), ``--prior dirichlet[:ALPHA]``
(stochastic (S, A) policies) by blocked Gibbs (``--sampler collapsed``: the collapsed
Dirichlet sampler). The command prints the diagnostics (max R-hat and min ESS over the action
indicators, R-hat and ESS of the log-likelihood trace), the action marginals ``P(pi_s = a |
y)`` (or ``E[pi(s, a) | y]``) of the least certain states, the posterior mode (the sampled table
of highest posterior density) and, with ``--output``, saves every draw through
:func:`inference.save` (read back by :func:`inference.load` and ``pgm report``).
"""

from __future__ import annotations

import argparse
import math

import torch

from pgm.errors import ModelError

from . import priors, report
from .args import UsageError, bounded_int, seed
from .common import PROG, Console, accuracies, add_import_argument, title, wrote
from .job import PLOT_SUFFIXES, Job, prepare

__all__ = ["MAX_CHAINS", "MAX_ENTRIES", "MAX_SAMPLES", "SAMPLERS", "SAMPLING_DEFAULTS",
           "add_sample_parser", "add_sampling_arguments", "check_sample", "cmd_sample",
           "posterior_mode", "run_sampler"]

#: Most kept draws per chain.
MAX_SAMPLES = 10**6
#: Most chains.
MAX_CHAINS = 64
#: Most table entries kept in all (chains x draws x entries of a table): the result file
#: holds each (about 2 bytes an action, 20 a probability; inference.load reads <= 256 MB).
MAX_ENTRIES = 10**7
#: The ``--sampler`` choices (``auto``: collapsed for deterministic priors, blocked for
#: Dirichlet; the method names of :data:`inference.samplers.METHODS`).
SAMPLERS = ("auto", "collapsed", "augmented", "blocked")
#: Defaults of the sampling options (None when not given, so that a given one is seen).
SAMPLING_DEFAULTS = {"samples": 1000, "chains": 4, "thin": 1, "sampler": "auto"}
#: Options of the sampler (``--method gibbs`` only in ``pgm fit``).
SAMPLING_OPTIONS = ("--samples", "--chains", "--warmup", "--thin", "--sampler")


def add_sampling_arguments(parser: argparse.ArgumentParser) -> None:
    """``--samples``, ``--chains``, ``--warmup``, ``--thin`` and ``--sampler``."""
    g = parser.add_argument_group("posterior sampling (MCMC)")
    g.add_argument("--samples", type=bounded_int(1, MAX_SAMPLES),
                   help=f"kept draws per chain (default 1000, at most {MAX_SAMPLES})")
    g.add_argument("--chains", type=bounded_int(1, MAX_CHAINS),
                   help=f"independent chains, for R-hat (default 4, at most {MAX_CHAINS})")
    g.add_argument("--warmup", type=bounded_int(0, MAX_SAMPLES),
                   help="sweeps discarded per chain (default max(50, samples / 4))")
    g.add_argument("--thin", type=bounded_int(1, 1000), help="sweeps per kept draw (default 1)")
    g.add_argument("--sampler", choices=SAMPLERS,
                   help="auto (default): collapsed Gibbs for deterministic priors, blocked "
                        "Gibbs for dirichlet; augmented (deterministic) and collapsed "
                        "(dirichlet) are the alternatives")


def check_sampling_options(args) -> None:
    """Fill the sampling defaults; UsageError for a sampler that the prior's family lacks."""
    for key, value in SAMPLING_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    stochastic = args.prior in priors.STOCHASTIC
    if args.sampler == "augmented" and stochastic:
        raise UsageError("--sampler augmented samples deterministic policies; with --prior "
                         "dirichlet use blocked or collapsed")
    if args.sampler == "blocked" and not stochastic:
        raise UsageError(f"--sampler blocked samples stochastic policies (--prior dirichlet); "
                         f"with --prior {args.prior} use collapsed or augmented")


def check_sample(args) -> None:
    """Options that do not apply or contradict each other: UsageError before any work."""
    priors.check_prior_options(args)
    if args.cv is not None:
        raise UsageError("--cv does not apply to pgm sample (it chooses beta for EM); give "
                         "--beta")
    check_sampling_options(args)


def check_size(args, model) -> None:
    """ModelError, before sampling, when the draws would be too many to keep."""
    entries = math.prod(model.policy_shape) * (model.n_actions if args.prior in
                                               priors.STOCHASTIC else 1)
    total = args.samples * args.chains * entries
    if total > MAX_ENTRIES:
        raise ModelError(f"--samples {args.samples} x --chains {args.chains} x {entries} table "
                         f"entries = {total:.3g} values to keep, more than {MAX_ENTRIES:.0e}; "
                         f"draw fewer samples (or --thin them)")


def posterior_mode(samples) -> tuple[torch.Tensor, float]:
    """(table, log posterior): the draw of highest ``log p(y | pi) + log p(pi)``."""
    lp = (samples.log_likelihood + samples.log_prior).reshape(-1)
    best = int(torch.argmax(lp))
    return samples.draws[best], float(lp[best])


def _rows(job: Job, samples) -> list[tuple[str, str]]:
    """The summary table's rows: diagnostics, the mode, accuracies against the truth."""
    d = samples.summary()
    mode, lp = posterior_mode(samples)
    rows = [("sampler", f"{d['method']} Gibbs, {d['chains']} chains x {d['draws']} draws "
                        f"(warmup {samples.warmup}, thin {samples.thin}, seed {samples.seed})"),
            ("max R-hat (action indicators)", f"{d['max_rhat']:.3f}"),
            ("min ESS (action indicators)", f"{d['min_ess']:.0f}"),
            ("R-hat / ESS, log-likelihood", f"{d['rhat_log_likelihood']:.3f} / "
                                            f"{d['ess_log_likelihood']:.0f}"),
            ("log posterior, mode", f"{lp:.3f}")]
    if job.true is not None:
        marginal = report.accuracy_rows(samples.action_marginals, job.true, job.visited)
        rows += [(f"{name} (posterior mean)", value) for name, value in marginal]
        rows += [(f"{name} (mode)", value)
                 for name, value in report.accuracy_rows(mode, job.true, job.visited)]
    rows.append(("wall time", f"{d['seconds']:.2f} s"))
    return rows


def _warn_mixing(samples) -> None:
    d = samples.summary()
    if d["max_rhat"] > 1.01:
        from .common import warn

        warn(f"max R-hat {d['max_rhat']:.3f} > 1.01: the chains have not mixed; draw more "
             f"--samples (or a longer --warmup) before trusting the marginals")


def run_sampler(args, job: Job, prior, con: Console) -> int:
    """Sample, print the summary and the marginals, save and plot; the exit status."""
    import inference

    check_size(args, job.model)
    con.say(f"{job.path}: {len(job.demos)} trajectories; model {job.model!r}; prior "
            f"{priors.describe_prior(args, args.beta)}; sampling "
            f"{args.chains} chain(s) x {args.samples} draws...")
    samples = inference.sample_posterior(
        job.model, job.demos, prior, n_samples=args.samples, n_chains=args.chains,
        seed=args.seed, method=args.sampler, warmup=args.warmup, thin=args.thin,
        progress=not args.quiet)
    report.print_table(_rows(job, samples), title=title(job.model, job.demos, "Posterior"))
    report.print_table(report.marginal_rows(samples.action_marginals, job.model),
                       title="action marginals, least certain states first")
    _warn_mixing(samples)
    mode, _ = posterior_mode(samples)
    if args.output:
        extra = {"source": str(job.path), "posterior_mode": mode.tolist()}
        if job.true is not None:
            extra.update(true_policy=job.true.tolist(),
                         accuracy=accuracies(samples.action_marginals, job.true, job.visited))
        if str(args.output).lower().endswith(".npz"):
            save_npz(args.output, samples, job.model, prior, extra)
        else:
            inference.save(args.output, samples, job.model, prior=prior, extra=extra)
        con.say(wrote(args.output))
    if args.plot:
        from .plots import plot_marginals

        plot_marginals(job.model.env, samples.action_marginals, args.plot,
                       title="posterior P(action | data)")
        con.say(wrote(args.plot))
    return 0


def save_npz(path, samples, model, prior, extra: dict) -> None:
    """The draws as NumPy arrays for other tools: ``policies`` (C, N, *shape), ``log_likelihood``
    and ``log_prior`` (C, N), ``action_marginals`` (*shape, A), ``posterior_mode`` (*shape) and
    ``meta`` (a JSON string: sampler, seed, warm-up, thinning, model and prior descriptions,
    ``extra``); written atomically. ``inference.save``'s JSON is the file ``pgm report`` and
    ``inference.load`` read back."""
    import json

    import numpy as np

    from pgm.files import atomic_write

    meta = {"kind": "samples", "method": samples.method, "seed": samples.seed,
            "warmup": samples.warmup, "thin": samples.thin, "model": model.describe(),
            "prior": prior.describe(), "extra": extra}
    arrays = {"policies": samples.policies.numpy(),
              "log_likelihood": samples.log_likelihood.numpy(),
              "log_prior": samples.log_prior.numpy(),
              "action_marginals": samples.action_marginals.numpy(),
              "posterior_mode": np.asarray(extra["posterior_mode"]),
              "meta": np.asarray(json.dumps(meta))}
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def plot_check(args):
    """The check that ``--plot`` can be drawn for a model (None without ``--plot``)."""
    if not args.plot:
        return None
    from .plots import check_marginals_plottable

    def check(model) -> None:
        if getattr(model, "n_policies", 1) != 1:
            raise ModelError(f"--plot draws one policy table; the model has "
                             f"{model.n_policies} policies")
        check_marginals_plottable(model.env)

    return check


def cmd_sample(args) -> int:
    """Sample the posterior over the policy of a demonstrations file."""
    con = Console(args.quiet)
    outputs = {"--output": (args.output, (".json", ".npz")),
               "--plot": (args.plot, PLOT_SUFFIXES)}
    job = prepare(args, outputs, plot_check(args))
    prior = priors.prior_factory(args, job.model.env)(args.beta)
    return run_sampler(args, job, prior, con)


def add_sample_parser(sub, common) -> argparse.ArgumentParser:
    """The ``sample`` subcommand's parser."""
    from models.variants import SPECS

    sample = sub.add_parser(
        "sample", parents=[common], help="sample the posterior over the policy (MCMC)",
        description="Draw posterior samples of the policy behind demonstrations whose file "
        f"carries a model description (as written by `{PROG} simulate`), report R-hat, ESS, "
        "the action marginals and the posterior mode, and save the draws.")
    sample.add_argument("demos", help="demonstrations file (.npz or .csv)")
    sample.add_argument("--model", metavar="SPEC",
                        help="sample this variant on the file's environment and sensor: "
                             + "; ".join(SPECS))
    sample.add_argument("--seed", type=seed, default=0, help="seed of the chains (default 0)")
    sample.add_argument("--output", help="write every draw here: .json (inference.save; read "
                                         "back by pgm report) or .npz (NumPy arrays)")
    sample.add_argument("--plot", help="draw the action marginals here (.png/.svg/.pdf)")
    add_import_argument(sample)
    add_sampling_arguments(sample)
    priors.add_prior_arguments(sample)
    sample.set_defaults(func=cmd_sample, check=check_sample, parser=sample)
    return sample
