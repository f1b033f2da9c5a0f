"""The Pyro programs of the composed variants, written on the original variables.

Each program declares the network itself (modes, states, actions and observations as
enumerated or observed sites inside ``pyro.markov``), not its product chain: it is the
independent reference that the fast engine is checked against (``check_consistency``, the
tests). Optional *tilts* add log potentials on the product chain's states (``initial_tilt``
(H,), ``transition_tilt`` (H, H)); at zero they leave the model unchanged and their gradients
are the chain's expected counts (the TraceEnum E-step).
"""

from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import Tensor

from pgm.checks import integer

from ..demonstrations import Demonstrations
from ..sites import ENUM, Trajectories, logits_or_fixed, observe

__all__ = ["ModeProgram", "simulation_args"]


def simulation_args(n_trajectories, length) -> None:
    """ModelError unless both are positive integers."""
    integer(n_trajectories, "n_trajectories", 1)
    integer(length, "length", 1)


class ModeProgram:
    """The Pyro program of a mode chain (:class:`~models.variants.product.ModeChain`)."""

    def pyro_model(self, demos: Demonstrations, policy, *, initial_tilt: Tensor | None = None,
                   transition_tilt: Tensor | None = None) -> None:
        """Sites: the expert ``k`` (a mixture: drawn once) or the modes ``m_t`` (switching),
        states ``s_t``, actions ``a_t`` for t < T_b - 1 (all enumerated) and observations
        ``y_t`` (masked where missing). ``a_t ~ pi_{m_t}[s_t]``, ``s_{t+1} ~ T[a_t, s_t]``,
        ``m_{t+1} ~ Z[m_t]``; past a trajectory's length everything stays put with
        probability one. Tilts are on the product states ``h = m S + s``."""
        self.check(demos)
        probs = self.action_table(policy)
        data = Trajectories.of(demos, self.observation)
        S, A, M = self.n_states, self.n_actions, self.n_policies
        log_pi, log_t = probs.log(), self.env.transitions.log()
        stay_s, stay_m = (torch.eye(n, dtype=torch.float64).log() for n in (S, M))
        fixed = torch.nn.functional.one_hot(torch.tensor(0), A).double().log()
        log_z = self.switch.log()
        with data.plate:
            first = "k" if self.persistent else "m_0"
            m = pyro.sample(first, dist.Categorical(logits=self.start.log()), infer=ENUM)
            s = pyro.sample("s_0", dist.Categorical(logits=self.base.initial.log()), infer=ENUM)
            if initial_tilt is not None:
                pyro.factor("tilt_s_0", initial_tilt[m * S + s])
            observe("y_0", self.observation.distribution(s), data.y[0], data.observed[0])
            for t in pyro.markov(range(1, data.T)):
                step = data.step(t)
                a = pyro.sample(f"a_{t - 1}", dist.Categorical(
                    logits=logits_or_fixed(step, log_pi[m, s], fixed)), infer=ENUM)
                s_next = pyro.sample(f"s_{t}", dist.Categorical(
                    logits=logits_or_fixed(step, log_t[a, s], stay_s[s])), infer=ENUM)
                m_next = m if self.persistent else pyro.sample(f"m_{t}", dist.Categorical(
                    logits=logits_or_fixed(step, log_z[m], stay_m[m])), infer=ENUM)
                if transition_tilt is not None:
                    pyro.factor(f"tilt_s_{t}",
                                transition_tilt[m * S + s, m_next * S + s_next] * data.valid[t])
                observe(f"y_{t}", self.observation.distribution(s_next), data.y[t],
                        data.observed[t])
                s, m = s_next, m_next
