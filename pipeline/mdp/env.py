"""A ``gymnasium.Env`` view of any :class:`~pipeline.mdp.tabular.MDP`, readable by its peers.

Besides the gymnasium API the env exposes the model arrays that tabular-IRL libraries read
(seals' ``TabularModelPOMDP``, used by ``imitation``'s ``mce_partition_fh`` /
``mce_occupancy_measures`` / ``MCEIRL``), in a *peer-faithful* encoding of terminal states:

* ``transition_matrix`` ``P'[s, a, s']``, ``reward_matrix`` (state reward) ``r'[s]``,
  ``initial_state_dist`` ``mu0'[s]``, over ``S' = S + 1`` states when the MDP has terminal
  states (``S`` without).  Peers know no terminal states: they pay ``r'(s)`` plus the entropy of
  the action choice at every step of a fixed horizon.  So each terminal ``g`` moves, whatever
  the action, to one extra absorbing state ``z = S`` and pays ``r(g) - log A`` there (its
  arrival reward; the ``log A`` cancels the entropy of ``A`` identical actions), and ``z``
  pays ``-log A`` for ever: its soft value is 0.  Soft values computed on these arrays the
  peer's way (``V_H = 0``, ``Q_t = r' + gamma P' V_{t+1}``, ``V_t = logsumexp_a Q_t``) equal
  ours (:func:`~pipeline.mdp.tabular.soft_value_iteration`) on live states; ``V'(g) = r(g)``.
  One boundary remains: we pay a terminal's arrival reward even on the horizon's last step, a
  state-reward peer cannot, so finite-horizon values agree exactly only where terminals pay 0.
* ``horizon``: finite, never ``None``: the MDP's (or the constructor's) episode length, else
  :func:`peer_horizon`, long enough that the peer's values equal our discounted / terminating
  soft values to 1e-12.  ``step`` truncates after it.
* ``terminal(state, n_actions_taken)``: seals' method (``n_actions_taken >= horizon``: peer
  episodes have a fixed length); our mask of terminal states is ``terminal_mask``.
* ``observation_matrix`` / ``feature_matrix`` identity ``(S', S')``; ``n_states`` =
  ``state_dim`` = ``obs_dim`` = ``S'``, ``n_actions`` = ``action_dim`` = ``A``;
  ``observation_space`` = ``state_space`` = ``pomdp_state_space`` = ``pomdp_observation_space`` =
  ``Discrete(S')``: one state count for every space and array, so a peer that sizes its reward net from the
  observation space reads the observation matrix with it; ``reward_matrix_sa`` ``(S, A)`` and
  ``reward_matrix_sas`` ``(S, A, S)``: our own arrays.

Wrapped envs: gymnasium 1.x wrappers (``TimeLimit``, anything ``gym.make`` adds) do not forward
attributes, so hand peers ``env.unwrapped`` (or read ``env.get_wrapper_attr("horizon")``), and
give ``TimeLimit`` ``max_episode_steps = env.unwrapped.horizon`` so sampled episodes and the
peer's horizon agree.  ``step`` keeps our semantics by default: it ends (``terminated``) on arrival in
a terminal and never visits ``z``.  With ``absorbing=True`` it runs the episodes the arrays describe: a
terminal moves to ``z`` whatever the action, ``z`` absorbs (reward 0 after the arrival reward), and an
episode ends only at the horizon (``truncated``), so a rollout has ``horizon + 1`` observations, as a peer
fitting occupancies (``imitation``'s MCEIRL) counts them.  ``reward_matrix`` exists
only for MDPs whose reward is a state reward (``ValueError`` otherwise).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pipeline.mdp.tabular import MDP, SoftVIConvergenceError, expected_reward, soft_value_iteration, state_reward_of

FALLBACK_HORIZON = 100  # where no soft-optimal behaviour ends (gamma = 1, no terminal states)


def peer_transitions(*, mdp: MDP) -> tuple[np.ndarray, np.ndarray]:
    """``(P'[s, a, s'], mu0'[s])``: terminals lead to an absorbing ``z`` (module docstring)."""
    if not mdp.terminal.any():
        return mdp.P, mdp.init
    n, n_a = mdp.n_states, mdp.n_actions
    P = np.zeros((n + 1, n_a, n + 1))  # indexed as P[s, a, s']
    P[:n, :, :n] = mdp.P
    P[np.flatnonzero(mdp.terminal)] = 0.0
    P[np.flatnonzero(mdp.terminal), :, n] = 1.0
    P[n, :, n] = 1.0
    return P, np.append(mdp.init, 0.0)


def peer_reward(*, mdp: MDP) -> np.ndarray:
    """State reward ``r'[s]`` of the view: ``r(g) - log A`` at terminals, ``-log A`` at ``z``."""
    r = state_reward_of(mdp=mdp)  # indexed as r[s]
    if not mdp.terminal.any():
        return r
    log_a = np.log(mdp.n_actions)
    return np.append(np.where(mdp.terminal, r - log_a, r), -log_a)


def peer_horizon(*, mdp: MDP, tol: float = 1e-12, cap: int = 100_000) -> int:
    """Horizon at which finite-horizon soft values are within ``tol`` of the stationary ones.

    ``rho`` = ``gamma`` times the spectral radius of the soft-optimal chain on live states;
    the tail after ``H`` steps is at most ``rho^H scale / (1 - rho)``.  ``FALLBACK_HORIZON``
    where soft values diverge.
    """
    try:
        _, _, pi = soft_value_iteration(mdp=mdp, on_fail="raise")
    except SoftVIConvergenceError:
        return FALLBACK_HORIZON
    live = ~mdp.terminal
    M = np.einsum("sa,sat->st", pi, mdp.P)[np.ix_(live, live)]  # indexed as M[s, s']
    rho = mdp.gamma * (float(np.max(np.abs(np.linalg.eigvals(M)))) if live.any() else 0.0)
    if rho <= 0.0:
        return 1
    if rho >= 1.0:
        return FALLBACK_HORIZON
    scale = 1.0 + float(np.abs(mdp.R).max()) + np.log(mdp.n_actions)
    return int(min(cap, max(1, np.ceil(np.log(tol * (1.0 - rho) / scale) / np.log(rho)))))


class TabularEnv(gym.Env[int, int]):
    """Discrete-state, discrete-action env sampling ``s' ~ P[s, a, :]``.

    ``step`` returns the gymnasium 5-tuple; ``terminated`` on arrival in a terminal
    state, ``truncated`` once ``horizon`` steps have been taken.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, mdp: MDP, *, horizon: int | None = None, absorbing: bool = False) -> None:
        self.mdp, self.absorbing = mdp, absorbing
        given = horizon if horizon is not None else mdp.horizon
        self._horizon = int(given) if given is not None else peer_horizon(mdp=mdp)
        self._P, self._init = peer_transitions(mdp=mdp)
        self._view_space = spaces.Discrete(self._P.shape[0])
        self.observation_space = self._view_space
        self.action_space = spaces.Discrete(mdp.n_actions)
        self._state = 0
        self._t = 0

    # model arrays read by tabular-IRL libraries (see the module docstring) -------------
    @property
    def transition_matrix(self) -> np.ndarray:
        """``P'[s, a, s']``, shape ``(S', A, S')``."""
        return self._P

    @property
    def reward_matrix(self) -> np.ndarray:
        """State reward ``r'[s]``, shape ``(S',)``; ``ValueError`` if ``R`` is not one."""
        return peer_reward(mdp=self.mdp)

    @property
    def reward_matrix_sa(self) -> np.ndarray:
        """Our expected reward ``R[s, a] = sum_s' P[s, a, s'] R[s, a, s']``, shape ``(S, A)``."""
        return expected_reward(mdp=self.mdp)

    @property
    def reward_matrix_sas(self) -> np.ndarray:
        """Our transition reward ``R[s, a, s']``, shape ``(S, A, S)``."""
        return self.mdp.R

    @property
    def initial_state_dist(self) -> np.ndarray:
        """``mu0'[s]``, shape ``(S',)``."""
        return self._init

    @property
    def horizon(self) -> int:
        return self._horizon

    def terminal(self, state: int, n_actions_taken: int) -> bool:
        """seals' test: peer episodes end after ``horizon`` actions, whatever the state."""
        return n_actions_taken >= self._horizon

    @property
    def terminal_mask(self) -> np.ndarray:
        """Our terminal-state mask, shape ``(S,)``."""
        return self.mdp.terminal

    @property
    def observation_matrix(self) -> np.ndarray:
        """Identity ``O[s, o]``, shape ``(S', S')``: observations are states."""
        return np.eye(self.n_states)

    @property
    def feature_matrix(self) -> np.ndarray:
        """One-hot state features, shape ``(S', S')``."""
        return np.eye(self.n_states)

    @property
    def n_states(self) -> int:
        return int(self._P.shape[0])

    @property
    def state_dim(self) -> int:
        return self.n_states

    @property
    def obs_dim(self) -> int:
        return self.n_states

    @property
    def n_actions(self) -> int:
        return self.mdp.n_actions

    @property
    def action_dim(self) -> int:
        return self.mdp.n_actions

    @property
    def state_space(self) -> spaces.Discrete:
        return self._view_space

    @property
    def pomdp_state_space(self) -> spaces.Discrete:
        return self._view_space

    @property
    def pomdp_observation_space(self) -> spaces.Discrete:
        return self._view_space

    @property
    def state(self) -> int:
        return self._state

    # gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        """Sample ``s0 ~ mu0``; ``options={"state": s}`` starts in ``s`` instead."""
        super().reset(seed=seed)
        if options and "state" in options:
            if not 0 <= int(options["state"]) < self.mdp.n_states:
                raise ValueError(f"invalid start state {options['state']!r}")
            self._state = int(options["state"])
        else:
            self._state = int(self.np_random.choice(self.mdp.n_states, p=self.mdp.init))
        self._t = 0
        return self._state, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}")
        s, a = self._state, int(action)
        if self.absorbing and (s == self.mdp.n_states or self.mdp.terminal[s]):  # on to z, and z absorbs
            s2, reward = self.n_states - 1, 0.0
        else:
            s2 = int(self.np_random.choice(self.mdp.n_states, p=self.mdp.P[s, a]))
            reward = float(self.mdp.R[s, a, s2])
        self._state = s2
        self._t += 1
        terminated = not self.absorbing and bool(self.mdp.terminal[s2])
        truncated = self._t >= self._horizon and not terminated
        return s2, reward, terminated, bool(truncated), {}
