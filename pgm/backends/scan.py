"""The parallel-scan backend: the scaled recursions as associative scans over log-matrices.

With M_t[i, j] = log P_t[i, j] + log e_{t+1}[j] (shifted potentials) the forward messages are
the prefix products log alpha_t = v_0 (x) M_0 (x) ... (x) M_{t-1} and the backward ones the
suffix products log beta_t = M_t (x) ... (x) M_{L-2} (x) 0, where ``(x)`` is the log-space
matrix product (A (x) B)[i, j] = logsumexp_k A[i, k] + B[k, j]. An odd-even (Blelloch-style)
scan takes O(T S^3) work in O(log T) rounds of batched products, so on P parallel units a
pass costs O(T S^3 / P + S^3 log T): it pays for long T with small S on a GPU. The products
are exact log-sum-exps, so structural zeros (-inf entries) stay -inf and never become NaN;
steps past a trajectory's length are the log identity (0 on the diagonal, -inf elsewhere).
Every partial product is renormalised (maximum entry 0, its log scale carried apart), and
the step normalisers c_t and pairwise weights come from one local step on the scanned
messages, so round-off stays at the sequential recursions' level (not eps |log p(y)|). The
results are the scaled quantities of :mod:`pgm.backends`, so the underflow checks and the
log-space fallback apply as for the sequential backends.
"""

from __future__ import annotations

import torch
from torch import Tensor

from . import register
from .torch import TorchBackend

__all__ = ["ScanBackend", "log_matmul", "log_scan"]

#: the largest number of (S, S, S) terms one batched product holds at once
_CHUNK_TERMS = 1 << 22


def log_matmul(a: Tensor, b: Tensor) -> Tensor:
    """(..., S, S) log-space products logsumexp_k a[..., i, k] + b[..., k, j], by chunks of
    the leading axis so that at most ~4M terms are held (-inf rows and columns stay -inf)."""
    lead = a.shape[:-2]
    S = a.shape[-1]
    a, b = a.reshape(-1, S, S), b.reshape(-1, S, S)
    if len(a) == 0:
        return a.reshape(*lead, S, S)
    step = max(1, _CHUNK_TERMS // (S ** 3))
    out = [torch.logsumexp(a[i:i + step, :, :, None] + b[i:i + step, None, :, :], dim=-2)
           for i in range(0, len(a), step)]
    return torch.cat(out).reshape(*lead, S, S)


def log_scan(elems: Tensor, reverse: bool = False) -> tuple[Tensor, Tensor]:
    """Inclusive scan of (B, N, S, S) log-matrices along N under :func:`log_matmul`:
    prefix n = elems[:, 0] (x) ... (x) elems[:, n] (``reverse``: elems[:, n] (x) ... (x)
    elems[:, N - 1]), returned as (normalised (B, N, S, S) with maximum entry 0, its log scale
    (B, N)): keeping every partial product O(1) keeps its round-off relative to itself (eps
    log N) rather than to the running log-likelihood (eps |log p(y)|)."""
    zero = elems.new_zeros(elems.shape[:2])
    if reverse:
        mats, logs = _scan(elems.flip(1), zero, lambda x, y: log_matmul(y, x))
        return mats.flip(1), logs.flip(1)
    return _scan(elems, zero, log_matmul)


def _normalised(m: Tensor) -> tuple[Tensor, Tensor]:
    top = m.amax(dim=(-2, -1))
    top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
    return m - top[..., None, None], top


def _scan(elems: Tensor, logs: Tensor, op) -> tuple[Tensor, Tensor]:
    """Odd-even associative scan along axis 1 (O(N) applications of ``op``) of (matrix, log
    scale) pairs, each product renormalised."""
    n = elems.shape[1]
    if n < 2:
        return elems, logs

    def combine(j: slice, m: Tensor, lm: Tensor) -> tuple[Tensor, Tensor]:
        prod, top = _normalised(op(m, elems[:, j]))
        return prod, lm + logs[:, j] + top

    pairs = combine(slice(1, None, 2), elems[:, 0:n - 1:2], logs[:, 0:n - 1:2])
    odd, odd_logs = _scan(*pairs, op)  # prefixes ending at 1, 3, 5, ...
    k = (n - 1) // 2
    even, even_logs = combine(slice(2, None, 2), odd[:, :k], odd_logs[:, :k])
    out, out_logs = torch.empty_like(elems), torch.empty_like(logs)
    out[:, 0], out_logs[:, 0] = elems[:, 0], logs[:, 0]
    out[:, 1::2], out_logs[:, 1::2] = odd, odd_logs
    out[:, 2::2], out_logs[:, 2::2] = even, even_logs
    return out, out_logs


def _moves(chain) -> Tensor:
    """(B, T - 1, S, S) M_t = log P_t - shift + log e_{t+1} - shift; identity past the length."""
    B, T, S = chain.shape
    steps = chain.log_trans.log_steps(B, T) - chain.trans.step_shift(T)[..., None, None]
    ahead = (chain.log_obs[:, 1:] - chain.emis_shift[:, 1:, None])[:, :, None, :]
    moves = steps + ahead
    eye = torch.full((S, S), float("-inf"), dtype=moves.dtype, device=moves.device)
    eye.fill_diagonal_(0.0)
    return torch.where(chain.mask[:, 1:, None, None], moves, eye)


class ScanBackend(TorchBackend):
    """Associative scans (``backend="scan"``; module docstring); like torch's loops it runs
    every operator on any device and expands sparse evidence to the dense array."""

    name = "scan"

    @staticmethod
    def forward(chain, store: bool = True) -> tuple[Tensor, Tensor]:
        B, T, S = chain.shape
        first = (chain.log_init - chain.init_shift[:, None] + chain.log_obs[:, 0]
                 - chain.emis_shift[:, :1])
        log_c0 = torch.logsumexp(first, -1)
        if T == 1:
            return torch.exp(first - log_c0[:, None])[:, None], torch.exp(log_c0)[:, None]
        moves = _moves(chain)
        elems = torch.cat([first[:, None, None, :].expand(B, 1, S, S), moves], 1)
        rows = log_scan(elems)[0][:, :, 0, :]  # log alpha_t up to a constant per t
        log_alpha = torch.log_softmax(rows, -1)
        # c_t from one local step: log sum_j sum_i alpha_{t-1}[i] exp(M_{t-1}[i, j])
        pred = torch.logsumexp(log_alpha[:, :-1, :, None] + moves, -2)
        log_c = torch.where(chain.mask[:, 1:], torch.logsumexp(pred, -1), 0.0)
        return torch.exp(log_alpha), torch.exp(torch.cat([log_c0[:, None], log_c], 1))

    @staticmethod
    def smooth(chain, alpha: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
        B, T, S = chain.shape
        mask = chain.mask[..., None]
        if T == 1:
            return alpha * mask, alpha.new_zeros(B, 0, S)
        moves = _moves(chain)
        suffix = log_scan(moves, reverse=True)[0]  # (B, T - 1, S, S) from move t on
        # log beta_t up to a constant per t (zero from a trajectory's last step on)
        log_beta = torch.cat([torch.logsumexp(suffix, -1), alpha.new_zeros(B, 1, S)], 1)
        log_alpha = alpha.log()
        gamma = torch.where(mask, torch.softmax(log_alpha + log_beta, -1), 0.0)
        # w_t = e_t beta_t, scaled so that the pair weights alpha_{t-1} P w_t sum to one
        pred = torch.logsumexp(log_alpha[:, :-1, :, None] + moves, -2) + log_beta[:, 1:]
        log_e = (chain.log_obs - chain.emis_shift[..., None])[:, 1:]
        norm = torch.logsumexp(pred, -1, keepdim=True)
        w = torch.exp(log_e + log_beta[:, 1:] - norm)
        return gamma, torch.where(mask[:, 1:], w, 0.0)


register(ScanBackend())
