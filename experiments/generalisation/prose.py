"""The report's fixed text: who fitted the results, the setup, and how accuracies are scored."""

from __future__ import annotations

from datetime import datetime, timezone

from .config import SETTINGS, Study

FAIRNESS = (
    "Maximum likelihood is **undetermined** where the likelihood is flat in the action: at a "
    "state with no evidence every action explains the data equally well, and the action EM "
    "reports there is its tie-break (it keeps action 0, \"up\"), not an estimate. No fixed "
    "tie-break may be scored as one: the goal expert's own tie-break also starts with \"up\" "
    "(which inflates it) and a vortex uses \"up\" in one quadrant only. Every accuracy below "
    "therefore scores a state where the fit's own objective is flat at chance, 1/4 (the "
    "expected accuracy of a random tie-break; `inference.policy_accuracy` with the fit's "
    "`determined` mask). For maximum likelihood those are the states where `EMResult.determined`"
    " is False (the Q row is flat); for a prior, where `Q[s, a] + log p(pi with pi_s = a)` is "
    "flat at the fit (e.g. Potts with beta = 0), which the *notes* column reports when it "
    "happens. Unvisited states (never left by the true agent in the training trajectories) "
    "are split by the evidence the data hold about their action, the expected number of "
    "informative departures under the posterior at the true policy (`inference."
    "evidence_classes`): **zero evidence** (exactly 0: the likelihood is flat there for every "
    "policy), **faint** (above 0, below 0.1: the action marginals are about uniform, yet a hard "
    "argmax follows the leaked posterior mass, so maximum likelihood is determined there by "
    "1e-4-sized counts) and **some evidence** (the rest). Maximum likelihood's raw tie-break "
    "numbers are in a table of their own at the end, labelled as such.")


def _run_lines(run: dict) -> list[str]:
    return [f"- command: `{run['command']}`",
            f"  - date: {run['started']}; wall time {run['minutes']} min; "
            f"{run['new_results']} new results",
            f"  - machine: {run['machine']}; {run['workers']} worker process(es), one torch "
            f"thread each",
            f"  - git commit: {run['commit']}"]


def header(study: Study, records: list[dict], log: list[dict], command: str) -> list[str]:
    """The title, the number of results and the invocations that fitted them."""
    lines = ["# Generalisation study", "",
             f"{len(records)} results (cache `experiments/results/{study.name}.jsonl`), fitted by:",
             ""]
    for run in log:
        lines += _run_lines(run)
    if not log:
        lines.append("- (no logged invocation)")
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return lines + [f"- report written {stamp} by `{command}`"]


def _grids(study: Study) -> str:
    return "; ".join(f"{', '.join(map(str, study.n_traj_for(n)))} ({n}x{n})"
                     for n in study.sizes)


def setup(study: Study, reduction: str = "") -> list[str]:
    """The setup section (and the reduction, if the run was reduced)."""
    s = SETTINGS
    lines = [
        "", "## Setup", "",
        f"- grids: {', '.join(f'{n}x{n}' for n in study.sizes)}, slip {s['slip']}, walls: a "
        "horizontal segment through the middle row and a vertical one to its right "
        f"(`walls_for`); NeighborNoise observations, p_correct {s['p_correct']}; uniform "
        "initial state.",
        f"- trajectory length {s['length_per_side']} x side; N = {_grids(study)}; "
        f"{study.seeds} seeds (expert and data redrawn per seed).",
        "- experts: **goal**: `cli.experts.goal_policy` toward a random free cell (shortest "
        "path; ties broken up, down, left, right); **regions**: four quadrants around a random "
        "split point (rows and columns n/3..2n/3), one action each, arranged as a vortex "
        "(clockwise or counter-clockwise, drawn per seed: TL right, TR down, BR left, BL up, or "
        f"the reverse) so the agent circulates through all four; {s['perturb']:.0%} of states "
        "given another action.",
        "- priors: **uniform (ML)** = maximum likelihood; **potts-cv**: Potts on the grid's "
        f"4-neighbour graph, beta chosen from {s['potts_values']} by {s['cv_folds']}-fold "
        "(capped at N) cross-validation over the training trajectories "
        f"(`inference.fit_with_selection`), beta = {s['potts_default']} when N = 1; "
        f"**goal-true**: GoalDirected(true goal, beta = {s['goal_beta']}), goal experts only; "
        "**goal-marginal**: GoalDirected marginalised (uniformly) over candidate goals: every "
        f"{s['goal_lattice']}rd cell of a lattice, the free cells nearest the corners and, for "
        "goal experts, the true goal; **regions**: "
        f"`models.priors.Regions(neighbors, **{s['regions_kwargs']})`.",
        f"- EM: `inference.em` defaults, {s['em']}, seed = the data seed.",
        "- metrics: accuracy (see below) on visited and unvisited states and on the three "
        "evidence classes of unvisited states; for goal experts also the *shortest-path "
        "accuracy* on unvisited states: the fraction where the fitted action is one of the "
        "actions that move one step closer to the goal (the expert picks one of them by a fixed "
        "tie-break order, which no prior can know; an undetermined state is credited the share "
        "of its actions that do); held-out log-likelihood per step of "
        f"{s['n_test']} fresh trajectories from the true policy; wall time of the whole fit "
        "(for potts-cv: cross-validation + refit), the median over seeds (the machine was "
        "shared, and a stalled process would dominate a mean).",
        "- cells: mean ± standard error over seeds; (k) = only k seeds had a value (e.g. no "
        "unvisited state of that class).",
    ]
    if reduction:
        lines += ["", f"**Reduction**: {reduction}"]
    return lines
