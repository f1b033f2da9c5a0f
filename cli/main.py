"""The ``pgm`` command line: demo, simulate, fit and render.

``main(argv)`` returns the exit status: 0 on success, 1 for a model or file error (one line
``pgm: error: ...`` on stderr; ``--verbose`` prints the traceback instead), 2 for a usage
error and 130 when interrupted.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from pgm.errors import ModelError

from . import experts, priors, report

__all__ = ["build_parser", "main"]

PROG = "pgm"
GYM_ENVS = {"frozenlake": "FrozenLake", "cliffwalking": "CliffWalking", "taxi": "Taxi"}
ENVS = ("gridworld", *GYM_ENVS)
OBSERVATIONS = ("neighbor", "exact", "gaussian")


# ----------------------------------------------------------------------------- argument types
def _number(kind: type, what: str, ok: Callable[[Any], bool]) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` if it satisfies ``ok``, else "expected {what}"."""
    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value
    convert.__name__ = what  # argparse names the type by it in its own messages
    return convert


_positive_int = _number(int, "a positive integer", lambda v: v >= 1)
_nonnegative_int = _number(int, "an integer >= 0", lambda v: v >= 0)
_probability = _number(float, "a probability in [0, 1]", lambda v: 0.0 <= v <= 1.0)
_positive_float = _number(float, "a positive finite number", lambda v: 0.0 < v < math.inf)


def _size(text: str) -> int:
    value = _positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"the grid needs at least 2x2 cells, got {value}")
    return value


def _cell(text: str) -> tuple[int, int]:
    try:
        r, c = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a cell ROW,COL such as 2,3, got "
                                         f"{text!r}") from None
    return r, c


def _walls(text: str) -> list[tuple[int, int]]:
    return [_cell(part.strip()) for part in text.split(";") if part.strip()]


def _gym_kwarg(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. is_slippery=false), got "
                                         f"{text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value  # a plain string such as map_name=8x8


# ----------------------------------------------------------------------------- helpers
class _Console:
    """Chatter on stdout unless ``--quiet``; results always."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def say(self, *parts) -> None:
        if not self.quiet:
            print(*parts, flush=True)


def _writable(path: Path) -> Path:
    """``path``, after checking that its directory exists (atomic writes need it)."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ModelError(f"cannot write {path}: the directory {parent} does not exist")
    return path


def _load_demos(path: Path):
    """Demonstrations from ``path``; file-format problems become ModelError."""
    from models.demonstrations import Demonstrations

    if path.is_dir():
        raise ModelError(f"{path} is a directory, not a demonstrations file (.npz or .csv)")
    try:
        return Demonstrations.load(path)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ModelError(f"{path} is not a readable demonstrations .csv file ({exc})") from exc


def _true_policy(meta: dict, n_states: int) -> torch.Tensor | None:
    """meta["true_policy"] as an (S,) tensor, or None; ModelError when it does not fit."""
    policy = meta.get("true_policy")
    if policy is None:
        return None
    try:
        policy = torch.as_tensor(policy)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"meta['true_policy'] is not a list of actions ({exc})") from exc
    if policy.dim() != 1 or policy.is_floating_point() or len(policy) != n_states:
        raise ModelError(f"meta['true_policy'] must be a list of {n_states} integer actions, "
                         f"got shape {tuple(policy.shape)} ({policy.dtype})")
    return policy.long()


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


def _accuracies(fitted, true, visited) -> dict:
    from inference.metrics import policy_accuracy

    acc = {"all": policy_accuracy(fitted, true)}
    if visited is not None:
        acc["visited"] = policy_accuracy(fitted, true, visited)
        acc["unvisited"] = policy_accuracy(fitted, true, ~visited)
    return acc


def demo_layout(size: int) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    """The demo grid's walls and goal: a wall segment down from the top edge in the middle
    column (leaving two rows open below it, so every cell stays reachable) and the goal on the
    right edge, one row from the top, behind the wall."""
    walls = [(r, size // 2) for r in range(max(size - 2, 0))] if size >= 3 else []
    return walls, (1, size - 1)


# ----------------------------------------------------------------------------- commands
def cmd_demo(args) -> int:
    """Simulate a goal-seeking expert on a small grid, recover its policy by EM, report."""
    import inference
    from models import GridWorld, NeighborNoise, PolicyRecognition

    from .plots import plot_policies

    con = _Console(args.quiet)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    walls, goal = demo_layout(args.size)
    env = GridWorld(args.size, args.size, walls=walls, slip=args.slip)
    model = PolicyRecognition(env, NeighborNoise(env, args.p_correct))
    true = experts.goal_policy(env, goal)
    con.say(f"{args.size}x{args.size} grid world, {len(walls)} walls, slip {args.slip}; "
            f"expert heads for the goal {goal}; observations: the true cell with probability "
            f"{args.p_correct}, else a neighbour")
    demos = model.simulate(true, args.trajectories, args.length, seed=args.seed)
    demos.meta.update(true_policy=true.tolist(), goal=list(goal), policy=f"goal:{goal[0]},"
                      f"{goal[1]}")
    con.say(f"simulated {len(demos)} trajectories of {args.length} steps (seed {args.seed}); "
            f"fitting by EM with {args.restarts} restart(s)...")
    result = inference.em(model, demos, n_restarts=args.restarts, seed=args.seed,
                          progress=not args.quiet)
    visited = demos.visited(env.n_states)
    report.print_table(report.summary_rows(model, demos, result, true),
                       title=_title(model, demos))
    # the same data under a smoothness prior: MAP-EM says something where ML cannot
    from models.priors import Potts

    smooth = inference.em(model, demos, Potts(env.neighbors, 1.0), n_restarts=args.restarts,
                          seed=args.seed, progress=not args.quiet)
    _compare(true, visited, {"maximum likelihood": result, "Potts prior (beta 1)": smooth})

    paths = {name: out / name for name in ("policy.png", "demos.npz", "fit.json")}
    plot_policies(env, true, result.policy, visited, paths["policy.png"], goal=goal,
                  title=f"{args.size}x{args.size} grid, slip {args.slip}, {len(demos)} "
                  f"trajectories x {args.length} steps, observed cell correct with p = "
                  f"{args.p_correct}")
    demos.save(paths["demos.npz"])
    report.write_fit(paths["fit.json"], model, result, true_policy=true.tolist(),
                     goal=list(goal), accuracy=_accuracies(result.policy, true, visited))
    con.say("wrote:")
    for name, what in (("policy.png", "true vs recovered policy"),
                       ("demos.npz", "the demonstrations, with the model and true policy"),
                       ("fit.json", "the fit: policy, log-likelihood, history, model")):
        con.say(f"  {paths[name]}  ({what})")
    con.say(f"refit the saved data with: {PROG} fit {paths['demos.npz']} --plot policy.png")
    return 0


def _compare(true, visited, fits: dict) -> None:
    """Print accuracy on visited and unvisited states of several fits side by side."""
    names = list(fits)
    width = max(len(n) for n in names) + 2
    print(f"\n{'':28}" + "".join(f"{n:>{width}}" for n in names))
    for label, states in (("accuracy, visited states", visited),
                          ("accuracy, unvisited states", ~visited)):
        cells = [_accuracy_cell(fits[n].policy, true, states) for n in names]
        print(f"{label:28}" + "".join(f"{c:>{width}}" for c in cells))


def _accuracy_cell(policy, true, states) -> str:
    import inference

    value = inference.policy_accuracy(policy, true, states)
    return "n/a" if value != value else f"{value:.3f}"


def _label(env) -> str:
    """A short name of an environment for messages."""
    return env.name or repr(env)


def _title(model, demos) -> str:
    lengths = demos.lengths
    steps = (f"{int(lengths[0])} steps" if bool((lengths == lengths[0]).all())
             else f"{int(lengths.min())}..{int(lengths.max())} steps")
    name = _label(model.env)
    return (f"EM fit: {name}, {model.n_states} states, {model.n_actions} actions, "
            f"{len(demos)} trajectories x {steps}")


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


def _environment(args, parser):
    from models import GridWorld, from_gymnasium

    if args.env == "gridworld":
        if args.height is None or args.width is None:
            parser.error("--env gridworld needs --height and --width")
        if args.gym_kwarg:
            parser.error("--gym-kwarg applies only to gymnasium environments")
        return GridWorld(args.height, args.width, walls=args.walls or (),
                         slip=args.slip or 0.0, stay=args.stay)
    given = [flag for flag, value in (("--height", args.height), ("--width", args.width),
                                      ("--walls", args.walls), ("--slip", args.slip))
             if value is not None] + (["--stay"] if args.stay else [])
    if given:
        parser.error(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} only to "
                     f"--env gridworld (configure {args.env} with --gym-kwarg KEY=VALUE)")
    return from_gymnasium(_gym_id(args.env), **dict(args.gym_kwarg or ()))


def _observation(args, env):
    from models import ExactObservation, GaussianObservation, NeighborNoise

    if args.obs == "neighbor":
        if env.neighbors is None:
            raise ModelError(f"--obs neighbor needs a spatial environment (cells with "
                             f"neighbours); {_label(env)} has none, use --obs exact")
        return NeighborNoise(env, args.p_correct)
    if args.obs == "gaussian":
        if env.coords is None:
            raise ModelError(f"--obs gaussian needs an environment with coordinates; "
                             f"{_label(env)} has none, use --obs exact")
        return GaussianObservation(env, args.sigma)
    return ExactObservation(env)


def _policy(spec: str, env, seed: int) -> tuple[torch.Tensor, dict]:
    """The policy named by ``--policy`` and extra metadata (the goal) to store with it."""
    if spec == "random":
        return experts.random_policy(env, seed), {}
    if spec.startswith("goal:"):
        try:
            goal = _cell(spec[len("goal:"):])
        except argparse.ArgumentTypeError as exc:
            raise ModelError(f"--policy {spec!r}: {exc}") from None
        return experts.goal_policy(env, goal), {"goal": list(goal)}
    path = Path(spec)
    if path.suffix != ".json":
        raise ModelError(f"--policy must be goal:ROW,COL, random or a .json file, got {spec!r}")
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path} is not a JSON text file ({exc})") from exc
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, a 5000-digit number, ...
        raise ModelError(f"{path} is not valid JSON ({exc})") from exc
    if isinstance(data, dict):  # e.g. the fit.json of `pgm fit`
        if "policy" not in data:
            raise ModelError(f"{path} holds a JSON object without a 'policy' list")
        data = data["policy"]
    policy = None
    if isinstance(data, list) and all(isinstance(a, int) and not isinstance(a, bool)
                                      for a in data):
        try:
            policy = torch.as_tensor(data, dtype=torch.long)
        except (OverflowError, RuntimeError, ValueError):  # an action beyond int64
            policy = None
    if policy is None or policy.dim() != 1 or policy.is_floating_point() or \
            len(policy) != env.n_states:
        raise ModelError(f"{path}: the policy must be a JSON list of {env.n_states} integer "
                         f"actions (one per state), e.g. the 'policy' of a fit.json")
    env_actions = env.n_actions
    bad = (policy < 0) | (policy >= env_actions)
    if bad.any():
        s = int(bad.nonzero()[0, 0])
        raise ModelError(f"{path}: policy[{s}] = {int(policy[s])} is not an action "
                         f"(0..{env_actions - 1})")
    return policy.long(), {}


def cmd_simulate(args, parser) -> int:
    """Simulate demonstrations and save them with the model description and true policy."""
    from models import PolicyRecognition

    con = _Console(args.quiet)
    output = Path(args.output)
    if output.suffix not in (".npz", ".csv"):
        raise ModelError(f"--output must end in .npz or .csv, got {output.name!r}")
    _writable(output)
    env = _environment(args, parser)
    model = PolicyRecognition(env, _observation(args, env))
    policy, extra = _policy(args.policy, env, args.seed)
    demos = model.simulate(policy, args.trajectories, args.length, seed=args.seed)
    demos.meta.update(true_policy=policy.tolist(), policy=args.policy, **extra)
    demos.save(output)
    con.say(f"wrote {output}: {len(demos)} trajectories x {args.length} steps on "
            f"{_label(env)} ({env.n_states} states, {env.n_actions} actions), "
            f"{args.obs} observations, seed {args.seed}")
    return 0


def cmd_fit(args) -> int:
    """Fit a deterministic policy by EM to a demonstrations file that describes its model.

    With ``--output`` the best fit so far is saved after every restart; on Ctrl-C that file is
    kept, one line says where it is, and the status is 130.
    """
    import inference
    from models import model_from_description

    from .plots import plot_policies

    con = _Console(args.quiet)
    path = Path(args.demos)
    if args.output:
        _writable(Path(args.output))
    if args.plot:
        plot = _writable(Path(args.plot))
        if plot.suffix.lower() not in (".png", ".svg", ".pdf"):
            raise ModelError(f"--plot must end in .png, .svg or .pdf, got {plot.name!r}")
    demos = _load_demos(path)
    description = demos.meta.get("model")
    if not description:
        raise ModelError(f"{path} carries no model description (meta['model']), so the model "
                         f"cannot be rebuilt; write the file with `{PROG} simulate`, or save "
                         f"Demonstrations with meta={{'model': model.describe()}}")
    model = model_from_description(description)
    if args.plot and model.env.coords is None:
        raise ModelError(f"--plot needs an environment with (row, col) coordinates; "
                         f"{_label(model.env)} has none")
    true = _true_policy(demos.meta, model.n_states)
    goal = _goal(demos.meta, path) if args.plot else None  # checked before the long fit
    make_prior = priors.prior_factory(args, model.env)
    beta = args.beta
    if args.cv:
        selection = inference.cross_validate(model, demos, make_prior, args.cv,
                                             n_folds=args.folds, seed=args.seed,
                                             n_restarts=args.restarts, max_iter=args.max_iter)
        con.say(selection.table())
        beta = selection.best
    prior = make_prior(beta)
    con.say(f"{path}: {len(demos)} trajectories; model {model!r}; prior "
            f"{priors.describe_prior(args, beta)}; fitting by EM with {args.restarts} "
            f"restart(s), engine {args.engine}...")
    visited = demos.visited(model.n_states) if demos.states is not None else None

    def fit_extra(result) -> dict:
        extra = {"source": str(path)}
        if true is not None:
            extra.update(true_policy=true.tolist(),
                         accuracy=_accuracies(result.policy, true, visited))
        return extra

    saved = []  # restarts done at each checkpoint

    def checkpoint(best, done: int) -> None:
        """Save the best fit so far after each restart (atomically), if --output was given:
        Ctrl-C then loses at most the restart it interrupts. The last one is the final file."""
        if not args.output:
            return
        extra = fit_extra(best)
        if done < args.restarts:
            extra["partial"] = {"restarts_done": done, "restarts_requested": args.restarts}
        report.write_fit(args.output, model, best, **extra)
        saved.append(done)

    try:
        result = inference.em(model, demos, prior, n_restarts=args.restarts, seed=args.seed,
                              on_restart=checkpoint, max_iter=args.max_iter,
                              learn_initial=args.learn_initial, engine=args.engine,
                              progress=not args.quiet)
    except KeyboardInterrupt:
        if not saved:
            raise
        print(f"{PROG}: interrupted after {saved[-1]} of {args.restarts} restarts; the best fit "
              f"so far is in {args.output}", file=sys.stderr, flush=True)
        return 130
    report.print_table(report.summary_rows(model, demos, result, true),
                       title=_title(model, demos))
    if args.output:  # written by the last checkpoint
        con.say(f"wrote {args.output}")
    if args.plot:
        plot_policies(model.env, true, result.policy, visited, args.plot,
                      goal=goal)
        con.say(f"wrote {args.plot}")
    return 0


def cmd_render(args) -> int:
    """Draw the Figure 3.1 network of a tiny model (2x2 grid, one short trajectory)."""
    import pgm.render
    from models import GridWorld, NeighborNoise, PolicyRecognition

    output = _writable(Path(args.output))
    env = GridWorld(2, 2)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    policy = experts.goal_policy(env, (0, 0))
    demos = model.simulate(policy, 1, args.length, seed=0)
    written = pgm.render.render(model.pyro_model, output, demos, policy)
    print(written)
    return 0


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the ``pgm`` command and its subcommands."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars or chatter (tables and results only)")
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback on errors")

    parser = argparse.ArgumentParser(
        prog=PROG, description="Policy recognition: simulate demonstrations, recover the "
        "policy behind them by EM, draw the Figure 3.1 network.",
        epilog=f"Start with `{PROG} demo`; `{PROG} COMMAND --help` for each command's options.")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="show the full traceback on errors")
    parser.add_argument("--threads", type=_positive_int, metavar="N",
                        help="torch threads (default 1, or as OMP_NUM_THREADS says)")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    demo = sub.add_parser("demo", parents=[common], help="end-to-end demo on a small grid world",
                          description="Simulate a goal-seeking expert on a grid world with a "
                          "wall, recover its policy from noisy observations by EM, print a "
                          "summary and write policy.png, demos.npz and fit.json.")
    demo.add_argument("--size", type=_size, default=6, help="grid side length (default 6)")
    demo.add_argument("--trajectories", type=_positive_int, default=8,
                      help="number of trajectories (default 8)")
    demo.add_argument("--length", type=_positive_int, default=30,
                      help="steps per trajectory (default 30)")
    demo.add_argument("--slip", type=_probability, default=0.1,
                      help="probability that another action executes (default 0.1)")
    demo.add_argument("--p-correct", type=_probability, default=0.8,
                      help="probability of observing the true cell (default 0.8)")
    demo.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (default 0)")
    demo.add_argument("--restarts", type=_positive_int, default=3,
                      help="EM restarts (default 3)")
    demo.add_argument("--output-dir", default="pgm-demo",
                      help="where to write the files (default pgm-demo)")
    demo.set_defaults(func=cmd_demo)

    sim = sub.add_parser("simulate", parents=[common], help="simulate demonstrations to a file",
                         description="Simulate an agent and write its demonstrations (.npz or "
                         ".csv) with the model description and the true policy, so that "
                         f"`{PROG} fit` runs on the file alone.")
    sim.add_argument("--env", choices=ENVS, default="gridworld",
                     help="environment (default gridworld; the others need gymnasium)")
    sim.add_argument("--height", type=_positive_int, help="grid rows (gridworld)")
    sim.add_argument("--width", type=_positive_int, help="grid columns (gridworld)")
    sim.add_argument("--walls", type=_walls, metavar="R,C;R,C",
                     help="wall cells, e.g. '1,1;1,2' (gridworld)")
    sim.add_argument("--slip", type=_probability, help="slip probability (gridworld, default 0)")
    sim.add_argument("--stay", action="store_true", help="add a 'stay' action (gridworld)")
    sim.add_argument("--gym-kwarg", type=_gym_kwarg, action="append", metavar="KEY=VALUE",
                     help="keyword for gymnasium.make, e.g. is_slippery=false (repeatable)")
    sim.add_argument("--obs", choices=OBSERVATIONS, default="neighbor",
                     help="observation model (default neighbor)")
    sim.add_argument("--p-correct", type=_probability, default=0.8,
                     help="neighbor: probability of observing the true cell (default 0.8)")
    sim.add_argument("--sigma", type=_positive_float, default=0.5,
                     help="gaussian: noise standard deviation in cells (default 0.5)")
    sim.add_argument("--policy", default="random", metavar="goal:R,C|random|FILE.json",
                     help="the agent's policy: shortest path to a goal cell (gridworld), "
                     "a random one, or a JSON list of actions / fit.json (default random)")
    sim.add_argument("--trajectories", type=_positive_int, default=8,
                     help="number of trajectories (default 8)")
    sim.add_argument("--length", type=_positive_int, default=30,
                     help="steps per trajectory (default 30)")
    sim.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (default 0)")
    sim.add_argument("--output", default="demos.npz", help="output .npz or .csv "
                     "(default demos.npz)")
    sim.set_defaults(func=lambda args: cmd_simulate(args, sim))

    fit = sub.add_parser("fit", parents=[common], help="recover a policy by EM from a file",
                         description="Fit a deterministic policy by EM to demonstrations whose "
                         f"file carries a model description (as written by `{PROG} simulate` "
                         f"or `{PROG} demo`).")
    fit.add_argument("demos", help="demonstrations file (.npz or .csv)")
    fit.add_argument("--restarts", type=_positive_int, default=5,
                     help="EM restarts (default 5)")
    fit.add_argument("--seed", type=_nonnegative_int, default=0,
                     help="seed of the random restarts (default 0)")
    fit.add_argument("--max-iter", type=_positive_int, default=100,
                     help="hard-EM iterations per restart (default 100)")
    fit.add_argument("--learn-initial", action="store_true",
                     help="also estimate the initial-state distribution")
    fit.add_argument("--engine", choices=("chain", "enum"), default="chain",
                     help="E-step engine: chain (fast) or enum (Pyro TraceEnum) (default chain)")
    fit.add_argument("--output", help="write the fit as JSON here")
    fit.add_argument("--plot", help="draw the recovered (and true) policy here (.png/.svg/.pdf)")
    priors.add_prior_arguments(fit)
    fit.set_defaults(func=cmd_fit)

    render = sub.add_parser("render", parents=[common], help="draw the Figure 3.1 network",
                            description="Draw the Bayesian network of a tiny policy-recognition "
                            "model (2x2 grid world, one trajectory). Images need Graphviz's "
                            "`dot`; .dot needs nothing.")
    render.add_argument("--length", type=_positive_int, default=3,
                        help="time steps to unroll (default 3)")
    render.add_argument("--output", default="figure31.png",
                        help="output .png, .svg, .pdf or .dot (default figure31.png)")
    render.set_defaults(func=cmd_render)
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


def main(argv: list[str] | None = None) -> int:
    """Run the ``pgm`` command line with ``argv`` (default ``sys.argv[1:]``); the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version or a usage error (status 2)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    threads = torch.get_num_threads()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    elif "OMP_NUM_THREADS" not in os.environ:
        # the models are small: one thread is as fast alone and far faster on a busy machine
        # (spinning OpenMP workers fighting other processes slow EM down by 10x and more)
        torch.set_num_threads(1)
    try:
        return args.func(args)
    except SystemExit as exc:  # a usage error found after parsing (parser.error)
        return exc.code if isinstance(exc.code, int) else 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except (ModelError, OSError) as exc:
        if getattr(args, "verbose", False):
            traceback.print_exc()
        else:
            print(f"{PROG}: error: {_error_message(exc)}", file=sys.stderr)
        return 1
    finally:
        torch.set_num_threads(threads)
