"""The gymnasium view of a tabular MDP (pipeline.mdp.env)."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import TimeLimit
from scipy.special import logsumexp

from pipeline.mdp.env import TabularEnv
from pipeline.mdp.grid import make_grid
from pipeline.mdp.mce import risky_path
from pipeline.mdp.shaping import bicycle_grid
from pipeline.mdp.tabular import occupancy_fh, random_mdp, soft_value_iteration_fh, state_reward, state_reward_of


@pytest.fixture
def grid():
    return make_grid(("S..", ".#.", "..G"), gamma=0.9, rewards={"G": 1.0}, slip=0.1, horizon=30)


def test_env_passes_gymnasium_env_checker(grid):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(TabularEnv(grid.mdp), skip_render_check=True)
    assert not [w for w in caught if "pipeline" in str(w.filename)]


def test_random_mdp_env_passes_checker():
    mdp = random_mdp(n_states=6, n_actions=3, gamma=0.9, rng=np.random.default_rng(0), n_terminal=1)
    check_env(TabularEnv(mdp, horizon=20), skip_render_check=True)


def test_model_arrays_via_unwrapped_have_peer_shapes(grid):
    env = TimeLimit(TabularEnv(grid.mdp), max_episode_steps=50)
    u, n = env.unwrapped, grid.mdp.n_states
    m = n + 1  # the goal is terminal: the view adds its absorbing state
    assert u.transition_matrix.shape == (m, 4, m)
    assert np.array_equal(u.transition_matrix[:n, :, :n][~grid.mdp.terminal], grid.mdp.P[~grid.mdp.terminal])
    assert u.reward_matrix.shape == (m,)  # the state reward peers read
    goal = grid.index[(2, 2)]
    assert u.reward_matrix[goal] == pytest.approx(1 / 0.9 - np.log(4))  # arrival, less the entropy
    assert u.reward_matrix[n] == pytest.approx(-np.log(4))
    assert np.allclose(u.reward_matrix_sa, (grid.mdp.P * grid.mdp.R).sum(axis=2))
    assert u.reward_matrix_sa.shape == (n, 4) and u.reward_matrix_sas.shape == (n, 4, n)
    assert u.initial_state_dist.shape == (m,)
    assert np.array_equal(u.initial_state_dist[:n], grid.mdp.init)
    assert u.horizon == 30
    assert u.observation_matrix.shape == (m, m) and np.array_equal(u.observation_matrix, np.eye(m))
    assert u.feature_matrix.shape == (m, m)
    assert (u.state_dim, u.n_states, u.obs_dim, u.action_dim, u.n_actions) == (m, m, m, 4, 4)
    assert u.state_space.n == m and u.terminal_mask.shape == (n,) and u.terminal(0, 30)
    assert env.observation_space.n == m and env.action_space.n == 4  # one state count for spaces and arrays


def test_reward_matrix_refuses_an_action_dependent_reward():
    mdp = random_mdp(n_states=4, n_actions=2, gamma=0.9, rng=np.random.default_rng(1))
    with pytest.raises(ValueError, match="state reward"):
        _ = TabularEnv(mdp).reward_matrix


def test_state_reward_round_trip():
    rng = np.random.default_rng(2)
    mdp = random_mdp(n_states=6, n_actions=3, gamma=0.8, rng=rng, n_terminal=2)
    r = rng.normal(size=6)
    assert np.allclose(state_reward_of(mdp=mdp.with_reward(state_reward(mdp=mdp, r=r))), r)


def test_peer_style_recursion_on_the_view_matches_our_solver():
    """imitation's ``mce_partition_fh`` recursion, written on the view's attributes only."""
    env = TabularEnv(risky_path())
    T, P, r = env.horizon, env.transition_matrix, env.reward_matrix
    V = np.zeros((T, env.state_dim))
    Q = np.zeros((T, env.state_dim, env.action_dim))
    Q[T - 1] = r[:, None]
    V[T - 1] = logsumexp(Q[T - 1], axis=1)
    for t in reversed(range(T - 1)):
        Q[t] = r[:, None] + P @ V[t + 1]
        V[t] = logsumexp(Q[t], axis=1)
    D = np.zeros((T + 1, env.state_dim))  # peer occupancy, one row per time step
    D[0] = env.initial_state_dist
    pi = np.exp(Q - V[:, :, None])
    for t in range(T):
        D[t + 1] = np.einsum("s,sa,sat->t", D[t], pi[t], P)
    _, V_ours, pi_ours = soft_value_iteration_fh(mdp=env.mdp, horizon=T)
    assert np.abs(V - V_ours[:-1]).max() < 1e-9 and np.abs(pi - pi_ours).max() < 1e-9
    d_ours, _ = occupancy_fh(mdp=env.mdp, policy=pi_ours, horizon=T)
    assert np.abs(D[:T].sum(axis=0) - d_ours).max() < 1e-9  # same visits (T actions)


def test_step_samples_the_transition_matrix(grid):
    env = TabularEnv(grid.mdp)
    s0 = grid.index[(0, 1)]
    counts = np.zeros(grid.mdp.n_states)
    env.reset(seed=1)
    for _ in range(4000):
        env.reset(options={"state": s0})
        s2, r, *_ = env.step(2)
        counts[s2] += 1
    assert np.abs(counts / 4000 - grid.mdp.P[s0, 2]).max() < 0.03


def test_terminated_and_truncated():
    g = bicycle_grid()
    env = TabularEnv(g.mdp, horizon=3)
    s, _ = env.reset(seed=0)
    *_, term, trunc, _ = env.step(0)
    assert not term and not trunc
    env.step(0)
    *_, term, trunc, _ = env.step(0)
    assert trunc and not term
    env.reset(options={"state": g.index[(0, 3)]})
    _, r, term, trunc, _ = env.step(1)
    assert term and not trunc and r == 5.0
    with pytest.raises(ValueError):
        env.step(7)


def _goal_grid():
    from pipeline.mdp.grid import make_grid

    return make_grid(("S..", ".#.", "..G"), gamma=0.9, rewards={"G": 1.0}, step_reward=-0.1, slip=0.1).mdp


def test_every_space_and_array_of_the_view_counts_the_same_states():
    env = TabularEnv(_goal_grid())
    m = env.n_states
    assert m == env.mdp.n_states + 1  # the goal is terminal: the absorbing state is appended
    assert env.observation_space.n == env.state_space.n == env.pomdp_observation_space.n == m
    assert env.observation_matrix.shape == env.feature_matrix.shape == (m, m)
    assert env.transition_matrix.shape == (m, 4, m) and env.reward_matrix.shape == env.initial_state_dist.shape == (m,)


def test_absorbing_rollouts_are_the_episodes_the_arrays_describe():
    """With absorbing=True an episode runs the whole horizon: after the goal, z for ever, so it has horizon + 1
    observations, each a state of the view; its state frequencies match the arrays' occupancy."""
    mdp = _goal_grid()
    env = TabularEnv(mdp, horizon=12, absorbing=True)
    z = env.n_states - 1
    rng = np.random.default_rng(0)
    pi = np.full((env.n_states, 4), 0.25)
    counts = np.zeros(env.n_states)
    for episode in range(400):
        s, _ = env.reset(seed=episode)
        obs, done = [s], False
        while not done:
            s, _, terminated, truncated, _ = env.step(int(rng.choice(4, p=pi[s])))
            assert not terminated
            obs.append(s)
            done = truncated
        assert len(obs) == env.horizon + 1 and all(env.observation_space.contains(o) for o in obs)
        goal = next((i for i, o in enumerate(obs) if o < mdp.n_states and mdp.terminal[o]), None)
        assert goal is None or all(o == z for o in obs[goal + 1:])
        counts += np.bincount(obs, minlength=env.n_states)
    D = np.zeros((env.horizon + 1, env.n_states))  # the occupancy of the arrays, step by step
    D[0] = env.initial_state_dist
    for t in range(env.horizon):
        D[t + 1] = np.einsum("s,sa,sat->t", D[t], pi, env.transition_matrix)
    assert np.abs(counts / 400 - D.sum(0)).max() < 0.25


def test_imitation_mce_irl_trains_on_the_view_of_a_terminal_goal():
    """imitation's MCEIRL (optional: pip install imitation --no-deps, and its seals / stable-baselines3) fits a
    reward on rollouts of the absorbing view of a grid with a terminal goal."""
    pytest.importorskip("imitation")
    import torch as th
    from imitation.algorithms import mce_irl
    from imitation.rewards import reward_nets

    env = TabularEnv(_goal_grid(), horizon=12, absorbing=True)
    _, _, pi = mce_irl.mce_partition_fh(env)
    _, om = mce_irl.mce_occupancy_measures(env, pi=pi)
    net = reward_nets.BasicRewardNet(env.observation_space, env.action_space, use_action=False, use_next_state=False,
                                     use_done=False, hid_sizes=[])
    mce = mce_irl.MCEIRL(om, env, net, rng=np.random.default_rng(0), log_interval=None)
    mce.train(max_iter=5)  # the shapes agree: the reward net reads the observation matrix
    with th.no_grad():
        assert np.isfinite(net(th.eye(env.n_states), None, None, None).numpy()).all()
