"""A summary plot of posterior action marginals per state (for ``pgm sample``)."""

from __future__ import annotations

import numpy as np
import torch

from pgm.errors import ModelError

__all__ = ["plot_action_marginals"]

#: Arrow offsets (dx, dy) of GridWorld actions by name.
_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0), "stay": (0, 0)}


def plot_action_marginals(marginals, env=None, ax=None, title: str = "P(action | data)"):
    """Draw (S, A) action marginals (``samples.action_marginals``; rows are distributions).

    On a GridWorld (``env`` with ``height``, ``width`` and ``action_names``) each cell gets one
    arrow per action, its length and opacity the action's probability (``stay`` as a dot);
    otherwise a states x actions heat map. Returns the matplotlib Axes.
    """
    import matplotlib.pyplot as plt

    p = torch.as_tensor(marginals, dtype=torch.float64).numpy()
    if p.ndim != 2 or (p < -1e-9).any() or not np.allclose(p.sum(-1), 1, atol=1e-6):
        raise ModelError(f"marginals must be an (S, A) table of distributions, got shape "
                         f"{p.shape}")
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5) if env is not None else (4, max(2, p.shape[0] / 4)))
    names = getattr(env, "action_names", None)
    if env is None or not hasattr(env, "height") or names is None or \
            not set(names) <= set(_ARROWS):
        image = ax.imshow(p, aspect="auto", cmap="viridis", vmin=0, vmax=1)
        ax.set(xlabel="action", ylabel="state", title=title,
               xticks=range(p.shape[1]), xticklabels=names or range(p.shape[1]))
        ax.figure.colorbar(image, ax=ax)
        return ax
    for s in range(env.n_states):
        r, c = env.cell_of(s)
        for a, name in enumerate(names):
            dx, dy = _ARROWS[name]
            if (dx, dy) == (0, 0):
                ax.plot(c, r, "o", color="C0", alpha=float(p[s, a]), ms=8 * p[s, a] + 1)
            elif p[s, a] > 0.01:
                ax.arrow(c, r, 0.45 * dx * p[s, a], 0.45 * dy * p[s, a], width=0.03 * p[s, a],
                         head_width=0.2 * p[s, a], head_length=0.15 * p[s, a],
                         length_includes_head=True, color="C0",
                         alpha=float(min(1.0, 0.2 + p[s, a])))
    for r, c in getattr(env, "walls", ()):
        ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, color="black"))
    ax.set(xlim=(-0.5, env.width - 0.5), ylim=(env.height - 0.5, -0.5), aspect="equal",
           xticks=range(env.width), yticks=range(env.height), title=title)
    return ax
