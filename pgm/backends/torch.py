"""The torch backend: the scaled recursions step by step in torch, on any device and for every
transition operator (:mod:`pgm.operators`). Each step is one operator product, an elementwise
product with the evidence and a normalisation."""

from __future__ import annotations

import torch
from torch import Tensor

from . import register

__all__ = ["TorchBackend"]


class TorchBackend:
    """Step-by-step torch loops (``backend="torch"``; see :mod:`pgm.backends`)."""

    name = "torch"
    @staticmethod
    def evidence(like):
        return None  # sparse evidence is expanded to the dense array

    @staticmethod
    def supports(trans, like) -> str | None:
        return None

    @staticmethod
    def forward(chain, store: bool = True) -> tuple[Tensor, Tensor]:
        """alpha (B, T, S) and c (B, T): alpha_t ∝ (alpha_{t-1} @ P_{t-1}) * e_t."""
        B, T, S = chain.shape
        emis, mask = chain.emis, chain.mask
        all_valid = mask.all(0).tolist()
        alpha = torch.empty_like(emis)
        scale = torch.ones(B, T, dtype=emis.dtype, device=emis.device)
        a = chain.init * emis[:, 0]
        c = a.sum(-1)
        a = a / c[:, None]
        alpha[:, 0], scale[:, 0] = a, c
        for t in range(1, T):
            new = chain.trans.left(a, t - 1) * emis[:, t]
            c = new.sum(-1)
            new = new / c[:, None]
            if not all_valid[t]:
                valid = mask[:, t]
                new = torch.where(valid[:, None], new, a)
                c = torch.where(valid, c, torch.ones_like(c))
            alpha[:, t], scale[:, t] = new, c
            a = new
        return alpha, scale

    @staticmethod
    def backward(chain, scale: Tensor) -> Tensor:
        """Scaled backward messages beta (B, T, S): beta_t = p(y_>t | s_t) / prod_{u>t} c_u.

        beta_t = P_t @ (e_{t+1} * beta_{t+1}) / c_{t+1}; beta_t = 1 for t >= length - 1.
        """
        B, T, S = chain.shape
        emis, mask = chain.emis, chain.mask
        all_valid = mask.all(0).tolist()
        beta = torch.empty_like(emis)
        b = torch.ones(B, S, dtype=emis.dtype, device=emis.device)
        beta[:, T - 1] = b
        for t in range(T - 2, -1, -1):
            new = chain.trans.right(emis[:, t + 1] * b / scale[:, t + 1, None], t)
            if not all_valid[t + 1]:
                new = torch.where(mask[:, t + 1, None], new, torch.ones_like(new))
            beta[:, t] = new
            b = new
        return beta

    @classmethod
    def smooth(cls, chain, alpha: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
        beta = cls.backward(chain, scale)
        gamma = alpha * beta * chain.mask[..., None]
        w = chain.emis * beta / scale[..., None] * chain.mask[..., None]
        return gamma, w[:, 1:]


register(TorchBackend())
