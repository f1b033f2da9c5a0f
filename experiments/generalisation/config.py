"""The study's fixed settings, its paths and the fingerprint that tags its cached results."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results"

PRIORS = ("uniform", "potts-cv", "goal-true", "goal-marginal", "regions")
EXPERTS = ("goal", "regions")

#: the model and the estimators; part of the cache fingerprint.
SETTINGS = {
    "slip": 0.15,
    "p_correct": 0.8,
    "length_per_side": 2,  # trajectory length = 2 * grid side
    "n_test": 20,  # fresh trajectories for the held-out log-likelihood
    "perturb": 0.05,  # fraction of states of a region expert given another action
    "potts_values": [0.0, 0.5, 1.0, 2.0, 4.0],  # the CV grid of beta
    "potts_default": 1.0,  # beta when N = 1 (no cross-validation possible)
    "cv_folds": 3,
    "goal_beta": 3.0,
    "goal_lattice": 3,  # candidate goals: every 3rd row and column (+ corners, + true goal)
    "regions_kwargs": {"n_regions": 4, "beta": 1.0, "epsilon": 0.05},
    # polish=False: the same estimator at every size and N (em's default polishes only when a
    # round is cheap, i.e. on small grids and small training folds), and 2-3x faster CV
    "em": {"n_restarts": 1, "polish": False},
}

#: what a record measures; part of the fingerprint (v2: undetermined states scored at chance,
#: unvisited states split by evidence).
METRICS_VERSION = "v2"


def fingerprint(settings: dict | None = None) -> str:
    """12 hex digits identifying the settings and the metrics (cached results of another
    fingerprint are not reused)."""
    blob = json.dumps({"settings": settings or SETTINGS, "walls": "v1",
                       "metrics": METRICS_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class Study:
    """Which data sets and priors a run covers (the settings are :data:`SETTINGS`)."""

    sizes: tuple[int, ...] = (10, 20)
    n_traj: tuple[int, ...] = (1, 2, 5, 10, 20)
    #: numbers of trajectories for grids of side >= 20 (None: ``n_traj``)
    n_traj_large: tuple[int, ...] | None = None
    experts: tuple[str, ...] = EXPERTS
    priors: tuple[str, ...] = PRIORS
    seeds: int = 20
    #: basename of the files under experiments/results
    name: str = "generalisation"

    def n_traj_for(self, n: int) -> list[int]:
        """The numbers of trajectories on an n x n grid."""
        return sorted(self.n_traj_large if n >= 20 and self.n_traj_large else self.n_traj)

    @property
    def all_n_traj(self) -> list[int]:
        """Every number of trajectories of any grid."""
        return sorted({N for n in self.sizes for N in self.n_traj_for(n)})

    def covers(self, rec: dict) -> bool:
        """Whether a record (or task) belongs to this study's data sets."""
        return (rec["size"] in self.sizes and rec["expert"] in self.experts
                and rec["n_traj"] in self.n_traj_for(rec["size"]) and rec["seed"] < self.seeds)


#: the smoke configuration of ``--quick``
QUICK = Study(sizes=(6, 8), n_traj=(1, 3), seeds=2, name="generalisation-quick")
