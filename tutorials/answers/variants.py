"""Reference solutions of the exercises of tutorial 11 (declaring variants)."""

from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import Tensor

from models import MixturePolicy, PolicyRecognition, SwitchingPolicy

__all__ = ["expected_switches", "figure_3_1_program", "responsibilities"]

ENUM = {"enumerate": "parallel"}


def responsibilities(model: MixturePolicy, demos, policy: Tensor) -> Tensor:
    """Exercise 1: (B, K) ``p(k | y_b) = softmax_k(log w_k + log p(y_b | pi_k))``, each
    expert's likelihood from the Figure 3.1 model with that expert's policy."""
    single = PolicyRecognition(model.env, model.observation, model.initial)
    per_expert = single.score(demos, torch.as_tensor(policy)).T  # (B, K)
    return torch.softmax(per_expert + model.weights.log(), -1)


def expected_switches(model: SwitchingPolicy, demos, policy: Tensor) -> float:
    """Exercise 2: the posterior expected number of mode changes, summed over trajectories:
    the off-diagonal expected switch counts of the E-step."""
    z = model.statistics(demos, policy).counts["switches"]
    return float(z.sum() - z.diagonal().sum())


def figure_3_1_program(env, observation, initial: Tensor):
    """Exercise 3: the Figure 3.1 network as a user's program for ``models.PyroProgram``."""
    log_t, log_init = env.transitions.log(), initial.log()
    stay = torch.eye(env.n_states, dtype=torch.float64).log()

    def program(demos, policy):
        y = demos.padded()
        B, L = y.shape
        valid = torch.arange(L) < demos.lengths[:, None]
        with pyro.plate("trajectories", B, dim=-1):
            s = pyro.sample("s_0", dist.Categorical(logits=log_init), infer=ENUM)
            pyro.sample("y_0", observation.distribution(s).mask(y[:, 0] >= 0),
                        obs=y[:, 0].clamp(min=0))
            for t in pyro.markov(range(1, L)):
                a = policy.act(f"a_{t - 1}", s, mask=valid[:, t])
                s = pyro.sample(f"s_{t}", dist.Categorical(
                    logits=torch.where(valid[:, t, None], log_t[a, s], stay[s])), infer=ENUM)
                pyro.sample(f"y_{t}", observation.distribution(s).mask(y[:, t] >= 0),
                            obs=y[:, t].clamp(min=0))

    return program
