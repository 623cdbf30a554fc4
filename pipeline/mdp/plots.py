"""Figures for the MDP demos (matplotlib, Agg backend, imported lazily)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.mdp.grid import Grid
from pipeline.mdp.tabular import MOVES

KIND_COLOURS = {".": "#f4f4f4", "S": "#c8a26a", "d": "#c8a26a", "g": "#8cc084", "T": "#f2d14b",
                "G": "#f2d14b", "L": "#d9412b", "~": "#7fb2e5", "#": "#333333"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    """Atomic PNG write: save to a temp file in the same folder, then ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
        _pyplot().close(fig)
    return path


def _draw_kinds(ax: Any, grid: Grid) -> None:
    from matplotlib.colors import to_rgb

    h, w = grid.shape
    img = np.array([[to_rgb(KIND_COLOURS.get(grid.layout[i][j], "#ffffff")) for j in range(w)]
                    for i in range(h)])
    ax.imshow(img, origin="upper")
    _grid_lines(ax, grid)


def _grid_lines(ax: Any, grid: Grid) -> None:
    h, w = grid.shape
    ax.set_xticks(np.arange(-0.5, w, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, h, 1), minor=True)
    ax.grid(which="minor", color="white", linewidth=1)
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_path(ax: Any, grid: Grid, path: list[int], colour: str, label: str, offset: float) -> None:
    rc = grid.cells[path].astype(float) + offset
    ax.plot(rc[:, 1], rc[:, 0], "-o", color=colour, lw=2.5, ms=4, label=label)


def _value_map(grid: Grid, values: np.ndarray) -> np.ndarray:
    img = np.full(grid.shape, np.nan)
    for s, (i, j) in enumerate(grid.cells):
        img[i, j] = values[s]
    return img


def shaping_figure(path: Path, *, grid: Grid, phi: np.ndarray, F: np.ndarray,
                   curves: dict[str, list[float]], bicycle: Grid,
                   bicycle_paths: dict[str, list[int]]) -> Path:
    """Potential heatmap with shaping arrows, learning curves, bicycle paths."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), layout="constrained")
    ax = axes[0]
    im = ax.imshow(_value_map(grid, phi), cmap="viridis", origin="upper")
    fig.colorbar(im, ax=ax, fraction=0.046, label="potential  Phi(s) = -distance")
    for s, (i, j) in enumerate(grid.cells):
        if grid.mdp.terminal[s]:
            ax.text(j, i, "G", ha="center", va="center", color="white", weight="bold")
            continue
        for a, (di, dj) in enumerate(MOVES):
            s2 = int(np.argmax(grid.mdp.P[s, a]))
            f = F[s, a, s2]
            if s2 != s and f > 0:
                ax.arrow(j, i, 0.32 * dj, 0.32 * di, head_width=0.12, color="white",
                         length_includes_head=True, alpha=min(1.0, 0.4 + 0.6 * f))
    _grid_lines(ax, grid)
    ax.set_title("F = gamma Phi(s') - Phi(s) > 0 (arrows)")
    ax = axes[1]
    for name, ys in curves.items():
        ax.plot(np.arange(1, len(ys) + 1), ys, label=name)
    ax.set_xlabel("episode")
    ax.set_ylabel("steps to goal (mean over seeds, capped)")
    ax.set_title("Q-learning on the sparse grid")
    ax.legend()
    ax = axes[2]
    _draw_kinds(ax, bicycle)
    for (name, p), colour, off in zip(bicycle_paths.items(), ("#d9412b", "#1f5fbf"), (-0.1, 0.1)):
        _draw_path(ax, bicycle, p, colour, name, off)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("bicycle grid: greedy paths after Q-learning\n(heading bonus loops between two cells)")
    return _save(fig, path)


def irl_figure(path: Path, *, grid: Grid, occupancies: dict[str, np.ndarray],
               gaps: dict[str, list[float]]) -> Path:
    """State occupancies of expert / learners, and L1 gap curves."""
    plt = _pyplot()
    n = len(occupancies)
    fig, axes = plt.subplots(1, n + 1, figsize=(4.2 * (n + 1), 4), layout="constrained")
    vmax = max(float((rho / rho.sum()).sum(axis=1).max()) for rho in occupancies.values())
    for ax, (name, rho) in zip(axes, occupancies.items()):
        d = (rho / rho.sum()).sum(axis=1)
        ax.imshow(_value_map(grid, d), cmap="magma", vmin=0, vmax=vmax, origin="upper")
        _grid_lines(ax, grid)
        ax.set_title(f"{name} state occupancy")
    ax = axes[-1]
    for name, ys in gaps.items():
        ax.plot(ys, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("L1 occupancy gap to expert")
    ax.legend()
    return _save(fig, path)


def ird_figure(path: Path, *, grid: Grid, literal: list[int], ird: list[int],
               per_state: list[int] | None = None) -> Path:
    """Lava test grid with the literal-proxy and IRD paths (cf. HM 2017, Fig. 1)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    _draw_kinds(ax, grid)
    _draw_path(ax, grid, literal, "#222222", "literal proxy agent", -0.08)
    _draw_path(ax, grid, ird, "#1f5fbf", "IRD, trajectory worst case", 0.08)
    if per_state is not None:
        _draw_path(ax, grid, per_state, "#9b30b0", "IRD, per-state worst case", 0.0)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.22), ncol=3, fontsize=8)
    ax.set_title("test MDP: dirt (brown), grass (green), lava (red), target (yellow)")
    return _save(fig, path)


def cirl_figure(path: Path, *, values: dict[str, dict[str, float]]) -> Path:
    """Grouped bars: human, robot and joint value for each human model."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    parts = ("human", "robot", "joint")
    x = np.arange(len(parts))
    for k, (name, v) in enumerate(values.items()):
        ax.bar(x + 0.38 * (k - 0.5), [v[p] for p in parts], width=0.36, label=name)
    ax.set_xticks(x, parts)
    ax.set_ylabel("expected reward")
    ax.set_title("CIRL: pedagogic human vs demonstrator")
    ax.legend()
    return _save(fig, path)


def offswitch_figure(path: Path, *, stds: list[float], deltas: dict[str, list[float]],
                     mean: float) -> Path:
    """Delta against the robot's uncertainty for several human temperatures."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for temp, ys in deltas.items():
        label = "rational human" if float(temp) == 0 else f"Boltzmann, temperature {temp}"
        ax.plot(stds, ys, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel(f"robot's uncertainty: std of belief N({mean:g}, std^2) over U")
    ax.set_ylabel("Delta = E[pi_H(U) U] - max(E[U], 0)")
    ax.set_title("Off-switch game: incentive to defer")
    ax.legend(fontsize=8)
    return _save(fig, path)


def mce_figure(path: Path, *, rows: dict[str, dict[str, float]]) -> Path:
    """RiskyPath: ``P(risky | s0)`` (log scale) and expected true return per model."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    names = list(rows)
    colours = ["#3b6ea8", "#d9412b", "#7fb2e5", "#f2a07b"][: len(names)]
    axes[0].bar(names, [max(rows[n]["p_risky"], 1e-300) for n in names], color=colours)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("P(risky action at s0)")
    axes[1].bar(names, [rows[n]["expected_return"] for n in names], color=colours)
    axes[1].axhline(0.0, color="k", lw=0.6)
    axes[1].set_ylabel("expected return (true reward, true dynamics)")
    for ax in axes:
        ax.tick_params(axis="x", labelrotation=20)
    return _save(fig, path)
