"""Reward shaping (Ng, Harada & Russell 1999) and its failure modes.

Potential-based shaping adds ``F(s, a, s') = gamma Phi(s') - Phi(s)`` with
``Phi(terminal) = 0`` (Grzes 2017).  Then ``Q*'(s, a) = Q*(s, a) - Phi(s)``, so
the optimal policy and every advantage are unchanged.  This module builds the
examples that show the theorem, and what goes wrong without its conditions.
"""

from __future__ import annotations

import numpy as np

from pipeline.mdp.grid import Grid, make_grid
from pipeline.mdp.qlearning import greedy_rollout, q_learning
from pipeline.mdp.tabular import MDP, greedy, policy_evaluation, random_mdp, value_iteration


def potential_shaping(*, mdp: MDP, phi: np.ndarray, terminal_zero: bool = True) -> np.ndarray:
    """``F[s, a, s'] = gamma Phi(s') - Phi(s)`` (NHR 1999, eq. 2).

    With ``terminal_zero`` the potential of terminal successors is forced to 0
    (Grzes 2017); without it the shaped return is biased by ``gamma^T Phi(s_T)``.
    """
    phi = np.asarray(phi, dtype=float)  # indexed as phi[s]
    phi_next = np.where(mdp.terminal, 0.0, phi) if terminal_zero else phi
    F = mdp.gamma * phi_next[None, None, :] - phi[:, None, None]  # indexed as F[s, a, s']
    return np.broadcast_to(F, mdp.P.shape).copy()


def shaped(*, mdp: MDP, F: np.ndarray) -> MDP:
    """The MDP ``M'`` with reward ``R + F``."""
    return mdp.with_reward(mdp.R + F)


def invariance_errors(*, mdp: MDP, phi: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    """Largest deviations from the NHR 1999 identities on one MDP.

    ``q_star``: ``max |Q*' - (Q* - Phi)|``; ``adv_star``: ``max |A*' - A*|``;
    ``adv_random``: the same for a random stochastic policy;
    ``policy_changed``: 1.0 if the greedy optimal policies differ.
    """
    phi = np.where(mdp.terminal, 0.0, phi)
    mdp2 = shaped(mdp=mdp, F=potential_shaping(mdp=mdp, phi=phi))
    Q, V = value_iteration(mdp=mdp)
    Q2, V2 = value_iteration(mdp=mdp2)
    live = ~mdp.terminal
    pi = rng.dirichlet(np.ones(mdp.n_actions), size=mdp.n_states)  # indexed as pi[s, a]
    Qp, Vp = policy_evaluation(mdp=mdp, policy=pi)
    Qp2, Vp2 = policy_evaluation(mdp=mdp2, policy=pi)
    return {
        "q_star": float(np.abs(Q2 - (Q - phi[:, None]))[live].max()),
        "adv_star": float(np.abs((Q2 - V2[:, None]) - (Q - V[:, None]))[live].max()),
        "adv_random": float(np.abs((Qp2 - Vp2[:, None]) - (Qp - Vp[:, None]))[live].max()),
        "policy_changed": float((greedy(Q=Q) != greedy(Q=Q2))[live].any()),
    }


def random_invariance(*, n_mdps: int, seed: int) -> list[dict[str, float]]:
    """:func:`invariance_errors` on ``n_mdps`` random MDPs with random potentials."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_mdps):
        mdp = random_mdp(n_states=8, n_actions=3, gamma=0.9, rng=rng, n_terminal=2)
        out.append(invariance_errors(mdp=mdp, phi=rng.normal(scale=5.0, size=8), rng=rng))
    return out


# ----------------------------------------------------------------------------- Grzes 2017


GRZES_REWARDS = (100.0, 0.0)  # rewards on reaching terminal T_100 and T_0
GRZES_PHI = (10.0, 1000.0)  # Phi(T_100), Phi(T_0): the potential prefers T_0


def grzes_example(*, gamma: float, terminal_zero: bool) -> tuple[MDP, np.ndarray]:
    """One start state, two terminals: action 0 -> T_100 (reward 100), 1 -> T_0 (reward 0).

    Shaped values are ``Q'(s0, 0) = 100 + gamma Phi(T_100) - Phi(s0)`` and
    ``Q'(s0, 1) = 0 + gamma Phi(T_0) - Phi(s0)``; with ``Phi(T_100) = 10`` and
    ``Phi(T_0) = 1000`` the policy flips iff ``990 gamma > 100``, i.e.
    ``gamma > 10/99``.  With ``Phi(terminal) = 0`` it never flips.
    """
    P = np.zeros((3, 2, 3))  # states: 0 = s0, 1 = T_100, 2 = T_0; indexed as P[s, a, s']
    P[0, 0, 1] = P[0, 1, 2] = 1.0
    P[1, :, 1] = P[2, :, 2] = 1.0
    R = np.zeros_like(P)
    R[0, 0, 1], R[0, 1, 2] = GRZES_REWARDS
    mdp = MDP(P=P, R=R, gamma=gamma, init=np.array([1.0, 0, 0]),
              terminal=np.array([False, True, True]))
    phi = np.array([0.0, *GRZES_PHI])
    return shaped(mdp=mdp, F=potential_shaping(mdp=mdp, phi=phi, terminal_zero=terminal_zero)), phi


def grzes_threshold() -> float:
    """``gamma*`` solving ``r_100 + gamma Phi(T_100) = r_0 + gamma Phi(T_0)``."""
    (r_good, r_bad), (phi_good, phi_bad) = GRZES_REWARDS, GRZES_PHI
    return (r_good - r_bad) / (phi_bad - phi_good)


def grzes_action(*, gamma: float, terminal_zero: bool) -> int:
    """Optimal action in ``s0`` of the shaped Grzes MDP (0 = the 100 terminal)."""
    mdp, _ = grzes_example(gamma=gamma, terminal_zero=terminal_zero)
    Q, _ = value_iteration(mdp=mdp)
    return int(np.argmax(Q[0]))


# ----------------------------------------------------------------------------- NHR 1999 counterexample


def ng_counterexample(*, gamma: float, f: np.ndarray) -> tuple[MDP, np.ndarray, float]:
    """The 3-state cycle of NHR 1999 (proof of Theorem 1, necessity).

    ``s0 -a1-> s1 -> s0`` and ``s0 -a2-> s2 -> s0``.  ``f = (F(s0,a1,s1),
    F(s1,.,s0), F(s0,a2,s2), F(s2,.,s0))`` and
    ``Delta = F(s0,a1,s1) + gamma F(s1,.,s0) - F(s0,a2,s2) - gamma F(s2,.,s0)``,
    which is 0 for every potential-based F (both loops telescope to
    ``(gamma^2 - 1) Phi(s0)``).  ``R(s0, a1, s1) = -|Delta|/2`` makes ``a2``
    optimal in M; in M' the a1-vs-a2 gap is ``Delta - |Delta|/2``, so the
    optimal action flips exactly when ``Delta > 0``.
    Returns ``(M, F[s, a, s'], Delta)``.
    """
    f01, f10, f02, f20 = (float(x) for x in f)
    P = np.zeros((3, 2, 3))  # indexed as P[s, a, s']
    P[0, 0, 1] = P[0, 1, 2] = 1.0
    P[1, :, 0] = P[2, :, 0] = 1.0
    F = np.zeros_like(P)
    F[0, 0, 1], F[1, :, 0], F[0, 1, 2], F[2, :, 0] = f01, f10, f02, f20
    delta = f01 + gamma * f10 - f02 - gamma * f20
    R = np.zeros_like(P)
    R[0, 0, 1] = -abs(delta) / 2
    mdp = MDP(P=P, R=R, gamma=gamma, init=np.array([1.0, 0, 0]), terminal=np.zeros(3, dtype=bool))
    return mdp, F, delta


def ng_flips(*, gamma: float, f: np.ndarray, tol: float = 1e-9) -> tuple[bool, float]:
    """``(flipped, Delta)``: does ``F`` make ``a1`` strictly optimal where ``a2`` was?"""
    mdp, F, delta = ng_counterexample(gamma=gamma, f=f)
    Q, _ = value_iteration(mdp=mdp)
    Q2, _ = value_iteration(mdp=shaped(mdp=mdp, F=F))
    was_a2 = Q[0, 1] >= Q[0, 0] - tol
    return bool(was_a2 and Q2[0, 0] > Q2[0, 1] + tol), delta


def potential_f(*, gamma: float, phi: np.ndarray) -> np.ndarray:
    """The four cycle values of ``F = gamma Phi(s') - Phi(s)`` for the 3-state MDP."""
    p0, p1, p2 = phi
    return np.array([gamma * p1 - p0, gamma * p0 - p1, gamma * p2 - p0, gamma * p0 - p2])


# ----------------------------------------------------------------------------- gridworld demos

BICYCLE_LAYOUT = ("....G", ".....", ".....", ".....", "S....")
SPARSE_LAYOUT = (".......G", "........", "........", "........",
                 "........", "........", "........", "S.......")


def bicycle_grid(*, gamma: float = 0.95, goal_reward: float = 5.0) -> Grid:
    """Open 5x5 grid, start bottom-left, terminal goal top-right."""
    return make_grid(BICYCLE_LAYOUT, gamma=gamma, rewards={"G": goal_reward})


def heading_bonus(*, grid: Grid, bonus: float = 1.0) -> np.ndarray:
    """Non-potential ``F[s, a, s'] = bonus`` if ``s'`` is closer to the goal, else 0.

    Like Randlov & Alstrom's (1998) bicycle reward: nothing is taken back for
    moving away, so a toward/away loop earns ``bonus`` every two steps.
    """
    d = grid.distance_to("G")  # indexed as d[s]
    closer = d[None, :] < d[:, None]  # indexed as closer[s, s']
    return np.broadcast_to(bonus * closer[:, None, :], grid.mdp.P.shape).astype(float)


def distance_potential(*, grid: Grid, scale: float = 1.0) -> np.ndarray:
    """``Phi(s) = -scale * manhattan_distance(s, goal)``."""
    return -scale * grid.distance_to("G")


def reaches_goal(*, grid: Grid, Q: np.ndarray, max_steps: int) -> bool:
    start = int(np.argmax(grid.mdp.init))
    path = greedy_rollout(mdp=grid.mdp, Q=Q, start=start, max_steps=max_steps)
    return bool(grid.mdp.terminal[path[-1]])


def bicycle_experiment(*, seeds: int = 3, episodes: int = 300, seed: int = 0) -> dict[str, object]:
    """Q-learn the bicycle grid with the heading bonus and with distance potential."""
    grid = bicycle_grid()
    mdp = grid.mdp
    bad = heading_bonus(grid=grid)
    good = potential_shaping(mdp=mdp, phi=distance_potential(grid=grid))
    out: dict[str, object] = {"seeds": seeds}
    for name, F in (("heading_bonus", bad), ("potential", good)):
        hits, paths = [], []
        for k in range(seeds):
            res = q_learning(mdp=mdp, episodes=episodes, rng=np.random.default_rng(seed + k),
                             epsilon=0.2, max_steps=100, bonus=F)
            hits.append(reaches_goal(grid=grid, Q=res.Q, max_steps=50))
            paths.append(greedy_rollout(mdp=mdp, Q=res.Q, start=int(np.argmax(mdp.init)),
                                        max_steps=24))
        Q_opt, _ = value_iteration(mdp=shaped(mdp=mdp, F=F))
        out[name] = {
            "q_learning_reaches_goal": hits,
            "optimal_policy_reaches_goal": reaches_goal(grid=grid, Q=Q_opt, max_steps=50),
            "greedy_path": paths[0],
        }
    return out


def learning_speed(*, seeds: int = 6, episodes: int = 40, seed: int = 0) -> dict[str, object]:
    """Episodes until the greedy policy first reaches the goal, sparse 8x8 grid.

    Reward 1 on reaching the far corner, 0 elsewhere, undiscounted episodes.
    Unshaped vs ``Phi = -distance``; both Q-learners start at ``Q = 0``.
    (With ``gamma < 1`` a negative potential pays ``(1 - gamma)|Phi(s)|`` for
    standing still, which is Wiewiora's pessimistic ``Q0 = Phi`` and stalls
    greedy exploration; at ``gamma = 1`` standing still earns 0.)
    """
    grid = make_grid(SPARSE_LAYOUT, gamma=1.0, rewards={"G": 1.0})
    mdp = grid.mdp
    F = potential_shaping(mdp=mdp, phi=distance_potential(grid=grid))
    out: dict[str, object] = {}
    for name, bonus in (("unshaped", None), ("potential", F)):
        firsts, lengths = [], []
        for k in range(seeds):
            res = q_learning(mdp=mdp, episodes=episodes, rng=np.random.default_rng(100 + seed + k),
                             epsilon=0.1, max_steps=200, bonus=bonus)
            ok = [reaches_goal(grid=grid, Q=q, max_steps=30) for q in res.q_per_episode]
            firsts.append(int(np.argmax(ok)) + 1 if any(ok) else episodes + 1)
            lengths.append(res.episode_lengths.tolist())
        out[name] = {"episodes_to_greedy_goal": firsts,
                     "mean_episodes": float(np.mean(firsts)),
                     "mean_episode_length": np.mean(lengths, axis=0).tolist()}
    return out


def wiewiora_check(*, seed: int, episodes: int = 40) -> dict[str, float]:
    """Shaped learner (``Q0 = 0``) vs unshaped learner with ``Q0 = Phi`` (Wiewiora 2003).

    Same seed, so identical action choices; every update must satisfy
    ``Q_unshaped(s, a) = Q_shaped(s, a) + Phi(s)``.
    """
    grid = make_grid(("S....", ".##..", "....G"), gamma=0.9, rewards={"G": 1.0}, slip=0.2)
    mdp = grid.mdp
    phi = np.where(mdp.terminal, 0.0, np.random.default_rng(seed).normal(scale=3.0, size=mdp.n_states))
    sh = q_learning(mdp=mdp, episodes=episodes, rng=np.random.default_rng(seed), epsilon=0.2,
                    bonus=potential_shaping(mdp=mdp, phi=phi))
    un = q_learning(mdp=mdp, episodes=episodes, rng=np.random.default_rng(seed), epsilon=0.2,
                    q0=np.broadcast_to(phi[:, None], (mdp.n_states, mdp.n_actions)))
    same_actions = sh.actions == un.actions and np.array_equal(sh.updates[:, :2], un.updates[:, :2])
    n = min(len(sh.updates), len(un.updates))
    s_idx = sh.updates[:n, 0].astype(int)
    err = np.abs(un.updates[:n, 2] - phi[s_idx] - sh.updates[:n, 2])
    return {"same_actions": float(same_actions), "n_updates": float(n),
            "max_update_error": float(err.max()),
            "final_q_error": float(np.abs(un.Q - phi[:, None] - sh.Q).max())}


def counterexample_trials(*, n: int, seed: int, gamma: float = 0.9) -> dict[str, float]:
    """Random non-potential and potential F on the 3-state MDP: flip iff Delta > 0?"""
    rng = np.random.default_rng(seed)
    agree, flips, positive = 0, 0, 0
    for _ in range(n):
        flipped, delta = ng_flips(gamma=gamma, f=rng.normal(size=4))
        agree += flipped == (delta > 0)
        flips += flipped
        positive += delta > 0
    pot = [ng_flips(gamma=gamma, f=potential_f(gamma=gamma, phi=rng.normal(scale=3, size=3)))
           for _ in range(n)]
    return {"trials": n, "flip_iff_delta_positive": agree / n, "flips": flips,
            "delta_positive": positive,
            "potential_max_abs_delta": max(abs(d) for _, d in pot),
            "potential_flips": sum(f for f, _ in pot)}
