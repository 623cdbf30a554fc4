"""Issue 15 defects: MaxEnt IRL at gamma = 1 and with a feature on a terminal state."""

import numpy as np

from pipeline.mdp import irl
from pipeline.mdp.tabular import (
    greedy,
    make_grid,
    occupancy,
    occupancy_gap,
    state_reward,
    value_iteration,
)

THETA = np.array([-1.5, -3.0, 5.0])  # plain, water, goal (the goal is terminal)


def _terminal_world(gamma: float):
    grid = make_grid(irl.IRL_LAYOUT, gamma=gamma, terminal_kinds="G", slip=0.1)
    phi = irl.kind_features(grid=grid)
    pi_E = irl.soft_expert(mdp=grid.mdp, features=phi, theta=THETA)
    _, rho_E = occupancy(mdp=grid.mdp, policy=pi_E)
    return grid.mdp, phi, rho_E


def _optimal(mdp, phi, theta):
    Q, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=phi @ theta)))
    return greedy(Q=Q)[~mdp.terminal]


def test_terminal_feature_is_counted_on_both_sides():
    mdp, phi, rho_E = _terminal_world(0.9)
    res = irl.maxent_irl(mdp=mdp, features=phi, expert_rho=rho_E)
    _, rho = occupancy(mdp=mdp, policy=res.policy)
    assert occupancy_gap(rho_a=rho, rho_b=rho_E) < 1e-3
    assert np.array_equal(_optimal(mdp, phi, res.theta), _optimal(mdp, phi, THETA))
    assert res.theta[2] > 0  # the goal is rewarded, not punished


def test_gamma_one_does_not_report_a_false_fit():
    mdp, phi, rho_E = _terminal_world(1.0)
    try:
        res = irl.maxent_irl(mdp=mdp, features=phi, expert_rho=rho_E, iters=3)
    except (RuntimeError, ValueError):
        return  # an error is an honest answer: soft values diverge at theta = 0
    _, rho = occupancy(mdp=mdp, policy=res.policy)
    assert np.any(res.theta != 0), "the gradient vanished at gamma = 1"
    assert not (res.feature_gap < 1e-6 and occupancy_gap(rho_a=rho, rho_b=rho_E) > 1e-2)
