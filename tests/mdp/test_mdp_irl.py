"""Inverse RL: LP-IRL, MCE IRL and GAIL judged on behaviour, not reward values."""

import numpy as np
import pytest

from pipeline.mdp import irl
from pipeline.mdp.gail import gail
from pipeline.mdp.tabular import occupancy, occupancy_gap, state_reward, value_iteration


@pytest.fixture(scope="module")
def world():
    grid = irl.irl_grid()
    mdp = grid.mdp
    phi = irl.kind_features(grid=grid)
    theta = np.array([0.0, -2.0, 2.0])
    Q, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=phi @ theta)))
    pi_E = irl.soft_expert(mdp=mdp, features=phi, theta=theta)
    _, rho_E = occupancy(mdp=mdp, policy=pi_E)
    _, rho_U = occupancy(mdp=mdp, policy=np.full_like(pi_E, 0.25))
    return {"mdp": mdp, "phi": phi, "expert_det": np.argmax(Q, axis=1), "pi_E": pi_E,
            "rho_E": rho_E, "uniform_gap": occupancy_gap(rho_a=rho_U, rho_b=rho_E)}


def test_lp_irl_reward_makes_the_expert_optimal(world):
    mdp, expert = world["mdp"], world["expert_det"]
    r = irl.lp_irl(mdp=mdp, expert=expert, r_max=1.0)
    assert np.abs(r).max() <= 1.0 + 1e-9 and np.abs(r).max() > 0.5  # non-trivial reward
    tol = irl.lp_tolerance(mdp=mdp, r_max=1.0)
    assert irl.expert_margin(mdp=mdp, r=r, expert=expert).min() >= -tol
    assert irl.strict_share(mdp=mdp, r=r, expert=expert) > 0.5


def test_lp_irl_reward_does_not_make_other_policies_optimal(world):
    mdp = world["mdp"]
    r = irl.lp_irl(mdp=mdp, expert=world["expert_det"])
    other = np.random.default_rng(0).integers(4, size=mdp.n_states)
    assert irl.expert_margin(mdp=mdp, r=r, expert=other).min() < -100 * irl.lp_tolerance(
        mdp=mdp, r_max=1.0)


def test_lp_tolerance_scales_with_the_value_scale():
    mdp = irl.irl_grid().mdp
    tol = irl.lp_tolerance(mdp=mdp, r_max=1.0)
    assert irl.lp_tolerance(mdp=mdp, r_max=2.0) == pytest.approx(2 * tol)
    assert irl.lp_tolerance(mdp=mdp.with_gamma(0.99), r_max=1.0) == pytest.approx(10 * tol)


def test_lp_irl_rejects_terminal_mdps():
    from pipeline.mdp.shaping import bicycle_grid

    with pytest.raises(ValueError):
        irl.lp_irl(mdp=bicycle_grid().mdp, expert=np.zeros(25, dtype=int))


def test_mce_irl_matches_expert_occupancy(world):
    res = irl.mce_irl(mdp=world["mdp"], features=world["phi"], expert_rho=world["rho_E"])
    gap = res.gaps[-1]
    assert res.converged and gap < 1e-6, f"MCE occupancy L1 gap {gap:.4g}"
    assert gap < 0.05 * world["uniform_gap"]
    assert res.feature_gap < 1e-3
    _, rho = occupancy(mdp=world["mdp"], policy=res.policy)
    visited = world["rho_E"].sum(axis=1) > 0.05
    assert np.abs(res.policy - world["pi_E"])[visited].max() < 1e-6


def test_gail_occupancy_gap_decreases(world):
    res = gail(mdp=world["mdp"], expert_rho=world["rho_E"], rng=np.random.default_rng(0))
    start, end = res.gaps[0], res.gaps[-1]
    assert start == pytest.approx(world["uniform_gap"])
    assert end < 0.25 * start, f"GAIL gap {start:.3f} -> {end:.3f}"
    assert end < 0.05
    assert np.mean(res.gaps[-10:]) < np.mean(res.gaps[:10])
