"""Policy maps: an arrow per cell for the chosen action, true and recovered side by side; maps
of action probabilities (posterior marginals, stochastic tables)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from models.environments import Environment, GridWorld
from pgm.errors import ModelError
from pgm.files import atomic_write

__all__ = ["ARROWS", "PLOT_MAX_CELLS", "check_marginals_plottable", "check_plottable",
           "plot_marginals", "plot_policies"]

#: Most grid cells (walls included) a policy map draws: two 50 x 50 panels took 25 s and 0.5 GB
#: (two 100 x 100 ones 104 s and 0.9 GB) on a 2-core machine; matplotlib draws cell by cell.
PLOT_MAX_CELLS = 2500

#: (dx, dy) in plot coordinates (x = column, y = row, rows grow downwards) per action name.
ARROWS = {
    "up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0),
    "north": (0, -1), "south": (0, 1), "west": (-1, 0), "east": (1, 0),
    "stay": (0, 0),
}

_WALL = "#4a4a4a"
_VISITED = "#cfe3f5"
_FREE = "#ffffff"
_GRID_LINE = "#b0b0b0"
_ARROW = "#1f1f1f"
_WRONG = "#d62728"
_GOAL = "#f2b701"
_FORMATS = ("png", "svg", "pdf")


def check_plottable(env: Environment) -> tuple[np.ndarray, int, int]:
    """(cells (S, 2) int rows/cols from 0, height, width) of a grid-like environment;
    ModelError without coordinates or above PLOT_MAX_CELLS cells."""
    if env.coords is None:
        raise ModelError(f"cannot plot the policy of {env!r}: it has no coords (S, 2) giving "
                         f"each state's (row, col) cell")
    coords = env.coords.numpy()
    if np.abs(coords).max() > PLOT_MAX_CELLS:
        raise ModelError(f"the coords of {env!r} reach {np.abs(coords).max():g}; a policy map "
                         f"draws at most PLOT_MAX_CELLS = {PLOT_MAX_CELLS} cells")
    cells = np.rint(coords).astype(np.int64)
    if isinstance(env, GridWorld):
        height, width = env.height, env.width
    else:
        cells = cells - cells.min(0)
        height, width = (int(v) + 1 for v in cells.max(0))
    if height * width > PLOT_MAX_CELLS:
        raise ModelError(f"a {height}x{width} policy map has more than PLOT_MAX_CELLS = "
                         f"{PLOT_MAX_CELLS} cells; plot a smaller grid")
    return cells, height, width


def _grid(env: Environment):
    """(cells (S, 2) int rows/cols, height, width, wall cells) of a grid-like environment."""
    cells, height, width = check_plottable(env)
    if isinstance(env, GridWorld):
        walls = list(env.walls)
    else:
        free = {tuple(c) for c in cells.tolist()}
        walls = [(r, c) for r in range(height) for c in range(width) if (r, c) not in free]
    return cells, height, width, walls


def _policy_array(policy, env: Environment, what: str) -> np.ndarray:
    arr = np.asarray(torch.as_tensor(policy).long().reshape(-1))
    if arr.shape != (env.n_states,):
        raise ModelError(f"the {what} policy has {arr.size} entries but the environment has "
                         f"{env.n_states} states")
    if ((arr < 0) | (arr >= env.n_actions)).any():
        raise ModelError(f"the {what} policy holds actions outside 0..{env.n_actions - 1}")
    return arr


def _draw(ax, env, cells, height, width, walls, policy, visited, goal, wrong, title):
    from matplotlib.patches import FancyArrowPatch, Rectangle

    names = env.action_names
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xticks(range(width))
    ax.set_yticks(range(height))
    ax.tick_params(length=0, labelsize=8, colors="#606060")
    for spine in ax.spines.values():
        spine.set_visible(False)
    for s, (r, c) in enumerate(cells.tolist()):
        shade = _VISITED if visited is not None and visited[s] else _FREE
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor=shade, edgecolor=_GRID_LINE,
                               linewidth=0.8, zorder=0))
    for r, c in walls:
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor=_WALL, edgecolor=_WALL,
                               linewidth=0.8, zorder=1))
    if goal is not None:
        gr, gc = goal
        ax.add_patch(Rectangle((gc - 0.46, gr - 0.46), 0.92, 0.92, facecolor="none",
                               edgecolor=_GOAL, linewidth=2.5, zorder=2))
        ax.plot(gc + 0.3, gr - 0.3, marker="*", markersize=10, color=_GOAL,
                markeredgecolor="#8a6a00", markeredgewidth=0.6, zorder=4)
    for s, (r, c) in enumerate(cells.tolist()):
        color = _WRONG if wrong is not None and wrong[s] else _ARROW
        name = names[policy[s]]
        if name in ARROWS and ARROWS[name] == (0, 0):
            ax.plot(c, r, marker="o", markersize=6, color=color, zorder=3)
        elif name in ARROWS:
            dx, dy = ARROWS[name]
            ax.add_patch(FancyArrowPatch((c - 0.3 * dx, r - 0.3 * dy), (c + 0.3 * dx, r + 0.3 * dy),
                                         arrowstyle="-|>", mutation_scale=13, linewidth=1.8,
                                         color=color, zorder=3))
        else:  # an action without a direction (e.g. Taxi's pickup): write its name
            ax.text(c, r, name, ha="center", va="center", fontsize=7, color=color, zorder=3)
    ax.set_title(title, fontsize=11)


def _legend(fig, walls: bool, visited: bool, goal: bool, wrong: bool) -> None:
    """The figure's legend: the wall, visited, goal and wrong-action marks that it uses."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=_WALL, edgecolor=_WALL, label="wall")] if walls else []
    if visited:
        handles.append(Patch(facecolor=_VISITED, edgecolor=_GRID_LINE, label="visited"))
    if goal:
        handles.append(Line2D([], [], marker="*", linestyle="none", color=_GOAL,
                              markeredgecolor="#8a6a00", markersize=10, label="goal"))
    if wrong:
        handles.append(Line2D([], [], color=_WRONG, linewidth=2, label="wrong action"))
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncol=len(handles),
                   frameon=False, fontsize=9)


def plot_policies(env: Environment, true_policy, fitted_policy, visited, path,
                  goal=None, title: str | None = None) -> Path:
    """Draw the true and the recovered policy side by side and save the figure to ``path``.

    Each free cell gets an arrow for its action (a dot for "stay"); walls are dark grey, cells
    in ``visited`` are shaded, the ``goal`` cell ``(row, col)`` is outlined with a star, and on
    the recovered panel the arrows that differ from the true policy are red.

    Args:
        env: a GridWorld, or any environment whose ``coords`` are integer ``(row, col)`` cells
            (e.g. FrozenLake); cells missing from ``coords`` are drawn as walls.
        true_policy: (S,) true actions, or None to draw only the recovered panel.
        fitted_policy: (S,) recovered actions.
        visited: (S,) bool mask of the states the agent acted in, or None.
        path: output file, ``.png``, ``.svg`` or ``.pdf`` (written atomically).
        goal: optional ``(row, col)`` goal cell to mark.
        title: optional figure title above the panels.

    Returns:
        The written path.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in _FORMATS:
        raise ModelError(f"cannot plot to {path.name!r}: use one of "
                         f"{', '.join('.' + f for f in _FORMATS)}")
    grid = _grid(env)
    fitted = _policy_array(fitted_policy, env, "recovered")
    true = None if true_policy is None else _policy_array(true_policy, env, "true")
    visited = _visited_mask(visited, env)
    if goal is not None:
        goal = (int(goal[0]), int(goal[1]))
    fig = _figure(grid, 1 if true is None else 2, title)
    axes = fig.subplots(1, 1 if true is None else 2, squeeze=False)[0]
    if true is None:
        _draw(axes[0], env, *grid, fitted, visited, goal, None, "recovered policy")
    else:
        wrong = fitted != true
        score = f"{int((~wrong).sum())}/{env.n_states} correct"
        if visited is not None and visited.any():
            score += f", {int((~wrong & visited).sum())}/{int(visited.sum())} visited"
        _draw(axes[0], env, *grid, true, visited, goal, None, "true policy")
        _draw(axes[1], env, *grid, fitted, visited, goal, wrong,
              f"recovered policy ({score})")
    _legend(fig, bool(grid[3]), visited is not None, goal is not None, true is not None)
    if title:
        fig.suptitle(title, fontsize=10, color="#404040")
    atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=150))
    return path


def _visited_mask(visited, env: Environment) -> np.ndarray | None:
    """``visited`` as an (S,) bool array (None stays None); ModelError for the wrong length."""
    if visited is None:
        return None
    visited = np.asarray(torch.as_tensor(visited).bool().reshape(-1))
    if visited.shape != (env.n_states,):
        raise ModelError(f"visited has {visited.size} entries for {env.n_states} states")
    return visited


def _figure(grid, panels: int, title: str | None):
    """An empty Figure on the Agg canvas (no pyplot: no global backend state, nothing to
    close), sized for ``panels`` maps of the ``grid`` from :func:`_grid`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    _, height, width, _ = grid
    cell = min(max(6.0 / max(height, width), 0.3), 0.65)  # inches per grid cell
    fig_height = height * cell + 1.3 + (0.3 if title else 0.0)
    fig = Figure(figsize=(panels * (max(width * cell, 2.6) + 0.5), fig_height),
                 layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def check_marginals_plottable(env: Environment) -> None:
    """ModelError, before any work, when :func:`plot_marginals` could not draw ``env``: a grid
    above PLOT_MAX_CELLS cells, or more than PLOT_MAX_CELLS states in a heat map."""
    if isinstance(env, GridWorld):
        check_plottable(env)
    elif env.n_states > PLOT_MAX_CELLS:
        raise ModelError(f"a heat map of {env.n_states} states has more than PLOT_MAX_CELLS = "
                         f"{PLOT_MAX_CELLS} rows; plot a smaller model")


def plot_marginals(env: Environment, marginals, path, title: str = "P(action | data)") -> Path:
    """Draw (S, A) action probabilities to ``path`` (.png/.svg/.pdf, written atomically).

    On a GridWorld one arrow per action and cell, its length the probability
    (:func:`inference.samplers.plot_action_marginals`); otherwise a states x actions heat map.
    """
    from inference.samplers import plot_action_marginals

    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in _FORMATS:
        raise ModelError(f"cannot plot to {path.name!r}: use one of "
                         f"{', '.join('.' + f for f in _FORMATS)}")
    check_marginals_plottable(env)
    if isinstance(env, GridWorld):
        fig = _figure(_grid(env), 1, None)
    else:
        fig = _figure((None, max(4, env.n_states // 4), 6, None), 1, None)
    ax = fig.subplots()
    plot_action_marginals(marginals, env if isinstance(env, GridWorld) else None, ax, title)
    atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=150))
    return path
