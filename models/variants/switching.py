"""A switching policy: a hidden Markov mode selects which of M policies acts.

    m_1 ~ start,  s_1 ~ p1,  a_t ~ pi_{m_t}[s_t],  s_{t+1} ~ T[a_t, s_t, :],
    m_{t+1} ~ switch[m_t, :],  y_t ~ p(y | s_t)

Timing: the mode at step t drives ``s_t -> s_{t+1}`` (it picks ``a_t``); the switch to
``m_{t+1}`` happens after the move and independently of it. A
:class:`~models.variants.product.ModeChain` on (mode, state). EM learns the switch matrix
(``switch[m] ∝`` expected ``m -> m'`` changes) and the first-mode distribution unless fixed.
"""

from __future__ import annotations

import torch

from ..protocol import Statistics
from ..registry import register
from .product import ModeChain, parts_from_description, share_evidence

__all__ = ["SwitchingPolicy", "STAY"]

#: Probability of keeping the mode in the switch matrix EM starts from when it is learned.
STAY = 0.9


@register("model", "switching")
class SwitchingPolicy(ModeChain):
    """M policies selected by a Markov mode (module docstring).

    Args:
        env, observation: as for :class:`~models.PolicyRecognition`.
        n_modes: M >= 2.
        switch: (M, M) rows ``p(m_{t+1} | m_t)``; None: learned by EM, starting from
            ``STAY`` = 0.9 on the diagonal and the rest spread evenly.
        initial: (S,) first-state probabilities (default uniform).
        start: (M,) first-mode probabilities; None: uniform, learned by EM.
        learn_switch, learn_start: whether EM re-estimates them (default: when not given).
    """

    def __init__(self, env, observation, n_modes: int, switch=None, initial=None, *, start=None,
                 learn_switch: bool | None = None, learn_start: bool | None = None):
        M = self._setup(env, observation, n_modes, initial)
        sticky = torch.full((M, M), (1 - STAY) / (M - 1), dtype=torch.float64)
        self._set_modes(start, sticky.fill_diagonal_(STAY) if switch is None else switch)
        self.learn_switch = switch is None if learn_switch is None else bool(learn_switch)
        self.learn_start = start is None if learn_start is None else bool(learn_start)

    def refit(self, stats: Statistics, *, learn_initial: bool = False) -> SwitchingPolicy:
        """Switch rows ``∝`` expected mode changes, the first-mode distribution ``∝`` expected
        first modes (each if learned; rows without counts are kept) and the initial
        distribution (if ``learn_initial``); ``self`` when nothing is learned."""
        if not (self.learn_switch or self.learn_start or learn_initial):
            return self
        switch, start = self.switch, self.start
        if self.learn_switch:
            z = stats.counts["switches"]
            total = z.sum(-1, keepdim=True)
            switch = torch.where(total > 0, z / total.clamp(min=1e-300), switch)
        if self.learn_start:
            n = stats.counts["modes"]
            start = n / n.sum()
        model = SwitchingPolicy(self.env, self.observation, self.n_policies, switch,
                                self.refit_parts(stats, learn_initial), start=start,
                                learn_switch=self.learn_switch, learn_start=self.learn_start)
        return share_evidence(model, self)

    def describe(self) -> dict:
        return {"kind": "switching", **self.parts_description(), "n_modes": self.n_policies,
                "switch": self.switch.tolist(), "start": self.start.tolist(),
                "learn_switch": self.learn_switch, "learn_start": self.learn_start}

    @classmethod
    def from_description(cls, description: dict) -> SwitchingPolicy:
        env, obs = parts_from_description(description)
        return cls(env, obs, description.get("n_modes"), description.get("switch"),
                   description.get("initial"), start=description.get("start"),
                   learn_switch=description.get("learn_switch"),
                   learn_start=description.get("learn_start"))

    def __repr__(self) -> str:
        return (f"SwitchingPolicy({self.env!r}, {type(self.observation).__name__}, "
                f"M={self.n_policies})")
