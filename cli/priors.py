"""``--prior`` options of ``pgm fit`` and ``pgm demo``: which prior, its hyperparameters, and
whether to choose ``beta`` by cross-validation over trajectories."""

from __future__ import annotations

import argparse

from models.environments import Environment, GridWorld
from models.priors import Categorical, GoalDirected, Potts, Uniform
from pgm.errors import ModelError

__all__ = ["PRIORS", "add_prior_arguments", "prior_factory", "describe_prior"]

PRIORS = ("uniform", "categorical", "potts", "goal", "regions", "crp")


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") \
            from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    return values


def add_prior_arguments(parser: argparse.ArgumentParser, default: str = "uniform") -> None:
    """Add ``--prior`` and its hyperparameters to a subcommand's parser."""
    g = parser.add_argument_group("prior over the policy (MAP-EM; uniform = maximum likelihood)")
    g.add_argument("--prior", choices=PRIORS, default=default,
                   help="uniform (ML), categorical (--action-probs), potts (smoothness, --beta), "
                        "goal (Boltzmann-rational toward --goal, or marginalised over "
                        "--goals), regions (--regions K shared controllers), crp (regions with "
                        "an unknown number, --alpha)")
    g.add_argument("--beta", type=float, default=1.0,
                   help="coupling (potts, regions, crp) or rationality (goal); default 1")
    g.add_argument("--cv", type=_floats, metavar="B1,B2,...",
                   help="choose beta among these values by held-out log-likelihood "
                        "(cross-validation over trajectories)")
    g.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    g.add_argument("--solver", choices=("expansion", "bp", "icm"), default="expansion",
                   help="Potts/regions M-step solver (default expansion)")
    g.add_argument("--action-probs", type=_floats, metavar="P1,P2,...",
                   help="categorical prior: one probability per action")
    g.add_argument("--goal", metavar="R,C", help="goal cell (row,col) or state index")
    g.add_argument("--goals", metavar="R,C;R,C",
                   help="candidate goals (cells or states) to marginalise over")
    g.add_argument("--regions", type=int, default=4, help="regions prior: K (default 4)")
    g.add_argument("--epsilon", type=float, default=0.05,
                   help="regions priors: probability of an exception to the region's action")
    g.add_argument("--alpha", type=float, default=1.0, help="crp prior: concentration")


def _state(env: Environment, text: str) -> int:
    try:
        parts = [int(p) for p in text.split(",")]
    except ValueError:
        parts = []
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
    extra = {"potts": f"beta={beta:g}, {args.solver}",
             "goal": f"beta={beta:g}, goal {args.goals or args.goal}",
             "regions": f"K={args.regions}, beta={beta:g}, eps={args.epsilon:g}",
             "crp": f"alpha={args.alpha:g}, beta={beta:g}, eps={args.epsilon:g}"}[args.prior]
    return f"{args.prior} ({extra})"

