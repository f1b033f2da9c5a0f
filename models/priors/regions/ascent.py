"""The joint M-step of the regions priors: block-coordinate ascent of ``F(pi, z, c)``."""

from __future__ import annotations

import math

import numpy as np
import torch

import pgm.mrf as mrf
from pgm.checks import TIE_RTOL

from .helpers import _MAX_INFEASIBLE_ROUNDS, _MAX_ROUNDS, argmax_keep_np

__all__ = ["RegionAscent"]


class RegionAscent:
    """Mixin of :class:`~models.priors.Regions`: the moves of its joint M-step (see there)."""

    @staticmethod
    def _accept(new: float, old: float, changed: bool) -> bool:
        """Accept a proposal that raises F (or any change while F is still -inf)."""
        return changed and (new > old or old == -math.inf)

    def _solve(self, Q, L, pi, z, c, labels):
        """Step 1 restricted to the regions ``labels``: the Potts problem in z with unary
        ``U[s, k] = max_a Q[s, a] + log p(a | c_k)``, started from ``z`` (whose labels must lie
        in ``labels``), then the best pi given z. Returns (pi, z, F)."""
        U = (Q[:, None, :] + L[c[labels]][None]).max(-1)
        U[np.isneginf(U).all(1)] = 0.0  # F is -inf whatever z: let the coupling decide
        init = np.searchsorted(labels, z)
        zc = mrf.solve(torch.from_numpy(U), self.edges, self.weights, self.beta,
                       init=torch.from_numpy(init), method=self.solver).numpy()
        z1 = labels[zc]
        pi1 = argmax_keep_np(Q + L[c[z1]], pi)
        return pi1, z1, self._F(Q, L, pi1, z1, c)

    def _proposal(self, Q, L, pi, z, c, F, labels):
        pi1, z1, F1 = self._solve(Q, L, pi, z, c, labels)
        changed = bool((z1 != z).any() or (pi1 != pi).any())
        return (pi1, z1, c, F1) if self._accept(F1, F, changed) else None

    def _pi_z_step(self, Q, L, pi, z, c, F):
        """Step 1: jointly over (pi, z) given c, all K regions."""
        return self._proposal(Q, L, pi, z, c, F, np.arange(len(c)))

    def _open_step(self, Q, L, pi, z, c, F):
        """Step 1 with one empty region given each action that no used region has (every
        action if all are used): the best such proposal, if it raises F."""
        counts = np.bincount(z, minlength=len(c))
        empty = np.flatnonzero(counts == 0)
        if empty.size == 0:
            return None
        e = int(empty[0])
        used = np.flatnonzero(counts)
        labels = np.sort(np.append(used, e))
        actions = np.setdiff1d(np.arange(Q.shape[1]), c[used])
        best = None
        for a in actions if actions.size else np.arange(Q.shape[1]):
            c1 = c.copy()
            c1[e] = a
            pi1, z1, F1 = self._solve(Q, L, pi, z, c1, labels)
            if (z1 == e).any() and (best is None or F1 > best[3]):
                best = (pi1, z1, c1, F1)
        return best if best is not None and self._accept(best[3], F, True) else None

    def _c_step(self, Q, L, pi, z, c, F):
        """Step 2: given z, jointly over (pi, c): per region the best action
        ``argmax_c sum_{s: z_s = k} max_a Q[s, a] + log p(a | c)`` (the majority action when pi
        is fixed, as in :meth:`start`), keeping the current one on ties; then the best pi."""
        V = (Q[:, None, :] + L[None]).max(-1)  # (S, A) over the region action
        M = np.zeros((len(c), Q.shape[1]))
        np.add.at(M, z, V)
        top = M.max(1)
        rows = np.arange(len(c))
        slack = np.where(np.isfinite(top), TIE_RTOL * (1 + np.abs(top)), 0.0)
        keep = (M[rows, c] >= top - slack) | (M[rows, c] == top)
        c1 = np.where(keep, c, M.argmax(1))
        pi1 = argmax_keep_np(Q + L[c1[z]], pi)
        if not ((c1 != c).any() or (pi1 != pi).any()):
            return None
        F1 = self._F(Q, L, pi1, z, c1)
        return (pi1, z, c1, F1) if self._accept(F1, F, True) else None

    def _profile_step(self, Q, L, pi, z, c, F):
        """Step 3: the best latent state for the current policy."""
        z1, c1 = self._start_np(pi, Q.shape[1])
        F1 = self._F(Q, L, pi, z1, c1)
        changed = bool((z1 != z).any() or (c1 != c).any())
        return (pi, z1, c1, F1) if changed and F1 > F else None

    def _moves(self):
        return (self._pi_z_step, self._c_step, self._open_step)

    def _ascend(self, Q, L, pi, z, c, profile: bool):
        """Block-coordinate ascent until no block raises F; returns (pi, z, c, F)."""
        F = self._F(Q, L, pi, z, c)
        infeasible = 0
        for _ in range(_MAX_ROUNDS):
            moved = False
            for move in self._moves():
                out = move(Q, L, pi, z, c, F)
                if out is not None:
                    pi, z, c, F = out
                    moved = True
            if F == -math.inf:
                infeasible += 1
                if infeasible > _MAX_INFEASIBLE_ROUNDS:
                    break
            if moved:
                continue
            if profile:
                out = self._profile_step(Q, L, pi, z, c, F)
                if out is not None:
                    pi, z, c, F = out
                    continue
            break
        return pi, z, c, F

