"""``pgm compare``: Bayesian model comparison of candidates read from a TOML file.

Each ``[candidates.NAME]`` table describes one candidate against the data file's own model
(``meta['model']``), with the keys of ``pgm fit`` / ``pgm simulate``::

    [candidates.smooth]
    prior = "potts"          # uniform | categorical | potts | goal | regions | crp | dirichlet
    beta = 1.0               # and action_probs, goal, goals, solver, regions, epsilon, alpha

    [candidates.noisier]
    obs = "neighbor"         # the observation model: neighbor | gaussian | exact
    p_correct = 0.6          # (sigma for gaussian)
    slip = 0.2               # the grid's slip
    model = "mixture"        # recognition (default) | mixture, with policies = K
    policies = 2

Everything is checked before any evidence is computed; an error names the file, the candidate
and the key. The table is :meth:`inference.Comparison.table`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

from pgm.errors import ModelError
from pgm.files import read_bytes

from . import priors
from .args import UsageError, bounded_int, finite_float, positive_float, probability, seed
from .common import PROG, Console, check_outputs, load_demos, wrote

__all__ = ["add_compare_parser", "cmd_compare", "read_candidates"]

#: The largest candidates file read.
MAX_TOML_BYTES = 2**20
PRIOR_KINDS = (*priors.PRIORS, "dirichlet")
_PRIOR_TYPES = {"beta": finite_float(-1e6, 1e6), "regions": bounded_int(1, 10**6),
                "epsilon": probability, "alpha": finite_float(1e-6, 1e6)}
_MODEL_TYPES = {"p_correct": probability, "sigma": positive_float, "slip": probability,
                "policies": bounded_int(2, 16, "an integer in 2..16")}
_CHOICES = {"prior": PRIOR_KINDS, "solver": ("expansion", "bp", "icm"),
            "obs": ("neighbor", "gaussian", "exact"), "model": ("recognition", "mixture"),
            "method": ("auto", "exact", "chib", "ais", "importance", "elbo")}
KEYS = (*_CHOICES, *_PRIOR_TYPES, *_MODEL_TYPES, "goal", "goals", "action_probs")


class _Candidate:
    """Errors that name the file, the candidate and the key."""

    def __init__(self, path: Path, name: str, table: dict):
        self.path, self.name, self.table = path, name, table

    def fail(self, key: str | None, problem: str) -> ModelError:
        where = f"key {key!r} of " if key else ""
        return ModelError(f"{self.path}: {where}candidate {self.name!r}: {problem}")

    def value(self, key: str, default=None):
        if key not in self.table:
            return default
        v = self.table[key]
        if key in _CHOICES:
            if v not in _CHOICES[key]:
                raise self.fail(key, f"is {v!r}; choose one of {', '.join(_CHOICES[key])}")
            return v
        if key in _PRIOR_TYPES or key in _MODEL_TYPES:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail(key, f"is {v!r}, not a number")
            try:
                return {**_PRIOR_TYPES, **_MODEL_TYPES}[key](repr(v))
            except argparse.ArgumentTypeError as exc:
                raise self.fail(key, str(exc)) from None
        return self._text(key, v)

    def _text(self, key: str, v):
        """goal "R,C" or [R, C] or a state; goals a list of those; action_probs numbers."""
        def one(g):
            if isinstance(g, list) and len(g) == 2 and all(type(x) is int for x in g):
                return f"{g[0]},{g[1]}"
            if type(g) is int or isinstance(g, str):
                return str(g)
            raise self.fail(key, f"has {g!r}; give 'row,col', [row, col] or a state index")
        if key == "goal":
            return one(v)
        if key == "goals":
            if not isinstance(v, list) or not v:
                raise self.fail(key, f"is {v!r}, not a non-empty list of goals")
            return ";".join(one(g) for g in v)
        if not isinstance(v, list) or not all(type(x) in (int, float) for x in v):
            raise self.fail(key, f"is {v!r}, not a list of numbers (one per action)")
        return [float(x) for x in v]


def _prior(c: _Candidate, env):
    kind = c.value("prior", "uniform")
    if kind == "dirichlet":
        from models.priors import Dirichlet

        extra = sorted(k for k in ("beta", "goal", "goals", "solver", "action_probs", "regions",
                                   "epsilon") if k in c.table)
        if extra:
            raise c.fail(extra[0], "does not apply to prior 'dirichlet' (only alpha does)")
        return Dirichlet(c.value("alpha", 1.0))
    args = SimpleNamespace(prior=kind, cv=None, folds=None,
                           **{k: c.value(k) for k in ("beta", "solver", "action_probs", "goal",
                                                      "goals", "regions", "epsilon", "alpha")})
    try:
        priors.check_prior_options(args)
        return priors.prior_factory(args, env)(args.beta)
    except (UsageError, ModelError) as exc:
        text = str(exc).replace("--action-probs", "action_probs").replace("--", "")
        raise c.fail(None, f"prior {kind!r}: {text}") from None


def _model(c: _Candidate, base):
    """The data file's model, with the candidate's observation, slip and kind."""
    from models import GridWorld, MixturePolicy, PolicyRecognition
    from models.environments import environment_from_description

    if not isinstance(base, PolicyRecognition):
        if any(k in c.table for k in ("obs", "p_correct", "sigma", "slip", "model")):
            raise c.fail(None, f"the data's model is a {type(base).__name__}; obs, slip and "
                         f"model apply to a PolicyRecognition model only")
        return base
    env = base.env
    if "slip" in c.table:
        if not isinstance(env, GridWorld):
            raise c.fail("slip", "applies to grid worlds only")
        env = environment_from_description({**env.describe(), "slip": c.value("slip")})
    obs = base.observation
    if any(k in c.table for k in ("obs", "p_correct", "sigma")) or env is not base.env:
        obs = _observation(c, base, env)
    if c.value("model", "recognition") == "mixture":
        return MixturePolicy(env, obs, c.value("policies", 2))
    if "policies" in c.table:
        raise c.fail("policies", "applies with model = 'mixture' only")
    if obs is base.observation and env is base.env:
        return base
    return PolicyRecognition(env, obs, base.initial)


def _observation(c: _Candidate, base, env):
    """The candidate's observation model: its obs (default the data's) with p_correct / sigma
    (default the data's) on the candidate's environment."""
    from .simulate import observation

    old = base.observation.describe()
    kind = c.value("obs", {"neighbor_noise": "neighbor"}.get(old["kind"], old["kind"]))
    if kind not in _CHOICES["obs"]:
        raise c.fail(None, f"the data's observation model is {kind!r}; give obs = 'neighbor', "
                     f"'gaussian' or 'exact' to change it or the slip")
    for key, needs in (("p_correct", "neighbor"), ("sigma", "gaussian")):
        if key in c.table and kind != needs:
            raise c.fail(key, f"applies with obs = {needs!r} only (the candidate's obs is "
                         f"{kind!r})")
    ns = SimpleNamespace(obs=kind, p_correct=c.value("p_correct", old.get("p_correct")),
                         sigma=c.value("sigma", old.get("sigma")))
    try:
        return observation(ns, env)
    except ModelError as exc:
        raise c.fail("obs", str(exc).replace("--obs", "obs")) from None


def read_candidates(path, base) -> tuple[dict, dict]:
    """(name -> (model, prior), name -> method) from the TOML file ``path`` against the data
    file's model ``base``; ModelError naming the file, the candidate and the key."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the same parser as the tomli package
        try:
            import tomli as tomllib
        except ModuleNotFoundError:
            raise ModelError("reading TOML needs Python 3.11 or later (tomllib), or the tomli "
                             "package on Python 3.10 (pip install tomli)") from None
    path = Path(path)
    text = read_bytes(path, MAX_TOML_BYTES, "candidates file")
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ModelError(f"{path} is not a TOML file: {exc}") from None
    tables = data.get("candidates")
    if not isinstance(tables, dict) or not tables:
        raise ModelError(f"{path} has no [candidates.NAME] tables; write one table per "
                         f"candidate, e.g. [candidates.smooth] with prior = \"potts\"")
    extra = sorted(set(data) - {"candidates"})
    if extra:
        raise ModelError(f"{path}: unknown top-level key {extra[0]!r} (only [candidates.NAME] "
                         f"tables)")
    cands, methods = {}, {}
    for name, table in tables.items():
        c = _Candidate(path, name, table if isinstance(table, dict) else {})
        if not isinstance(table, dict):
            raise c.fail(None, "is not a table; write [candidates.NAME] with its keys")
        unknown = sorted(set(table) - set(KEYS))
        if unknown:
            raise c.fail(unknown[0], f"is not a candidate key; the keys are "
                         f"{', '.join(sorted(KEYS))}")
        model = _model(c, base)
        cands[name] = (model, _prior(c, model.env))
        methods[name] = c.value("method", None)
    return cands, methods


def cmd_compare(args) -> int:
    """Compare the candidates of ``--candidates`` on a demonstrations file; print the table."""
    import inference
    from models import model_from_description

    con = Console(args.quiet)
    path = Path(args.demos)
    check_outputs({"--output": (args.output, (".json",)),
                   "--plot": (args.plot, (".png", ".svg", ".pdf"))},
                  inputs=(path, Path(args.candidates)))
    demos = load_demos(path)
    description = demos.meta.get("model")
    if not description:
        raise ModelError(f"{path} carries no model description (meta['model']); write it with "
                         f"`{PROG} simulate`")
    base = model_from_description(description)
    base.check(demos)
    cands, methods = read_candidates(args.candidates, base)
    method = {n: m or args.method for n, m in methods.items()}
    if args.folds is not None and args.folds > len(demos):
        raise ModelError(f"--folds {args.folds} is more than the {len(demos)} trajectories")
    con.say(f"{path}: {len(demos)} trajectories; {len(cands)} candidates from "
            f"{args.candidates}; evidence by {args.method}...")
    result = inference.compare(cands, demos, method=method, seed=args.seed, folds=args.folds,
                               progress=not args.quiet)
    print(result.table(), flush=True)
    if args.output:
        result.save(args.output)
        con.say(wrote(args.output))
    if args.plot:
        result.plot().savefig(args.plot, dpi=120)
        con.say(wrote(args.plot))
    return 0


def add_compare_parser(sub, common) -> argparse.ArgumentParser:
    """The ``compare`` subcommand's parser."""
    p = sub.add_parser("compare", parents=[common], help="compare models by their evidence",
                       description="Bayesian model comparison: the log evidence of each "
                       "candidate (the policy integrated out), log Bayes factors and posterior "
                       "model probabilities (uniform model prior).", epilog=__doc__.split(
                           "\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("demos", help="demonstrations file (.npz or .csv) with its model")
    p.add_argument("--candidates", required=True, metavar="FILE.toml",
                   help="the candidates: one [candidates.NAME] table each")
    p.add_argument("--method", choices=_CHOICES["method"], default="auto",
                   help="evidence method of candidates that name none (default auto)")
    p.add_argument("--folds", type=bounded_int(2, 1000),
                   help="also the Bayesian held-out predictive over K folds of trajectories")
    p.add_argument("--seed", type=seed, default=0, help="seed of the estimators (default 0)")
    p.add_argument("--output", help="write the comparison as JSON here (.json)")
    p.add_argument("--plot", help="draw the log Bayes factors and probabilities here")
    p.set_defaults(func=cmd_compare, check=None, parser=p)
    return p
