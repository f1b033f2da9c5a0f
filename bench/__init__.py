"""Benchmarks of the exact chain engine (:mod:`pgm.chain`) against its peers.

Peers: hmmlearn's scaled forward-backward (C++), Pyro's TraceEnum_ELBO on the same model
(:mod:`pgm.enum`), a dense-matmul roofline of the engine's per-step shapes and, with the
``bench-peers`` extra, dynamax (jax) and pomegranate (torch). Estimator workloads (S*) time an
estimator against a reference (:mod:`bench.estimators`).

Run ``python -m bench`` (see ``bench/README.md``); each workload runs in a fresh subprocess
(:mod:`bench._worker`) so that its peak memory is its own. This package imports nothing heavy
at import time: the worker sets the thread count before torch and numpy load.
"""

#: Workload names in run order; the functions are in ``bench.workloads.WORKLOAD_FUNCTIONS``.
WORKLOADS = ("W1", "W2", "W3", "W4", "W5", "W6", "S1", "G1", "C1")

#: Sections for the second stage's estimators, each a module run as ``python -m bench.<name>``
#: printing Markdown: name -> (title, its arguments, its ``--quick`` smoke version's).
SECTIONS = {
    "variants": ("composed variants: the fast E-step against the same model's TraceEnum E-step",
                 (), ("--repeat", "1", "--only", "mixture")),
    "samplers": ("posterior samplers: sweep costs, mixing, effective samples per second",
                 (), ("--repeat", "1", "--draws", "200", "--nuts", "30")),
    # W1 itself (20x20, 50 x 100) is out of reach for the estimators at their defaults (Chib's
    # 4 x 300 sweeps take hours there): the section runs a 3x3 world, 4 x 10 steps
    "evidence": ("evidence estimators: seconds and error against a long reference run",
                 ("--side", "3", "--trajectories", "4", "--length", "10"),
                 ("--side", "3", "--trajectories", "2", "--length", "6", "--priors",
                  "uniform")),
}

TITLES = {
    "W1": "paper scale: 20x20 GridWorld, 50 trajectories x 100 steps (E-step and EM)",
    "W2": "long: S = 100 (10x10 GridWorld), one trajectory of 100000 steps",
    "W3": "large sparse: 100x100 GridWorld (S = 10000), 100 trajectories x 1000 steps",
    "W4": "dense: random dense chains, S = 256 and 1024, 64 trajectories x 1000 steps",
    "W5": "enumeration: S = 100 (10x10 GridWorld), one trajectory of 1000 steps vs TraceEnum",
    "W6": "peers at S = 2500: 50x50 GridWorld, 10 trajectories x 1000 steps (log-likelihood)",
    "S1": "sampling: posterior paths (pgm.sample_paths) against the exact marginals",
    "G1": "GPU: the torch and scan backends on CUDA against numba on the CPU (W2, W4 S = 256)",
    "C1": "first call: pgm demo on the kernels compiled at setup against an empty numba cache",
}
