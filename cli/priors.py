"""``--prior`` options of ``pgm fit`` and ``pgm sample``: which prior, its hyperparameters, and
whether to choose ``beta`` by cross-validation over trajectories.

``--prior NAME`` names a prior over deterministic policies (uniform, categorical, potts, goal,
regions, crp) or ``dirichlet[:ALPHA]``, independent Dirichlet(ALPHA) rows over a stochastic
(S, A) policy (ALPHA > 0, default 1: stochastic maximum likelihood).
"""

from __future__ import annotations

import argparse
import re

from models.environments import Environment, GridWorld
from models.priors import Categorical, Dirichlet, GoalDirected, Potts, Uniform
from pgm.errors import ModelError

from .args import UsageError, bounded_int, finite_float, probability

__all__ = ["ALPHA_RANGE", "FORMS", "PRIORS", "STOCHASTIC", "add_prior_arguments",
           "check_prior_for_data", "check_prior_options", "describe_prior", "prior_choice",
           "prior_factory"]

PRIORS = ("uniform", "categorical", "potts", "goal", "regions", "crp", "dirichlet")
#: The priors over stochastic (S, A) policies.
STOCHASTIC = ("dirichlet",)
#: The form of each --prior value, for help and errors.
FORMS = (*PRIORS[:-1], "dirichlet[:ALPHA]")
#: Range of a Dirichlet concentration given on the command line.
ALPHA_RANGE = (1e-6, 1e6)


#: The priors each prior option applies to.
_BETA = ("potts", "goal", "regions", "crp")
APPLIES = {"--beta": _BETA, "--cv": _BETA,
           "--solver": ("potts", "regions"), "--action-probs": ("categorical",),
           "--goal": ("goal",), "--goals": ("goal",), "--regions": ("regions",),
           "--epsilon": ("regions", "crp"), "--alpha": ("crp",)}
#: Defaults of the options that are None when not given (so that a given one is seen).
DEFAULTS = {"beta": 1.0, "folds": 5, "solver": "expansion", "regions": 4, "epsilon": 0.05,
            "alpha": 1.0}
#: Most values that --cv may try.
MAX_CV_VALUES = 100


def _floats(text: str) -> list[float]:
    values = [finite_float(-1e6, 1e6)(v) for v in text.split(",") if v.strip()]
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    if len(values) > MAX_CV_VALUES:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_CV_VALUES} numbers")
    return values


def prior_choice(text: str) -> tuple[str, float | None]:
    """An argparse type for ``--prior``: (name, its ``:VALUE`` or None)."""
    name, sep, value = text.strip().partition(":")
    if name not in PRIORS:
        raise argparse.ArgumentTypeError(f"unknown prior {text!r:.40}; accepted: "
                                         f"{', '.join(FORMS)}")
    if not sep:
        return name, None
    if name not in STOCHASTIC:
        raise argparse.ArgumentTypeError(f"--prior {name} takes no ':VALUE' (only "
                                         f"dirichlet:ALPHA does; give {name}'s options, e.g. "
                                         f"--beta)")
    low, high = ALPHA_RANGE
    try:
        alpha = finite_float(low, high)(value)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"dirichlet:ALPHA needs a concentration ALPHA in "
                                         f"[{low:g}, {high:g}], e.g. dirichlet:1.0; got "
                                         f"{value!r:.40}") from None
    return name, alpha


prior_choice.__name__ = "prior"  # argparse names the type by it in its own messages


def add_prior_arguments(parser: argparse.ArgumentParser, default: str = "uniform") -> None:
    """Add ``--prior`` and its hyperparameters to a subcommand's parser."""
    g = parser.add_argument_group("prior over the policy (MAP-EM; uniform = maximum likelihood)")
    g.add_argument("--prior", type=prior_choice, default=(default, None), metavar="PRIOR",
                   help="uniform (ML), categorical (--action-probs), potts (smoothness, --beta), "
                        "goal (Boltzmann-rational toward --goal, or marginalised over "
                        "--goals), regions (--regions K shared controllers), crp (regions with "
                        "an unknown number, --alpha); dirichlet[:ALPHA] (a stochastic (S, A) "
                        f"policy with Dirichlet(ALPHA) rows, ALPHA in [{ALPHA_RANGE[0]:g}, "
                        f"{ALPHA_RANGE[1]:g}], default 1) (default {default})")
    g.add_argument("--beta", type=finite_float(-1e6, 1e6),
                   help="coupling (potts, regions, crp) or rationality (goal); default 1")
    g.add_argument("--cv", type=_floats, metavar="B1,B2,...",
                   help="choose beta among these values by held-out log-likelihood "
                        "(cross-validation over trajectories; potts, goal, regions, crp)")
    g.add_argument("--folds", type=bounded_int(2, 1000),
                   help="cross-validation folds (with --cv; default 5, at most the number of "
                        "trajectories)")
    g.add_argument("--solver", choices=("expansion", "bp", "icm"),
                   help="Potts/regions M-step solver (default expansion)")
    g.add_argument("--action-probs", type=_floats, metavar="P1,P2,...",
                   help="categorical prior: one probability per action")
    g.add_argument("--goal", metavar="R,C", help="goal cell (row,col) or state index")
    g.add_argument("--goals", metavar="R,C;R,C",
                   help="candidate goals (cells or states) to marginalise over")
    g.add_argument("--regions", type=bounded_int(1, 10**6),
                   help="regions prior: K, at most the number of states (default 4)")
    g.add_argument("--epsilon", type=probability,
                   help="regions priors: probability of an exception to the region's action "
                        "(default 0.05)")
    g.add_argument("--alpha", type=finite_float(1e-6, 1e6),
                   help="crp prior: concentration in [1e-6, 1e6] (default 1)")


def check_prior_options(args) -> None:
    """UsageError for a prior option that does not apply to ``--prior`` or contradicts
    another; then fills the defaults of the options not given. Splits ``--prior`` into
    ``args.prior`` (the name) and ``args.dirichlet_alpha`` (dirichlet's ALPHA, default 1)."""
    if isinstance(args.prior, tuple):
        args.prior, value = args.prior
        args.dirichlet_alpha = (1.0 if value is None else value) \
            if args.prior in STOCHASTIC else None
    for option, kinds in APPLIES.items():
        if getattr(args, option[2:].replace("-", "_")) is not None and args.prior not in kinds:
            raise UsageError(f"{option} does not apply to --prior {args.prior} (only to "
                             f"{', '.join(kinds)})")
    if args.goal is not None and args.goals is not None:
        raise UsageError("give --goal or --goals, not both")
    if args.cv is not None and args.beta is not None:
        raise UsageError("--beta and --cv: --cv chooses beta among its values; give one")
    if args.folds is not None and args.cv is None:
        raise UsageError("--folds applies only with --cv")
    for key, value in DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)


def check_prior_for_data(args, env: Environment, n_trajectories: int) -> None:
    """ModelError, before the fit, for options that the model or the data rule out."""
    if args.prior == "regions" and args.regions > env.n_states:
        raise ModelError(f"--regions {args.regions} is more than the {env.n_states} states")
    if args.cv is not None and args.folds > n_trajectories:
        raise ModelError(f"--folds {args.folds} is more than the {n_trajectories} "
                         f"trajectories; cross-validation needs a trajectory in each fold")


def _state(env: Environment, text: str) -> int:
    parts = [p.strip() for p in text.split(",")]
    parts = [int(p) for p in parts] if all(re.fullmatch(r"[+-]?[0-9]{1,18}", p, re.ASCII)
                                           for p in parts) else []
    if len(parts) == 2:
        if not isinstance(env, GridWorld):
            raise ModelError(f"goal {text!r} is a (row, col) cell, but the environment is not a "
                             f"grid world; give a state index")
        return env.state_of(*parts)
    if len(parts) == 1 and 0 <= parts[0] < env.n_states:
        return parts[0]
    raise ModelError(f"cannot read the goal {text!r}: give 'row,col' or a state index in "
                     f"0..{env.n_states - 1}")


def prior_factory(args, env: Environment):
    """A function ``beta -> Prior`` for the chosen ``--prior`` (beta ignored where unused)."""
    kind = args.prior
    if kind == "uniform":
        return lambda beta: Uniform()
    if kind == "dirichlet":
        return lambda beta: Dirichlet(args.dirichlet_alpha)
    if kind == "categorical":
        if not args.action_probs:
            raise ModelError("--prior categorical needs --action-probs P1,P2,... (one per action)")
        return lambda beta: Categorical(args.action_probs)
    if kind == "potts":
        if env.neighbors is None:
            raise ModelError("--prior potts needs a spatial environment (one with neighbours)")
        return lambda beta: Potts(env.neighbors, beta, solver=args.solver)
    if kind == "goal":
        if args.goals:
            goals = [_state(env, g) for g in args.goals.split(";") if g.strip()]
        elif args.goal:
            goals = [_state(env, args.goal)]
        else:
            raise ModelError("--prior goal needs --goal R,C or --goals 'R,C;R,C;...'")
        return lambda beta: GoalDirected(env, goals, beta=beta)
    from models.priors import Regions, RegionsCRP

    if env.neighbors is None:
        raise ModelError(f"--prior {kind} needs a spatial environment (one with neighbours)")
    if kind == "regions":
        return lambda beta: Regions(env.neighbors, args.regions, beta=beta,
                                    epsilon=args.epsilon, solver=args.solver)
    return lambda beta: RegionsCRP(env.neighbors, alpha=args.alpha, beta=beta,
                                   epsilon=args.epsilon)


def describe_prior(args, beta: float) -> str:
    """A short human-readable name of the chosen prior."""
    if args.prior == "uniform":
        return "uniform (maximum likelihood)"
    if args.prior == "categorical":
        return f"categorical {args.action_probs}"
    if args.prior == "dirichlet":
        return f"dirichlet (alpha={args.dirichlet_alpha:g}; a stochastic (S, A) policy)"
    extra = {"potts": f"beta={beta:g}, {args.solver}",
             "goal": f"beta={beta:g}, goal {args.goals or args.goal}",
             "regions": f"K={args.regions}, beta={beta:g}, eps={args.epsilon:g}",
             "crp": f"alpha={args.alpha:g}, beta={beta:g}, eps={args.epsilon:g}"}[args.prior]
    return f"{args.prior} ({extra})"

