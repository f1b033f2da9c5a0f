"""Benchmarks of the posterior samplers (``python -m bench.samplers``; one thread).

1. **Sweep cost on W1** (20x20 GridWorld, slip 0.1, NeighborNoise 0.8, 50 trajectories x 100
   steps, a random deterministic policy): one collapsed-Gibbs sweep (400 conditionals, Uniform
   and Potts priors), one data-augmentation sweep, one blocked-Gibbs sweep (Dirichlet(1)),
   each against one E-step (``model.statistics``, what EM runs) on the same problem; medians
   of wall-clock and of this thread's CPU time (the CPU-time ratio is the one that holds on a
   shared, loaded machine).
2. **Mixing, collapsed versus data augmentation** (3x3 grid, 4 trajectories x 10 steps,
   Uniform and Potts(1) priors, 4 chains x 2000 draws): max R-hat and min bulk ESS over the
   action indicators, ESS of the log-likelihood trace, seconds: the numbers that pick
   ``method="auto"``.
3. **Effective samples per second against Pyro NUTS** on one small Dirichlet model (2 states,
   2 actions, 2 trajectories x 4 steps): min ESS over the entries of pi per second of
   sampling (warm-up included), blocked Gibbs versus NUTS on the same program.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import inference  # noqa: E402
import models  # noqa: E402
from inference.samplers import chains, reference, sweep  # noqa: E402
from models.priors import Dirichlet, Potts, Uniform  # noqa: E402


def _median(fn, repeat: int) -> tuple[float, float]:
    """(median wall-clock seconds, median CPU seconds of this thread) of ``fn()``."""
    fn()  # warm-up (compilation, caches)
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - t)
    return statistics.median(wall), statistics.median(cpu)


def w1(seed: int = 0):
    env = models.GridWorld(20, 20, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    policy = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(seed))
    return env, model, policy, model.simulate(policy, 50, 100, seed=seed)


def sweep_costs(repeat: int) -> list[tuple[str, tuple[float, float]]]:
    env, model, policy, demos = w1()
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    order = torch.arange(env.n_states)
    rows = [("E-step (model.statistics)", _median(lambda: model.statistics(demos, policy),
                                                   repeat))]
    for name, prior in (("Uniform", Uniform()), ("Potts(1)", Potts(env.neighbors, 1.0))):
        state = {"p": policy.clone()}

        def one(prior=prior, state=state):
            state["p"] = sweep(model, demos, prior, state["p"], order, gen)

        rows.append((f"collapsed sweep, {name}", _median(one, repeat)))
    aug = chains.Augmented(model, demos, Uniform(), policy, gen, rng)
    rows.append(("data-augmentation sweep, Uniform", _median(aug.step, repeat)))
    table = torch.full((env.n_states, 4), 0.25, dtype=torch.float64)
    blocked = chains.Blocked(model, demos, torch.ones(env.n_states, 4, dtype=torch.float64),
                             table, gen, rng)
    rows.append(("blocked Gibbs sweep, Dirichlet(1)", _median(blocked.step, repeat)))
    return rows


def mixing(n_samples: int) -> list[tuple]:
    env = models.GridWorld(3, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    truth = torch.randint(0, 4, (9,), generator=torch.Generator().manual_seed(2))
    demos = model.simulate(truth, 4, 10, seed=3)
    out = []
    for name, prior in (("Uniform", Uniform()), ("Potts(1)", Potts(env.neighbors, 1.0))):
        exact = inference.brute_force(model, demos, prior,
                                      max_policies=4**9).action_marginals
        for method in ("collapsed", "augmented"):
            s = inference.sample_posterior(model, demos, prior, n_samples=n_samples,
                                           n_chains=4, seed=0, method=method)
            d = s.summary()
            err = float((s.action_marginals - exact).abs().max())
            out.append((name, method, d["max_rhat"], d["min_ess"], d["ess_log_likelihood"],
                        err, s.seconds))
    return out


def ess_per_second(n_nuts: int) -> list[tuple]:
    g = torch.Generator().manual_seed(2)
    T = torch.rand(2, 2, 2, generator=g, dtype=torch.float64) + 0.05
    T[0, :, 0] += 2.0
    T[1, :, 1:] += 1.0
    T /= T.sum(-1, keepdim=True)
    obs = torch.rand(2, 3, generator=g, dtype=torch.float64) + 0.1
    obs[torch.arange(2), torch.arange(2)] += 1.5
    env = models.Environment(T)
    model = models.PolicyRecognition(env, models.TabularObservation(obs / obs.sum(-1,
                                                                                keepdim=True)))
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.4, 0.6]], dtype=torch.float64), 2, 4,
                           seed=2)
    prior = Dirichlet(torch.tensor([[1.5, 0.7], [2.0, 1.0]], dtype=torch.float64))
    rows = []
    gibbs = inference.sample_posterior(model, demos, prior, n_samples=4000, n_chains=2, seed=0,
                                       warmup=500)
    nuts = reference.nuts(model, demos, prior, n_samples=n_nuts, warmup=n_nuts, n_chains=2)
    for s in (gibbs, nuts):
        e = float(np.nanmin(s.ess().numpy()))
        rows.append((s.method, s.n_chains * s.n_samples, e, s.seconds, e / s.seconds))
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--draws", type=int, default=2000, help="mixing study draws per chain")
    parser.add_argument("--nuts", type=int, default=300, help="NUTS draws (and warm-up) per chain")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = sweep_costs(args.repeat)
    (base, base_cpu) = rows[0][1]
    print("## W1 sweep cost (20x20, 50 x 100), median seconds; ratio to one E-step\n")
    print("| case | seconds | / E-step | CPU seconds | / E-step (CPU) |\n|---|---|---|---|---|")
    for name, (sec, cpu) in rows:
        print(f"| {name} | {sec:.4f} | {sec / base:.2f}x | {cpu:.4f} | {cpu / base_cpu:.2f}x |")
    print("\n## Mixing on 3x3 (4 x 10 steps), 4 chains x", args.draws, "draws\n")
    print("| prior | method | max R-hat | min ESS (indicators) | ESS (log-lik) | "
          "max abs err vs exact | seconds |\n|---|---|---|---|---|---|---|")
    for prior, method, r, e, el, err, sec in mixing(args.draws):
        print(f"| {prior} | {method} | {r:.3f} | {e:.0f} | {el:.0f} | {err:.4f} | {sec:.1f} |")
    print("\n## ESS per second against Pyro NUTS (2 states, 2 actions, 2 x 4 steps)\n")
    print("| sampler | draws | min ESS | seconds | ESS / s |\n|---|---|---|---|---|")
    speed = ess_per_second(args.nuts)
    for method, n, e, sec, rate in speed:
        print(f"| {method} | {n} | {e:.0f} | {sec:.2f} | {rate:.1f} |")
    print(f"\nratio (Gibbs / NUTS ESS per second): {speed[0][4] / speed[1][4]:.0f}x")


if __name__ == "__main__":
    main()
