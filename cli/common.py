"""What the ``pgm`` commands share: console output, output checks, data loading, the true
policy of simulated data, titles and accuracy columns."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch

from pgm.errors import ImpossibleData, ModelError
from pgm.files import check_output, same_file

__all__ = ["PROG", "Console", "accuracies", "check_outputs", "label", "load_demos", "title",
           "true_log_likelihood", "true_policy", "warn", "wrote"]

PROG = "pgm"


class Console:
    """Chatter on stdout unless ``--quiet``; results always."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def say(self, *parts) -> None:
        if not self.quiet:
            print(*parts, flush=True)


def warn(message: str) -> None:
    """One ``pgm: warning: ...`` line on stderr."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def check_outputs(outputs: dict[str, tuple[str | os.PathLike | None, tuple[str, ...]]],
                  inputs: tuple = ()) -> None:
    """Check before any work that each output (option -> (path or None, suffixes)) can be
    written, is none of the ``inputs`` and that no two outputs are the same file."""
    given = {opt: Path(p) for opt, (p, _) in outputs.items() if p is not None}
    for opt, (path, suffixes) in outputs.items():
        if path is not None:
            check_output(path, suffixes, what=opt, inputs=[i for i in inputs if i is not None])
    names = list(given)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if same_file(given[a], given[b]):
                raise ModelError(f"{a} and {b} are the same file ({given[a]}); one would "
                                 f"overwrite the other")


def wrote(path: str | os.PathLike) -> str:
    """"wrote PATH", saying so when PATH is a symbolic link (its target was written)."""
    path = Path(path)
    if path.is_symlink():
        return f"wrote {path} (a symbolic link: its target {path.resolve()} was written)"
    return f"wrote {path}"


def load_demos(path: Path):
    """Demonstrations from ``path``; file-format problems are ModelErrors."""
    from models import Demonstrations

    if path.is_dir():
        raise ModelError(f"{path} is a directory, not a demonstrations file (.npz or .csv)")
    return Demonstrations.load(path)


def true_policy(meta: dict, n_states: int, n_actions: int) -> torch.Tensor | None:
    """meta["true_policy"] as an (S,) int64 tensor, or None; ModelError naming it when it is
    not a list of ``n_states`` integer actions in ``0..n_actions-1``."""
    policy = meta.get("true_policy")
    if policy is None:
        return None
    where = "meta['true_policy']"
    if not isinstance(policy, list) or len(policy) != n_states:
        raise ModelError(f"{where} must be a list of {n_states} integer actions (one per "
                         f"state), got {json.dumps(policy)[:60]}")
    for s, a in enumerate(policy):
        if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < n_actions:
            raise ModelError(f"{where}[{s}] = {json.dumps(a)[:30]} is not an action of the "
                             f"model (an integer in 0..{n_actions - 1})")
    return torch.tensor(policy, dtype=torch.long)


def true_log_likelihood(model, demos, policy) -> float:
    """The log-likelihood of the data under the true policy: -inf, with a warning, when the
    true policy cannot explain them."""
    try:
        return float(model.log_likelihood(demos, policy).sum())
    except ImpossibleData as exc:
        warn(f"meta['true_policy'] cannot explain these data ({exc}); its log-likelihood is "
             f"-inf")
        return -float("inf")


def accuracies(fitted, true, visited) -> dict:
    """Accuracy of ``fitted`` against ``true`` on all, visited and unvisited states."""
    from inference.metrics import policy_accuracy

    acc = {"all": policy_accuracy(fitted, true)}
    if visited is not None:
        acc["visited"] = policy_accuracy(fitted, true, visited)
        acc["unvisited"] = policy_accuracy(fitted, true, ~visited)
    return acc


def label(env) -> str:
    """A short name of an environment for messages."""
    return env.name or repr(env)


def title(model, demos) -> str:
    """The title of a fit's summary table."""
    lengths = demos.lengths
    steps = (f"{int(lengths[0])} steps" if bool((lengths == lengths[0]).all())
             else f"{int(lengths.min())}..{int(lengths.max())} steps")
    return (f"EM fit: {label(model.env)}, {model.n_states} states, {model.n_actions} actions, "
            f"{len(demos)} trajectories x {steps}")
