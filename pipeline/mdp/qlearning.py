"""Tabular Q-learning on an MDP of ``pipeline.mdp.tabular`` (sampled, for comparison with the exact solvers)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.mdp.tabular import MDP, greedy

# ----------------------------------------------------------------------------- Q-learning


@dataclass
class QLearningResult:
    Q: np.ndarray  # indexed as Q[s, a]
    episode_lengths: np.ndarray  # indexed as lengths[episode]
    reached_terminal: np.ndarray  # indexed as reached[episode]
    actions: list[int]  # every action taken, in order
    updates: np.ndarray  # indexed as updates[k] = (s, a, new Q[s, a])
    q_per_episode: np.ndarray  # indexed as q_per_episode[episode, s, a]


def q_learning(
    *,
    mdp: MDP,
    episodes: int,
    rng: np.random.Generator,
    alpha: float = 0.5,
    epsilon: float = 0.1,
    max_steps: int = 200,
    q0: np.ndarray | None = None,
    bonus: np.ndarray | None = None,
) -> QLearningResult:
    """Epsilon-greedy tabular Q-learning (Watkins 1989) on samples from ``mdp``.

    ``Q(s,a) += alpha (r + F(s,a,s') + gamma max_a' Q(s',a') - Q(s,a))`` where
    ``F = bonus[s, a, s']`` is an optional shaping term (0 if None) and the
    bootstrap is dropped on arrival in a terminal.  Greedy ties are broken
    uniformly at random with ``rng``, which also drives the dynamics.
    """
    if episodes < 1 or max_steps < 1:
        raise ValueError("episodes and max_steps must be positive")
    n_s, n_a = mdp.n_states, mdp.n_actions
    Q = np.zeros((n_s, n_a)) if q0 is None else np.array(q0, dtype=float)
    R = mdp.R if bonus is None else mdp.R + bonus  # indexed as R[s, a, s']
    cdf = np.cumsum(mdp.P, axis=2)  # indexed as cdf[s, a, s']
    starts = np.cumsum(mdp.init)
    lengths = np.zeros(episodes, dtype=int)
    reached = np.zeros(episodes, dtype=bool)
    actions: list[int] = []
    updates: list[tuple[float, float, float]] = []
    snapshots = np.zeros((episodes, n_s, n_a))
    term = mdp.terminal
    for ep in range(episodes):
        s = min(int(np.searchsorted(starts, rng.random(), side="right")), n_s - 1)
        for step in range(max_steps):
            lengths[ep] = step + 1  # the last value set is the episode's length
            if rng.random() < epsilon:
                a = int(rng.integers(n_a))
            else:
                best = np.flatnonzero(Q[s] == Q[s].max())
                a = int(best[0]) if best.size == 1 else int(rng.choice(best))
            s2 = min(int(np.searchsorted(cdf[s, a], rng.random(), side="right")), n_s - 1)
            target = R[s, a, s2] + (0.0 if term[s2] else mdp.gamma * Q[s2].max())
            Q[s, a] += alpha * (target - Q[s, a])
            actions.append(a)
            updates.append((s, a, Q[s, a]))
            s = s2
            if term[s]:
                reached[ep] = True
                break
        snapshots[ep] = Q
    return QLearningResult(
        Q=Q,
        episode_lengths=lengths,
        reached_terminal=reached,
        actions=actions,
        updates=np.array(updates, dtype=float).reshape(-1, 3),
        q_per_episode=snapshots,
    )


def greedy_rollout(*, mdp: MDP, Q: np.ndarray, start: int, max_steps: int) -> list[int]:
    """States visited by the deterministic greedy policy (most likely successor)."""
    path, s = [start], start
    pi = greedy(Q=Q, tol=0.0)
    for _ in range(max_steps):
        if mdp.terminal[s]:
            break
        s = int(np.argmax(mdp.P[s, pi[s]]))
        path.append(s)
    return path
