"""MaxEnt IRL at gamma = 1 and with a feature on a terminal state."""

import numpy as np
import pytest

from pipeline.mdp import irl
from pipeline.mdp.grid import make_grid
from pipeline.mdp.tabular import (
    SoftVIConvergenceError,
    SoftVIConvergenceWarning,
    greedy,
    occupancy,
    occupancy_fh,
    occupancy_gap,
    soft_value_iteration,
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
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E)
    _, rho = occupancy(mdp=mdp, policy=res.policy)
    assert occupancy_gap(rho_a=rho, rho_b=rho_E) < 1e-3
    assert np.array_equal(_optimal(mdp, phi, res.theta), _optimal(mdp, phi, THETA))
    assert res.theta[2] > 0  # the goal is rewarded, not punished


def test_gamma_one_does_not_report_a_false_fit():
    mdp, phi, rho_E = _terminal_world(1.0)
    try:
        res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, iters=3)
    except (RuntimeError, ValueError):
        return  # an error is an honest answer: soft values diverge at theta = 0
    _, rho = occupancy(mdp=mdp, policy=res.policy)
    assert np.any(res.theta != 0), "the gradient vanished at gamma = 1"
    assert not (res.feature_gap < 1e-6 and occupancy_gap(rho_a=rho, rho_b=rho_E) > 1e-2)


def _recovers(mdp, phi, rho_E, res, horizon=None):
    if horizon is None:
        _, rho = occupancy(mdp=mdp, policy=res.policy)
    else:
        _, rho = occupancy_fh(mdp=mdp, policy=res.policy, horizon=horizon)
    assert occupancy_gap(rho_a=rho, rho_b=rho_E) < 1e-3
    assert np.array_equal(_optimal(mdp, phi, res.theta), _optimal(mdp, phi, THETA))


def test_gamma_one_recovers_from_a_start_with_finite_soft_values():
    mdp, phi, rho_E = _terminal_world(1.0)
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, theta0=np.full(3, -2.0))
    _recovers(mdp, phi, rho_E, res)
    assert res.converged and res.feature_gap < 1e-6
    # At gamma = 1 every episode ends in the goal once: its weight is not identifiable.
    assert np.allclose(res.theta[:2], THETA[:2], atol=1e-4)


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_finite_horizon_mce_irl_recovers_the_reward(gamma):
    grid = make_grid(irl.IRL_LAYOUT, gamma=gamma, terminal_kinds="G", slip=0.1)
    mdp, phi, horizon = grid.mdp, irl.kind_features(grid=grid), 30
    pi_E = irl.soft_expert(mdp=mdp, features=phi, theta=THETA, horizon=horizon)
    _, rho_E = occupancy_fh(mdp=mdp, policy=pi_E, horizon=horizon)
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, horizon=horizon)
    _recovers(mdp, phi, rho_E, res, horizon)
    assert np.allclose(res.theta, THETA, atol=1e-4)  # episodes may time out: identifiable


def test_discounted_fit_is_exact_up_to_the_constant_potential_shaping():
    mdp, phi, rho_E = _terminal_world(0.9)
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E)
    c = res.theta[0] - THETA[0]  # r + c on live states, r + c / (1 - gamma) at the goal
    assert np.allclose(res.theta - THETA, [c, c, c / (1 - 0.9)], atol=1e-4)


def test_soft_vi_warns_or_raises_when_values_diverge():
    mdp, phi, _ = _terminal_world(1.0)
    m = mdp.with_reward(state_reward(mdp=mdp, r=np.zeros(mdp.n_states)))
    with pytest.warns(SoftVIConvergenceWarning):
        soft_value_iteration(mdp=m)
    with pytest.raises(SoftVIConvergenceError):
        soft_value_iteration(mdp=m, on_fail="raise")
    with pytest.raises(SoftVIConvergenceError, match="theta0"):
        irl.mce_irl(mdp=mdp, features=phi, expert_rho=np.zeros((mdp.n_states, 4)))


def _small_world():
    """A 15-state (3x5) grid at gamma = 1 whose fit must stop within a few dozen steps, at soft VI's accuracy."""
    grid = make_grid(("S....", ".~~..", "....G"), gamma=1.0, terminal_kinds="G")
    phi = irl.kind_features(grid=grid)
    pi_E = irl.soft_expert(mdp=grid.mdp, features=phi, theta=THETA)
    _, rho_E = occupancy(mdp=grid.mdp, policy=pi_E)
    return grid.mdp, phi, rho_E


def test_mce_irl_stops_at_soft_vi_accuracy():
    mdp, phi, rho_E = _small_world()
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, theta0=np.full(3, -2.0))
    assert res.converged and res.stop_reason == "tolerance" and len(res.gaps) - 1 <= 30
    assert res.gaps[-1] < 1e-8
    # Below the floor no gradient tolerance is reachable: it stops as stagnated, not at iters.
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, theta0=np.full(3, -2.0), gtol=0.0)
    assert res.converged and res.stop_reason == "stagnated" and len(res.gaps) - 1 < 100
    assert res.gaps[-1] < 1e-9
    res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, theta0=np.full(3, -2.0), iters=2)
    assert not res.converged and res.stop_reason == "max_iter"
