"""Tabular MDP representation and solvers (pipeline.mdp.tabular)."""

import numpy as np
import pytest

from pipeline.mdp.env import TabularEnv
from pipeline.mdp.grid import make_grid
from pipeline.mdp.qlearning import q_learning
from pipeline.mdp.tabular import (
    MDP,
    finite_horizon_vi,
    greedy,
    occupancy,
    policy_evaluation,
    q_from_v,
    random_mdp,
    soft_value_iteration,
    state_reward,
    value_iteration,
)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_value_iteration_is_bellman_optimal_and_matches_policy_evaluation(seed):
    mdp = random_mdp(n_states=7, n_actions=3, gamma=0.9, rng=np.random.default_rng(seed), n_terminal=1)
    Q, V = value_iteration(mdp=mdp)
    assert np.abs(q_from_v(mdp=mdp, V=V).max(axis=1) - V).max() < 1e-9
    Q_pi, V_pi = policy_evaluation(mdp=mdp, policy=greedy(Q=Q))
    assert np.abs(V_pi - V).max() < 1e-8
    assert np.all(V[mdp.terminal] == 0)


def test_soft_value_iteration_brackets_hard_values():
    mdp = random_mdp(n_states=6, n_actions=4, gamma=0.8, rng=np.random.default_rng(3))
    _, V = value_iteration(mdp=mdp)
    for tau in (1.0, 0.1, 0.01):
        _, Vs, pi = soft_value_iteration(mdp=mdp, temperature=tau)
        assert np.all(Vs >= V - 1e-8)
        assert np.all(Vs <= V + tau * np.log(4) / (1 - 0.8) + 1e-8)
        assert np.allclose(pi.sum(axis=1), 1.0)


def test_state_reward_return_equals_occupancy_dot_reward():
    rng = np.random.default_rng(4)
    mdp = random_mdp(n_states=8, n_actions=3, gamma=0.9, rng=rng, n_terminal=2)
    r = rng.normal(size=8)
    mdp_r = mdp.with_reward(state_reward(mdp=mdp, r=r))
    pi = rng.dirichlet(np.ones(3), size=8)
    _, V = policy_evaluation(mdp=mdp_r, policy=pi)
    d, rho = occupancy(mdp=mdp, policy=pi)
    assert abs(mdp.init @ V - d @ r) < 1e-10
    assert np.allclose(rho.sum(axis=1)[~mdp.terminal], d[~mdp.terminal])


def test_occupancy_without_terminals_has_mass_one_over_one_minus_gamma():
    mdp = random_mdp(n_states=5, n_actions=2, gamma=0.75, rng=np.random.default_rng(5))
    d, rho = occupancy(mdp=mdp, policy=np.zeros(5, dtype=int))
    assert abs(d.sum() - 4.0) < 1e-10 and abs(rho.sum() - 4.0) < 1e-10
    d_h, _ = occupancy(mdp=mdp, policy=np.zeros(5, dtype=int), horizon=200)
    assert np.abs(d_h - d).max() < 1e-9


def test_occupancy_matches_monte_carlo_rollouts_of_the_env():
    mdp = random_mdp(n_states=5, n_actions=2, gamma=0.8, rng=np.random.default_rng(6), n_terminal=1)
    pi = np.array([0, 1, 0, 1, 0])
    d, _ = occupancy(mdp=mdp, policy=pi)
    env = TabularEnv(mdp, horizon=40)
    counts = np.zeros(5)
    n = 2000
    s, _ = env.reset(seed=0)
    for _ in range(n):
        s, _ = env.reset()
        t = 0
        counts[s] += 1
        while True:
            s, _, term, trunc, _ = env.step(int(pi[s]))
            t += 1
            counts[s] += 0.8**t
            if term or trunc:
                break
    assert np.abs(counts / n - d).max() < 0.1


def test_gridworld_walls_slip_and_terminals():
    grid = make_grid(("S.#", "..G"), gamma=0.9, rewards={"G": 1.0}, slip=0.2)
    mdp = grid.mdp
    assert mdp.n_states == 5 and (0, 2) not in grid.index
    s = grid.index[(0, 1)]
    right = mdp.P[s, 1]  # into the wall: stay w.p. 0.8 + slip share
    assert abs(right[s] - (0.8 + 0.2 * 2 / 4)) < 1e-12  # right and up both bump
    g = grid.index[(1, 2)]
    assert mdp.terminal[g] and mdp.P[g, :, g].min() == 1.0
    assert mdp.R[grid.index[(1, 1)], 1, g] == 1.0
    assert grid.distance_to("G")[grid.index[(0, 0)]] == 3


def test_mdp_validation_rejects_bad_arrays():
    P = np.ones((2, 1, 2))
    with pytest.raises(ValueError):
        MDP(P=P, R=np.zeros_like(P), gamma=0.9, init=np.array([1.0, 0]), terminal=np.zeros(2, bool))


def test_finite_horizon_vi_converges_to_infinite_horizon():
    mdp = random_mdp(n_states=5, n_actions=3, gamma=0.7, rng=np.random.default_rng(7))
    Q, _ = value_iteration(mdp=mdp)
    assert np.abs(finite_horizon_vi(mdp=mdp, horizon=120)[0] - Q).max() < 1e-9


def test_q_learning_finds_the_optimal_policy_on_a_corridor():
    grid = make_grid(("S...G",), gamma=0.9, rewards={"G": 1.0})
    res = q_learning(mdp=grid.mdp, episodes=150, rng=np.random.default_rng(0), epsilon=0.2)
    Q, _ = value_iteration(mdp=grid.mdp)
    live = ~grid.mdp.terminal
    assert np.all(greedy(Q=res.Q)[live] == greedy(Q=Q)[live])
    assert res.reached_terminal[-20:].all()
