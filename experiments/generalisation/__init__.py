"""Generalisation study: how well does each prior predict the expert's action off the data?

For grid worlds of a few sizes, two kinds of expert (goal-directed shortest paths; region-
structured policies), N observed trajectories and many seeds, fit the policy with each prior by
(MAP-)EM and measure

* policy accuracy on the states the expert visited (left at least once) and on the others,
  split by the evidence the data hold there (none, faint, some), with states where the fit is
  a tie-break scored at chance (:mod:`.metrics`);
* held-out log-likelihood per time step of fresh trajectories simulated from the true policy;
* wall time of the fit (and, for the cross-validated Potts prior, of the selection).

Every (size, expert, N, seed, prior) result is one line of a JSONL cache, so an interrupted run
continues with ``--resume``. The aggregate (mean ± standard error over seeds) goes to a markdown
report and a plot of accuracy on unvisited states against N.

    python -m experiments.generalisation --quick            # smoke test, a few minutes
    python -m experiments.generalisation                    # the full study
    python -m experiments.generalisation --resume           # continue an interrupted run

Modules: :mod:`.config` (settings, :class:`~.config.Study`), :mod:`.problems` (grids, experts,
priors), :mod:`.tasks` (:func:`~.tasks.run_task`, pure: one data set, every prior),
:mod:`.metrics`, :mod:`.cache` (plan, resumable cache, local pool), :mod:`.report` and
:mod:`.prose` (markdown), :mod:`.plot`, :mod:`.runlog`, :mod:`.cli`.
"""

from .config import SETTINGS, Study
from .tasks import run_task

__all__ = ["SETTINGS", "Study", "run_task"]
