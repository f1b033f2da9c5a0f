"""``pgm demo`` (simulate a goal-seeking expert, recover its policy, report) and ``pgm render``
(draw the Figure 3.1 network of a tiny model)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pgm.files import atomic_write

from . import experts, report
from .args import (
    MAX_LENGTH,
    MAX_RENDER_LENGTH,
    MAX_RESTARTS,
    MAX_TRAJECTORIES,
    bounded_int,
    probability,
    seed,
)
from .common import PROG, Console, accuracies, check_outputs, title
from .simulate import check_steps

__all__ = ["DEMO_FILES", "add_demo_parser", "add_render_parser", "cmd_demo", "cmd_render",
           "demo_layout"]

#: The files ``pgm demo`` writes and what each holds.
DEMO_FILES = {"policy.png": "true vs recovered policy",
              "demos.npz": "the demonstrations, with the model and true policy",
              "fit.json": "the fit: policy, log-likelihood, history, model"}
#: Largest side of the demo's grid.
MAX_DEMO_SIZE = 100


def demo_layout(size: int) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    """The demo grid's walls and goal: a wall segment down from the top edge in the middle
    column (leaving two rows open below it, so every cell stays reachable) and the goal on the
    right edge, one row from the top, behind the wall."""
    walls = [(r, size // 2) for r in range(max(size - 2, 0))] if size >= 3 else []
    return walls, (1, size - 1)


def _compare(true, visited, fits: dict) -> None:
    """Print accuracy on visited and unvisited states of several fits side by side."""
    import inference

    names = list(fits)
    width = max(len(n) for n in names) + 2
    print(f"\n{'':28}" + "".join(f"{n:>{width}}" for n in names))
    for row_label, states in (("accuracy, visited states", visited),
                              ("accuracy, unvisited states", ~visited)):
        values = [inference.policy_accuracy(fits[n].policy, true, states) for n in names]
        cells = ["n/a" if v != v else f"{v:.3f}" for v in values]
        print(f"{row_label:28}" + "".join(f"{c:>{width}}" for c in cells))


def cmd_demo(args) -> int:
    """Simulate a goal-seeking expert on a small grid, recover its policy by EM, report."""
    import inference
    from models import GridWorld, NeighborNoise, PolicyRecognition
    from models.priors import Potts

    from .plots import plot_policies

    con = Console(args.quiet)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {name: out / name for name in DEMO_FILES}
    check_outputs({name: (path, ()) for name, path in paths.items()})
    walls, goal = demo_layout(args.size)
    env = GridWorld(args.size, args.size, walls=walls, slip=args.slip)
    model = PolicyRecognition(env, NeighborNoise(env, args.p_correct))
    true = experts.goal_policy(env, goal)
    con.say(f"{args.size}x{args.size} grid world, {len(walls)} walls, slip {args.slip}; "
            f"expert heads for the goal {goal}; observations: the true cell with probability "
            f"{args.p_correct}, else a neighbour")
    demos = model.simulate(true, args.trajectories, args.length, seed=args.seed)
    demos.meta.update(true_policy=true.tolist(), goal=list(goal),
                      policy=f"goal:{goal[0]},{goal[1]}")
    con.say(f"simulated {len(demos)} trajectories of {args.length} steps (seed {args.seed}); "
            f"fitting by EM with {args.restarts} restart(s)...")
    result = inference.em(model, demos, n_restarts=args.restarts, seed=args.seed,
                          progress=not args.quiet)
    visited = demos.visited(env.n_states)
    report.print_table(report.summary_rows(model, demos, result, true), title=title(model, demos))
    # the same data under a smoothness prior: MAP-EM says something where ML cannot
    prior = Potts(env.neighbors, 1.0)
    smooth = inference.em(model, demos, prior, n_restarts=args.restarts, seed=args.seed,
                          progress=not args.quiet)
    _compare(true, visited, {"maximum likelihood": result, "Potts prior (beta 1)": smooth})
    plot_policies(env, true, result.policy, visited, paths["policy.png"], goal=goal,
                  title=f"{args.size}x{args.size} grid, slip {args.slip}, {len(demos)} "
                  f"trajectories x {args.length} steps, observed cell correct with p = "
                  f"{args.p_correct}")
    demos.save(paths["demos.npz"])
    report.write_fit(paths["fit.json"], model, result, true_policy=true.tolist(),
                     goal=list(goal), accuracy=accuracies(result.policy, true, visited))
    con.say("wrote:")
    for name, what in DEMO_FILES.items():
        con.say(f"  {paths[name]}  ({what})")
    con.say(f"refit the saved data with: {PROG} fit {paths['demos.npz']} --plot policy.png")
    return 0


def cmd_render(args) -> int:
    """Draw the Figure 3.1 network of a tiny model (2x2 grid, one short trajectory); the
    drawing is made in a temporary directory, then written atomically."""
    import tempfile

    import pgm.render
    from models import GridWorld, NeighborNoise, PolicyRecognition

    output = Path(args.output)
    check_outputs({"--output": (output, (".png", ".svg", ".pdf", ".dot"))})
    env = GridWorld(2, 2)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    policy = experts.goal_policy(env, (0, 0))
    demos = model.simulate(policy, 1, args.length, seed=0)
    with tempfile.TemporaryDirectory() as scratch:
        drawn = pgm.render.render(model.pyro_model, Path(scratch) / output.name, demos, policy)
        atomic_write(output, lambda f: f.write(drawn.read_bytes()))
    print(output)
    return 0


def _check_demo(args) -> None:
    check_steps(args.trajectories, args.length)


def add_demo_parser(sub, common) -> argparse.ArgumentParser:
    """The ``demo`` subcommand's parser."""
    demo = sub.add_parser("demo", parents=[common], help="end-to-end demo on a small grid world",
                          description="Simulate a goal-seeking expert on a grid world with a "
                          "wall, recover its policy from noisy observations by EM, print a "
                          "summary and write policy.png, demos.npz and fit.json.")
    demo.add_argument("--size", type=bounded_int(2, MAX_DEMO_SIZE, f"a grid side in 2.."
                                                 f"{MAX_DEMO_SIZE}"), default=6,
                      help=f"grid side length (default 6, at most {MAX_DEMO_SIZE})")
    demo.add_argument("--trajectories", type=bounded_int(1, MAX_TRAJECTORIES), default=8,
                      help="number of trajectories (default 8)")
    demo.add_argument("--length", type=bounded_int(1, MAX_LENGTH), default=30,
                      help="steps per trajectory (default 30)")
    demo.add_argument("--slip", type=probability, default=0.1,
                      help="probability that another action executes (default 0.1)")
    demo.add_argument("--p-correct", type=probability, default=0.8,
                      help="probability of observing the true cell (default 0.8)")
    demo.add_argument("--seed", type=seed, default=0, help="random seed (default 0)")
    demo.add_argument("--restarts", type=bounded_int(1, MAX_RESTARTS), default=3,
                      help="EM restarts (default 3)")
    demo.add_argument("--output-dir", default="pgm-demo",
                      help="where to write the files (default pgm-demo)")
    demo.set_defaults(func=cmd_demo, check=_check_demo, parser=demo)
    return demo


def add_render_parser(sub, common) -> argparse.ArgumentParser:
    """The ``render`` subcommand's parser."""
    render = sub.add_parser("render", parents=[common], help="draw the Figure 3.1 network",
                            description="Draw the Bayesian network of a tiny policy-recognition "
                            "model (2x2 grid world, one trajectory). Images need Graphviz's "
                            "`dot`; .dot needs nothing.")
    render.add_argument("--length", type=bounded_int(1, MAX_RENDER_LENGTH), default=3,
                        help=f"time steps to unroll (default 3, at most {MAX_RENDER_LENGTH})")
    render.add_argument("--output", default="figure31.png",
                        help="output .png, .svg, .pdf or .dot (default figure31.png)")
    render.set_defaults(func=cmd_render, check=None, parser=render)
    return render
