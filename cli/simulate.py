"""``pgm simulate``: simulate an agent and save its demonstrations with the model description
and the true policy, so that ``pgm fit`` runs on the file alone."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import torch

from pgm.errors import ModelError
from pgm.files import read_bytes

from . import experts
from .args import MAX_LENGTH, MAX_STEPS, MAX_TRAJECTORIES, UsageError, cell
from .common import Console, check_outputs, label, wrote

__all__ = ["ENVS", "GYM_ENVS", "OBSERVATIONS", "check_simulate", "cmd_simulate",
           "environment", "observation", "policies_from", "policy_from"]

GYM_ENVS = {"frozenlake": "FrozenLake", "cliffwalking": "CliffWalking", "taxi": "Taxi"}
ENVS = ("gridworld", *GYM_ENVS)
OBSERVATIONS = ("neighbor", "exact", "gaussian")
#: Most bytes of a ``--policy`` JSON file.
MAX_POLICY_BYTES = 2**26


def check_steps(trajectories: int, length: int) -> None:
    """UsageError when a simulation would exceed the caps (checked before any allocation)."""
    if trajectories * length > MAX_STEPS:
        raise UsageError(f"--trajectories {trajectories} x --length {length} = "
                         f"{trajectories * length} steps, more than the {MAX_STEPS} one "
                         f"simulation may have")


def check_simulate(args) -> None:
    """Options that do not apply: refused before any work."""
    check_steps(args.trajectories, args.length)
    args.policy = args.policy or ["random"]
    if len(args.policy) > 1 and args.model is None:
        raise UsageError(f"--policy given {len(args.policy)} times; one per policy applies "
                         f"only to a model of several policies (--model mixture:K or "
                         f"switching:M)")
    if args.obs != "neighbor" and args.p_correct is not None:
        raise UsageError(f"--p-correct applies only to --obs neighbor, not --obs {args.obs}")
    if args.obs != "gaussian" and args.sigma is not None:
        raise UsageError(f"--sigma applies only to --obs gaussian, not --obs {args.obs}")
    if args.env == "gridworld":
        if args.height is None or args.width is None:
            raise UsageError("--env gridworld needs --height and --width")
        if args.gym_kwarg:
            raise UsageError("--gym-kwarg applies only to gymnasium environments")
        return
    given = [flag for flag, value in (("--height", args.height), ("--width", args.width),
                                      ("--walls", args.walls), ("--slip", args.slip))
             if value is not None] + (["--stay"] if args.stay else [])
    if given:
        raise UsageError(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} only to "
                         f"--env gridworld (configure {args.env} with --gym-kwarg KEY=VALUE)")


def _gym_id(name: str) -> str:
    """The newest registered gymnasium id for FrozenLake / CliffWalking / Taxi."""
    try:
        import gymnasium
    except ImportError:
        raise ModelError(f"--env {name} needs gymnasium, an optional dependency: pip install "
                         f"gymnasium (or pip install 'policy-recognition[gym]')") from None
    base = GYM_ENVS[name]
    versions = [int(m.group(1)) for key in gymnasium.envs.registry
                if (m := re.fullmatch(re.escape(base) + r"-v(\d+)", key))]
    if not versions:
        raise ModelError(f"this gymnasium ({gymnasium.__version__}) registers no {base} "
                         f"environment")
    return f"{base}-v{max(versions)}"


def environment(args):
    """The environment the options describe."""
    from models import GridWorld, from_gymnasium

    if args.env == "gridworld":
        return GridWorld(args.height, args.width, walls=args.walls or (),
                         slip=args.slip or 0.0, stay=args.stay)
    return from_gymnasium(_gym_id(args.env), **dict(args.gym_kwarg or ()))


def observation(args, env):
    """The observation model the options describe."""
    from models import ExactObservation, GaussianObservation, NeighborNoise

    if args.obs == "neighbor":
        if env.neighbors is None:
            raise ModelError(f"--obs neighbor needs a spatial environment (cells with "
                             f"neighbours); {label(env)} has none, use --obs exact")
        return NeighborNoise(env, 0.8 if args.p_correct is None else args.p_correct)
    if args.obs == "gaussian":
        if env.coords is None:
            raise ModelError(f"--obs gaussian needs an environment with coordinates; "
                             f"{label(env)} has none, use --obs exact")
        return GaussianObservation(env, 0.5 if args.sigma is None else args.sigma)
    return ExactObservation(env)


def _policy_file(path: Path, env) -> torch.Tensor:
    """The (S,) policy in a JSON list of actions or a fit.json's 'policy'."""
    try:
        data = json.loads(read_bytes(path, MAX_POLICY_BYTES, "policy .json file").decode())
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path} is not a JSON text file ({exc})") from exc
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, a 5000-digit number, ...
        raise ModelError(f"{path} is not valid JSON ({exc})") from exc
    if isinstance(data, dict):  # e.g. the fit.json of `pgm fit`
        if "policy" not in data:
            raise ModelError(f"{path} holds a JSON object without a 'policy' list")
        data = data["policy"]
    if not isinstance(data, list) or len(data) != env.n_states or \
            any(isinstance(a, bool) or not isinstance(a, int) for a in data):
        raise ModelError(f"{path}: the policy must be a JSON list of {env.n_states} integer "
                         f"actions (one per state), e.g. the 'policy' of a fit.json")
    for s, a in enumerate(data):
        if not 0 <= a < env.n_actions:
            raise ModelError(f"{path}: policy[{s}] = {a} is not an action "
                             f"(0..{env.n_actions - 1})")
    return torch.tensor(data, dtype=torch.long)


def policy_from(spec: str, env, seed: int) -> tuple[torch.Tensor, dict]:
    """The policy named by ``--policy`` and extra metadata (the goal) to store with it."""
    if spec == "random":
        return experts.random_policy(env, seed), {}
    if spec.startswith("goal:"):
        try:
            goal = cell(spec[len("goal:"):])
        except argparse.ArgumentTypeError as exc:
            raise ModelError(f"--policy {spec!r}: {exc}") from None
        return experts.goal_policy(env, goal), {"goal": list(goal)}
    path = Path(spec)
    if path.suffix != ".json":
        raise ModelError(f"--policy must be goal:ROW,COL, random or a .json file, got {spec!r}")
    return _policy_file(path, env), {}


def _policy_path(spec: str) -> Path | None:
    return Path(spec) if spec.endswith(".json") else None


def _model(args, env):
    """The model to simulate: PolicyRecognition, or the ``--model SPEC`` variant."""
    from models import PolicyRecognition
    from models.variants import from_spec

    obs = observation(args, env)
    if args.model is None:
        return PolicyRecognition(env, obs)
    try:
        return from_spec(args.model, env, obs)
    except ModelError as exc:
        raise ModelError(f"--model: {exc}") from exc


def policies_from(specs: list[str], model, seed: int) -> tuple[torch.Tensor, dict]:
    """The true policy table of ``model`` ((S,), or (K, S) for K policies: one ``--policy``
    each, or a single ``random`` for K random ones with seeds ``seed + k``) and its metadata."""
    K = getattr(model, "n_policies", 1)
    if K == 1:
        return policy_from(specs[0], model.env, seed)
    if specs == ["random"]:
        specs = ["random"] * K
    if len(specs) != K:
        raise ModelError(f"--model {model.describe()['kind']} has {K} policies: give --policy "
                         f"{K} times (one per policy) or --policy random, got {len(specs)}")
    drawn = [policy_from(spec, model.env, seed + k) for k, spec in enumerate(specs)]
    goals = [d[1].get("goal") for d in drawn]
    return torch.stack([d[0] for d in drawn]), ({"goals": goals} if any(goals) else {})


def cmd_simulate(args) -> int:
    """Simulate demonstrations and save them with the model description and true policy."""
    con = Console(args.quiet)
    check_outputs({"--output": (args.output, (".npz", ".csv"))},
                  inputs=tuple(_policy_path(p) for p in args.policy))
    env = environment(args)
    model = _model(args, env)
    policy, extra = policies_from(args.policy, model, args.seed)
    demos = model.simulate(policy, args.trajectories, args.length, seed=args.seed)
    demos.meta.update(true_policy=policy.tolist(), policy=";".join(args.policy), **extra)
    demos.save(args.output)
    con.say(f"{wrote(args.output)}: {len(demos)} trajectories x {args.length} steps on "
            f"{label(env)} ({env.n_states} states, {env.n_actions} actions), "
            f"{args.obs} observations, seed {args.seed}")
    return 0


def add_simulate_parser(sub, common) -> argparse.ArgumentParser:
    """The ``simulate`` subcommand's parser."""
    from models.variants import SPECS

    from .args import bounded_int, gym_kwarg, positive_float, probability, seed, walls

    sim = sub.add_parser("simulate", parents=[common], help="simulate demonstrations to a file",
                         description="Simulate an agent and write its demonstrations (.npz or "
                         ".csv) with the model description and the true policy, so that "
                         "`pgm fit` runs on the file alone.")
    sim.add_argument("--env", choices=ENVS, default="gridworld",
                     help="environment (default gridworld; the others need gymnasium)")
    sim.add_argument("--height", type=bounded_int(1, 10**6), help="grid rows (gridworld)")
    sim.add_argument("--width", type=bounded_int(1, 10**6), help="grid columns (gridworld)")
    sim.add_argument("--walls", type=walls, metavar="R,C;R,C",
                     help="wall cells, e.g. '1,1;1,2' (gridworld)")
    sim.add_argument("--slip", type=probability, help="slip probability (gridworld, default 0)")
    sim.add_argument("--stay", action="store_true", help="add a 'stay' action (gridworld)")
    sim.add_argument("--gym-kwarg", type=gym_kwarg, action="append", metavar="KEY=VALUE",
                     help="keyword for gymnasium.make, e.g. is_slippery=false (repeatable)")
    sim.add_argument("--obs", choices=OBSERVATIONS, default="neighbor",
                     help="observation model (default neighbor)")
    sim.add_argument("--p-correct", type=probability,
                     help="neighbor: probability of observing the true cell (default 0.8)")
    sim.add_argument("--sigma", type=positive_float,
                     help="gaussian: noise standard deviation in cells (default 0.5)")
    sim.add_argument("--policy", action="append", metavar="goal:R,C|random|FILE.json",
                     help="the agent's policy: shortest path to a goal cell (gridworld), "
                     "a random one, or a JSON list of actions / fit.json (default random); "
                     "with --model mixture:K or switching:M, once per policy")
    sim.add_argument("--model", metavar="SPEC",
                     help="simulate this variant (default the Figure 3.1 model): "
                     + "; ".join(SPECS))
    sim.add_argument("--trajectories", type=bounded_int(1, MAX_TRAJECTORIES), default=8,
                     help=f"number of trajectories (default 8, at most {MAX_TRAJECTORIES})")
    sim.add_argument("--length", type=bounded_int(1, MAX_LENGTH), default=30,
                     help=f"steps per trajectory (default 30, at most {MAX_LENGTH}; "
                     f"trajectories x length at most {MAX_STEPS})")
    sim.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    sim.add_argument("--output", default="demos.npz", help="output .npz or .csv "
                     "(default demos.npz)")
    sim.set_defaults(func=cmd_simulate, check=check_simulate, parser=sim)
    return sim
