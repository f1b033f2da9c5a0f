"""The parallel-scan backend: the scaled recursions as associative scans over log-matrices.

With M_t[i, j] = log P_t[i, j] + log e_{t+1}[j] (shifted potentials) the forward messages are
the prefix products log alpha_t = v_0 (x) M_0 (x) ... (x) M_{t-1} and the backward ones the
suffix products log beta_t = M_t (x) ... (x) M_{L-2} (x) 0, where ``(x)`` is the log-space
matrix product (A (x) B)[i, j] = logsumexp_k A[i, k] + B[k, j]. An odd-even (Blelloch-style)
scan takes O(T S^3) work in O(log T) rounds of batched products, so on P parallel units a
pass costs O(T S^3 / P + S^3 log T): it pays for long T with small S on a GPU. The products
are exact log-sum-exps, so structural zeros (-inf entries) stay -inf and never become NaN;
steps past a trajectory's length are the log identity (0 on the diagonal, -inf elsewhere).
The results are the scaled quantities of :mod:`pgm.backends` (c_t = exp(Z_t - Z_{t-1}) with
Z_t = logsumexp log alpha_t), so the underflow checks and the log-space fallback apply as
for the sequential backends.
"""

from __future__ import annotations

import torch
from torch import Tensor

from . import register

__all__ = ["ScanBackend", "log_matmul", "log_scan"]

#: the largest number of (S, S, S) terms one batched product holds at once
_CHUNK_TERMS = 1 << 22


def log_matmul(a: Tensor, b: Tensor) -> Tensor:
    """(..., S, S) log-space products logsumexp_k a[..., i, k] + b[..., k, j], by chunks of
    the leading axis so that at most ~4M terms are held (-inf rows and columns stay -inf)."""
    lead = a.shape[:-2]
    S = a.shape[-1]
    a, b = a.reshape(-1, S, S), b.reshape(-1, S, S)
    step = max(1, _CHUNK_TERMS // (S ** 3))
    out = [torch.logsumexp(a[i:i + step, :, :, None] + b[i:i + step, None, :, :], dim=-2)
           for i in range(0, len(a), step)]
    return torch.cat(out).reshape(*lead, S, S)


def log_scan(elems: Tensor, reverse: bool = False) -> Tensor:
    """Inclusive scan of (B, N, S, S) log-matrices along N under :func:`log_matmul`:
    out[:, n] = elems[:, 0] (x) ... (x) elems[:, n] (``reverse``: elems[:, n] (x) ... (x)
    elems[:, N - 1])."""
    if reverse:
        return _scan(elems.flip(1), lambda x, y: log_matmul(y, x)).flip(1)
    return _scan(elems, log_matmul)


def _scan(elems: Tensor, op) -> Tensor:
    """Odd-even associative scan along axis 1 (O(N) applications of ``op``)."""
    n = elems.shape[1]
    if n < 2:
        return elems
    odd = _scan(op(elems[:, 0:n - 1:2], elems[:, 1::2]), op)  # prefixes ending at 1, 3, 5...
    even = op(odd[:, :(n - 1) // 2], elems[:, 2::2])  # prefixes ending at 2, 4, ...
    out = torch.empty_like(elems)
    out[:, 0] = elems[:, 0]
    out[:, 1::2] = odd
    out[:, 2::2] = even
    return out


def _moves(chain) -> Tensor:
    """(B, T - 1, S, S) M_t = log P_t - shift + log e_{t+1} - shift; identity past the length."""
    B, T, S = chain.shape
    steps = chain.log_trans.log_steps(B, T) - chain.trans.step_shift(T)[..., None, None]
    ahead = (chain.log_obs[:, 1:] - chain.emis_shift[:, 1:, None])[:, :, None, :]
    moves = steps + ahead
    eye = torch.full((S, S), float("-inf"), dtype=moves.dtype, device=moves.device)
    eye.fill_diagonal_(0.0)
    return torch.where(chain.mask[:, 1:, None, None], moves, eye)


class ScanBackend:
    """Associative scans (``backend="scan"``; module docstring)."""

    name = "scan"
    @staticmethod
    def evidence(like):
        return None  # sparse evidence is expanded to the dense array

    @staticmethod
    def supports(trans, like) -> str | None:
        return None

    @staticmethod
    def forward(chain, store: bool = True) -> tuple[Tensor, Tensor]:
        B, T, S = chain.shape
        first = (chain.log_init - chain.init_shift[:, None] + chain.log_obs[:, 0]
                 - chain.emis_shift[:, :1])
        if T == 1:
            log_alpha = first[:, None]
        else:
            elems = torch.cat([first[:, None, None, :].expand(B, 1, S, S), _moves(chain)], 1)
            log_alpha = log_scan(elems)[:, :, 0, :]
        z = torch.logsumexp(log_alpha, -1)  # (B, T) log of the running normaliser
        log_c = torch.cat([z[:, :1], z[:, 1:] - z[:, :-1]], 1)
        return torch.exp(log_alpha - z[..., None]), torch.exp(log_c)

    @staticmethod
    def smooth(chain, alpha: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
        B, T, S = chain.shape
        mask = chain.mask[..., None]
        if T == 1:
            return alpha * mask, alpha.new_zeros(B, 0, S)
        suffix = log_scan(_moves(chain), reverse=True)  # (B, T - 1, S, S) from move t on
        log_beta = torch.cat([torch.logsumexp(suffix, -1), alpha.new_zeros(B, 1, S)], 1)
        z = scale.log().cumsum(-1)  # Z_t
        z_end = z.gather(1, (chain.lengths - 1)[:, None])  # Z_{L-1}
        gamma = torch.where(mask, torch.exp(alpha.log() + log_beta - (z_end - z)[..., None]),
                            0.0)
        log_e = (chain.log_obs - chain.emis_shift[..., None])[:, 1:]
        w = torch.exp(log_e + log_beta[:, 1:] - (z_end - z[:, :-1])[..., None])
        return gamma, torch.where(mask[:, 1:], w, 0.0)


register(ScanBackend())
