"""MCE (Ziebart 2010) and MaxEnt 2008 soft backups, finite-horizon soft VI, RiskyPath."""

import numpy as np
import pytest

from pipeline.mdp import irl, mce
from pipeline.mdp.grid import make_grid
from pipeline.mdp.tabular import (
    occupancy,
    occupancy_fh,
    random_mdp,
    soft_value_iteration,
    soft_value_iteration_fh,
    state_reward,
    state_visits,
)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_2008_backup_is_optimistic_and_equal_on_deterministic_dynamics(seed):
    rng = np.random.default_rng(seed)
    mdp = random_mdp(n_states=6, n_actions=3, gamma=0.8, rng=rng, n_terminal=1)
    _, V_mce, _ = soft_value_iteration(mdp=mdp)
    _, V_08, _ = soft_value_iteration(mdp=mdp, backup="maxent2008")
    assert np.all(V_08 >= V_mce - 1e-9) and (V_08 - V_mce).max() > 1e-3  # Jensen
    grid = make_grid(("S..", ".#.", "..G"), gamma=0.9, rewards={"G": 1.0}, step_reward=-0.1)
    a = soft_value_iteration(mdp=grid.mdp)
    b = soft_value_iteration(mdp=grid.mdp, backup="maxent2008")
    assert np.abs(a[1] - b[1]).max() < 1e-9 and np.abs(a[2] - b[2]).max() < 1e-9


@pytest.mark.parametrize("backup", ["mce", "maxent2008"])
def test_finite_horizon_soft_vi_tends_to_the_discounted_one(backup):
    mdp = random_mdp(n_states=5, n_actions=3, gamma=0.7, rng=np.random.default_rng(3), n_terminal=1)
    _, V, pi = soft_value_iteration(mdp=mdp, backup=backup)
    _, V_t, pi_t = soft_value_iteration_fh(mdp=mdp, horizon=120, backup=backup)
    assert V_t.shape == (121, 5) and pi_t.shape == (120, 5, 3)
    assert np.abs(V_t[0] - V).max() < 1e-9 and np.abs(pi_t[0] - pi).max() < 1e-9
    assert np.allclose(pi_t.sum(axis=2), 1.0) and np.all(V_t[-1] == 0)


@pytest.mark.parametrize("seed", [0, 1])
def test_state_visits_agree_with_occupancies_and_returns(seed):
    rng = np.random.default_rng(seed)
    mdp = random_mdp(n_states=7, n_actions=3, gamma=0.9, rng=rng, n_terminal=2)
    pi = rng.dirichlet(np.ones(3), size=(4, 7))  # time-dependent, 4 steps
    r = rng.normal(size=7)
    d, rho = occupancy_fh(mdp=mdp, policy=pi, horizon=4)
    assert np.abs(state_visits(mdp=mdp, rho=rho) - d).max() < 1e-12
    m = mdp.with_reward(state_reward(mdp=mdp, r=r))
    p, ret = mdp.init.copy(), 0.0  # return of the 4-step episode by forward recursion
    for t in range(4):
        ret += mdp.gamma**t * np.einsum("s,sa,sat,sat->", p, pi[t], m.P, m.R)
        p = np.einsum("s,sa,sat->t", p * ~mdp.terminal, pi[t], m.P)
    assert abs(ret - d @ r) < 1e-10
    d_inf, rho_inf = occupancy(mdp=mdp, policy=pi[0])
    assert np.abs(state_visits(mdp=mdp, rho=rho_inf) - d_inf).max() < 1e-12


@pytest.mark.parametrize("backup", ["mce", "maxent2008"])
@pytest.mark.parametrize("horizon", [None, 6])
def test_irl_gradient_matches_finite_differences(backup, horizon):
    rng = np.random.default_rng(5)
    mdp = random_mdp(n_states=6, n_actions=3, gamma=0.8, rng=rng, n_terminal=1)
    phi, theta = rng.normal(size=(6, 3)), rng.normal(size=3)
    _, rho_E = occupancy(mdp=mdp, policy=rng.dirichlet(np.ones(3), size=6))
    mu_E = phi.T @ state_visits(mdp=mdp, rho=rho_E)

    def fit(th):
        return irl._soft_fit(mdp=mdp, features=phi, mu_E=mu_E, theta=th, horizon=horizon,
                             backup=backup, V0=None)

    fd = [(fit(theta + 1e-6 * e).nll - fit(theta - 1e-6 * e).nll) / 2e-6 for e in np.eye(3)]
    assert np.abs(fit(theta).grad - fd).max() < 1e-7


@pytest.fixture(scope="module")
def risky():
    return mce.mce_vs_2008_experiment()


def test_risky_path_mce_never_gambles_2008_mostly_does(risky):
    fw = risky["forward"]
    assert fw["mce"]["p_risky"] < 1e-80  # exp(-200): the -100 branch is priced in
    assert 0.6 < fw["maxent2008"]["p_risky"] < 0.75  # priced by its good branch only
    assert fw["mce"]["Q_safe"] == pytest.approx(fw["maxent2008"]["Q_safe"])  # deterministic
    assert fw["maxent2008"]["expected_return"] < 0 < fw["mce"]["expected_return"]


def test_fitting_mce_demos_mce_recovers_the_behaviour_2008_does_not(risky):
    inv = risky["inverse_from_mce_demos"]
    assert inv["mce"]["converged"] and inv["maxent2008"]["converged"]
    assert inv["mce"]["occupancy_gap_in_true_dynamics"] < 1e-6
    assert inv["maxent2008"]["own_model_feature_gap"] < 1e-6  # fits its own model ...
    assert inv["maxent2008"]["occupancy_gap_in_true_dynamics"] > 0.1  # ... not the expert
    assert inv["maxent2008"]["p_risky"] > 0.1 and inv["mce"]["p_risky"] < 1e-6
