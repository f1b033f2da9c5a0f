"""The generative (normalised) density of the regions priors, ``p(pi) = sum_{z, c} p(z, c, pi)``.

``log_prob`` of :class:`~models.priors.Regions` is the *profile* ``max_{z, c} log p(pi, z, c)``
(what MAP-EM maximises, unnormalised); the evidence needs the marginal of the generative story
instead. Given the partition ``z``, the region actions ``c_k ~ Uniform{0..A-1}`` integrate out
per region in closed form,

    p(pi | z) = prod_{k used} (1/A) sum_c exp(n_kc log(1 - eps + eps/A) + (m_k - n_kc) log(eps/A)),

(``n_kc`` states of region k taking action c, ``m_k`` its size; an empty region contributes 1),
and ``z`` is summed over the enumerated partitions with its normalised prior: for
:class:`Regions` the labels are Potts on K labels, a partition into m blocks standing for
``K! / (K - m)!`` labelings; for :class:`RegionsCRP` the partition's own weight
``exp(Potts) CRP(z)``, normalised over all partitions. Exact; it needs the partitions to be
enumerable (:attr:`max_enumeration`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.special import gammaln, logsumexp
from torch import Tensor

from pgm.errors import ModelError

from ..normalisers import LogNormaliser
from .helpers import _CHUNK

__all__ = ["RegionMarginal"]


class RegionMarginal:
    """Mixin of :class:`~models.priors.Regions`: the normalised generative density."""

    #: Whether partition labels are exchangeable copies of K labels (Regions: True, each
    #: partition into m blocks counts K!/(K-m)! labelings) or the partition itself (CRP).
    labelled_partitions: bool = True

    def _log_pz_normalised(self, S: int):
        """(enumeration, normalised log p(partition) (Nz,)) or ModelError."""
        enum = self._enumeration(S)
        if enum is None:
            raise ModelError(f"the {type(self).__name__} marginal sums over every partition of "
                             f"the {S} states, more than max_enumeration = "
                             f"{self.max_enumeration}; its normalised density is available on "
                             f"small problems only")
        Z, log_pz, _ = enum
        weight = np.asarray(log_pz, dtype=np.float64)
        if self.labelled_partitions:
            K = self._n_labels(S)
            m = Z.max(1) + 1  # blocks used
            weight = weight + gammaln(K + 1) - gammaln(K - m + 1)
        return enum, weight - logsumexp(weight)

    def normaliser(self, n_states: int, n_actions: int) -> LogNormaliser:
        """The log normaliser of the label prior (exact by enumerating partitions)."""
        enum = self._enumeration(n_states)
        if enum is None:
            raise ModelError(f"{type(self).__name__}: too many partitions of {n_states} states "
                             f"to normalise the label prior exactly")
        Z, log_pz, _ = enum
        weight = np.asarray(log_pz, dtype=np.float64)
        if self.labelled_partitions:
            K, m = self._n_labels(n_states), Z.max(1) + 1
            weight = weight + gammaln(K + 1) - gammaln(K - m + 1)
        return LogNormaliser(float(logsumexp(weight)))

    def log_marginal_many(self, policies: Tensor, n_actions: int) -> Tensor:
        """(N,) normalised ``log p(pi) = log sum_{z, c} p(z) p(c) p(pi | z, c)`` of (N, S)
        policies (module docstring)."""
        P = torch.as_tensor(policies)
        if P.dim() != 2 or P.shape[0] == 0:
            raise ModelError(f"policies must be a non-empty (N, S) integer tensor, got shape "
                             f"{tuple(P.shape)}")
        self._check_policy(P.reshape(-1), n_actions, "policies")
        S, A = P.shape[1], n_actions
        (_, _, onehot_z), log_pz = self._log_pz_normalised(S)
        K = onehot_z.shape[-1]
        lh = math.log(1 - self.epsilon + self.epsilon / A)
        ll = math.log(self.epsilon / A) if self.epsilon > 0 else -math.inf
        size = onehot_z.sum(1)  # (Nz, K)
        step = max(1, _CHUNK // (len(log_pz) * K * A))
        out = []
        for i in range(0, len(P), step):
            onehot_p = torch.nn.functional.one_hot(P[i:i + step].long(), A).double()
            n = torch.einsum("zsk,nsa->nzka", onehot_z, onehot_p)  # (N, Nz, K, A)
            miss = size[None, :, :, None] - n
            term = n * lh + torch.where(miss > 0, miss * ll, torch.zeros_like(miss))
            block = torch.logsumexp(term, -1) - math.log(A)  # (N, Nz, K)
            block = torch.where(size[None] > 0, block, torch.zeros_like(block))
            out.append(torch.logsumexp(block.sum(-1) + torch.from_numpy(log_pz)[None], -1))
        return torch.cat(out)
