"""The env view as peers read it: imitation's soft VI on the view against our soft values."""

import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit
from scipy.special import logsumexp

from pipeline.mdp.env import FALLBACK_HORIZON, TabularEnv, peer_horizon
from pipeline.mdp.grid import make_grid
from pipeline.mdp.mce import risky_path
from pipeline.mdp.tabular import MDP, soft_value_iteration, soft_value_iteration_fh, state_reward_of

LAYOUT = ("S..", ".#.", "..G")


def _grid(gamma: float, goal: float = 1.0) -> MDP:
    """3x3 grid, terminal goal; at gamma = 1 a step cost above log 4 keeps soft values finite."""
    step = -0.1 if gamma < 1 else -2.0
    return make_grid(LAYOUT, gamma=gamma, rewards={"G": goal}, step_reward=step, slip=0.1).mdp


def peer_soft_vi(
    *, P: np.ndarray, r: np.ndarray, horizon: int, discount: float
) -> tuple[np.ndarray, np.ndarray]:
    """imitation 1.0.1's ``mce_partition_fh``, rewritten: ``(V[t, s], pi[t, s, a])``, no terminals."""
    V = np.zeros((horizon, P.shape[0]))
    Q = np.zeros((horizon, *P.shape[:2]))
    Q[horizon - 1] = r[:, None]
    V[horizon - 1] = logsumexp(Q[horizon - 1], axis=1)
    for t in reversed(range(horizon - 1)):
        Q[t] = r[:, None] + discount * (P @ V[t + 1])
        V[t] = logsumexp(Q[t], axis=1)
    return V, np.exp(Q - V[:, :, None])


def _gaps(mdp: MDP, P: np.ndarray, r: np.ndarray, horizon: int) -> tuple[float, float]:
    """max |V_ours - V_peer| and max |pi_ours - pi_peer| over live states, at t = 0."""
    _, V, pi = soft_value_iteration(mdp=mdp, tol=1e-13)
    V_p, pi_p = peer_soft_vi(P=P, r=r, horizon=horizon, discount=mdp.gamma)
    live = ~mdp.terminal
    n = mdp.n_states
    return (float(np.abs(V_p[0, :n] - V)[live].max()),
            float(np.abs(pi_p[0, :n] - pi)[live].max()))


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_peer_soft_vi_on_the_view_equals_ours(gamma):
    mdp = _grid(gamma)
    env = TabularEnv(mdp)
    assert isinstance(env.horizon, int) and env.horizon > 0
    dv, dpi = _gaps(mdp, env.transition_matrix, env.reward_matrix, env.horizon)
    assert dv < 1e-10 and dpi < 1e-10, (dv, dpi)
    V_p, _ = peer_soft_vi(P=env.transition_matrix, r=env.reward_matrix, horizon=env.horizon,
                          discount=gamma)
    g = int(np.flatnonzero(mdp.terminal)[0])
    r = state_reward_of(mdp=mdp)
    assert V_p[0, g] == pytest.approx(r[g]) and abs(V_p[0, -1]) < 1e-12  # arrival, then z = 0


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_the_old_encoding_is_not_faithful(gamma):
    """Our own arrays handed over raw (the goal a self-loop paying reward and entropy)."""
    mdp = _grid(gamma)
    horizon = TabularEnv(mdp).horizon
    dv, dpi = _gaps(mdp, mdp.P, state_reward_of(mdp=mdp), horizon)
    assert dv > 0.1 and dpi > 0.01, (dv, dpi)


def test_finite_horizon_values_agree_exactly_where_terminals_pay_nothing():
    mdp = _grid(1.0, goal=0.0)
    env = TabularEnv(mdp, horizon=7)
    V_p, pi_p = peer_soft_vi(P=env.transition_matrix, r=env.reward_matrix, horizon=7, discount=1.0)
    _, V, pi = soft_value_iteration_fh(mdp=mdp, horizon=7)
    live, n = ~mdp.terminal, mdp.n_states
    assert np.abs(V_p[:, :n] - V[:-1])[:, live].max() < 1e-12
    assert np.abs(pi_p[:, :n] - pi)[:, live].max() < 1e-12


def test_view_without_terminals_is_our_arrays():
    mdp = risky_path()
    env = TabularEnv(mdp)
    assert env.transition_matrix is mdp.P and env.n_states == mdp.n_states == 4
    assert env.horizon == mdp.horizon


def test_seals_terminal_method_and_spaces():
    mdp = _grid(0.9)
    env = TabularEnv(mdp, horizon=12)
    assert not env.terminal(0, 11) and env.terminal(0, 12) and env.terminal(9, 12)
    assert env.terminal_mask is mdp.terminal
    n = mdp.n_states + 1
    assert env.pomdp_state_space.n == env.state_space.n == env.pomdp_observation_space.n == n
    assert env.observation_matrix.shape == (n, n) and env.initial_state_dist.shape == (n,)
    assert np.allclose(env.transition_matrix.sum(axis=2), 1.0)


def test_default_horizon_is_finite_and_wrappers_need_unwrapped():
    mdp = _grid(0.9)
    env = TimeLimit(TabularEnv(mdp), max_episode_steps=peer_horizon(mdp=mdp))
    assert env.unwrapped.horizon == env.get_wrapper_attr("horizon") == peer_horizon(mdp=mdp)
    assert env.spec is None or env.spec.max_episode_steps == env.unwrapped.horizon
    loiter = make_grid(LAYOUT, gamma=1.0, terminal_kinds="").mdp  # soft values diverge
    assert TabularEnv(loiter).horizon == FALLBACK_HORIZON


def test_imitation_soft_vi_on_the_view():
    mce = pytest.importorskip("imitation.algorithms.mce_irl")
    for gamma in (0.9, 1.0):
        mdp = _grid(gamma)
        env = TimeLimit(TabularEnv(mdp), max_episode_steps=TabularEnv(mdp).horizon)
        V_p, _, pi_p = mce.mce_partition_fh(env.unwrapped, discount=gamma)
        _, V, pi = soft_value_iteration(mdp=mdp, tol=1e-13)
        live, n = ~mdp.terminal, mdp.n_states
        assert np.abs(V_p[0, :n] - V)[live].max() < 1e-10
        assert np.abs(pi_p[0, :n] - pi)[live].max() < 1e-10
