"""Gridworlds: a layout of characters as an MDP of ``pipeline.mdp.tabular`` (walls, terminal cells, rewards by
cell kind)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.mdp.tabular import MDP, MOVES

# ----------------------------------------------------------------------------- gridworlds


@dataclass(frozen=True)
class Grid:
    """A gridworld: the MDP plus the geometry needed to draw and reason about it."""

    mdp: MDP
    layout: tuple[str, ...]
    cells: np.ndarray  # indexed as cells[s] = (row, col)
    kinds: tuple[str, ...]  # kinds[s] = layout character of state s
    index: Mapping[tuple[int, int], int] = field(repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.layout), len(self.layout[0])

    def states_of(self, kind: str) -> np.ndarray:
        return np.array([s for s, k in enumerate(self.kinds) if k == kind], dtype=int)

    def distance_to(self, kind: str) -> np.ndarray:
        """Manhattan distance ``d[s]`` from each state to the nearest ``kind`` cell."""
        targets = self.cells[self.states_of(kind)]  # indexed as targets[i] = (row, col)
        diff = np.abs(self.cells[:, None, :] - targets[None, :, :]).sum(axis=2)
        return diff.min(axis=1).astype(float)


def make_grid(
    layout: Sequence[str],
    *,
    gamma: float,
    rewards: Mapping[str, float] | None = None,
    step_reward: float = 0.0,
    terminal_kinds: str = "G",
    start_kinds: str = "S",
    slip: float = 0.0,
    horizon: int | None = None,
) -> Grid:
    """Build a 4-action gridworld from ASCII rows ('#' = wall, others = cells).

    Moving into a wall or off the grid leaves the agent in place.  With
    probability ``slip`` the move is replaced by a uniformly random one.
    Reward ``R[s, a, s'] = step_reward + rewards[kind(s')]`` (paid on entry).
    """
    rows = tuple(layout)
    if len({len(r) for r in rows}) != 1:
        raise ValueError("all layout rows must have the same length")
    cells = [(i, j) for i, row in enumerate(rows) for j, ch in enumerate(row) if ch != "#"]
    index = {c: s for s, c in enumerate(cells)}
    kinds = tuple(rows[i][j] for i, j in cells)
    n = len(cells)
    rewards = dict(rewards or {})
    terminal = np.array([k in terminal_kinds for k in kinds], dtype=bool)
    move_to = np.zeros((n, 4), dtype=int)  # indexed as move_to[s, a] = s'
    for s, (i, j) in enumerate(cells):
        for a, (di, dj) in enumerate(MOVES):
            move_to[s, a] = index.get((i + di, j + dj), s)
    P = np.zeros((n, 4, n))  # indexed as P[s, a, s']
    for a in range(4):
        P[np.arange(n), a, move_to[:, a]] += 1.0 - slip
        for b in range(4):
            P[np.arange(n), a, move_to[:, b]] += slip / 4
    entry = np.array([rewards.get(k, 0.0) for k in kinds]) + step_reward  # indexed as entry[s']
    R = np.broadcast_to(entry[None, None, :], P.shape).copy()
    for t in np.flatnonzero(terminal):
        P[t] = 0.0
        P[t, :, t] = 1.0
        R[t] = 0.0
    starts = [s for s, k in enumerate(kinds) if k in start_kinds]
    if not starts:
        starts = [s for s in range(n) if not terminal[s]]
    init = np.zeros(n)
    init[starts] = 1.0 / len(starts)
    mdp = MDP(P=P, R=R, gamma=gamma, init=init, terminal=terminal, horizon=horizon)
    return Grid(mdp=mdp, layout=rows, cells=np.array(cells), kinds=kinds, index=index)
