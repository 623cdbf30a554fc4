"""A ``gymnasium.Env`` view of any :class:`~pipeline.mdp.tabular.MDP`.

Besides the gymnasium API the env exposes the model arrays that tabular-IRL
libraries read (the seals ``TabularModelPOMDP`` attributes that ``imitation``'s
``mce_partition_fh`` / ``mce_occupancy_measures`` / ``MCEIRL`` use):

* ``transition_matrix``: ``P[s, a, s']``, shape ``(S, A, S)``;
* ``reward_matrix``: state reward ``r[s]``, shape ``(S,)`` (:func:`state_reward_of`);
  ``reward_matrix_sa`` ``(S, A)`` and ``reward_matrix_sas`` ``(S, A, S)`` beside it;
* ``initial_state_dist``: ``mu0[s]``, shape ``(S,)``;
* ``horizon``: ``int | None``, the episode length (``truncated`` after it);
* ``observation_matrix`` and ``feature_matrix``: identity, shape ``(S, S)``;
* ``state_dim`` = ``n_states`` = ``obs_dim`` = ``S``, ``action_dim`` = ``n_actions`` = ``A``;
  ``state_space`` = ``observation_space`` = ``Discrete(S)``; ``terminal`` mask ``(S,)``.

Under gymnasium 1.x read them via ``env.unwrapped``.  ``reward_matrix`` exists only
for MDPs whose reward is a state reward (``ValueError`` otherwise, e.g. gridworlds
built with an action-dependent reward).  Peer libraries know no terminal states: ours
are absorbing self-loops in ``transition_matrix`` (mask in ``terminal``), and a peer
pays ``reward_matrix[s]`` at every step of its fixed horizon, so its returns equal ours
only on MDPs without terminal states (seals' RiskyPath, CliffWorld) or with zero
reward on them.  The tests check shapes and run a peer-style finite-horizon soft
Bellman recursion on these attributes alone; the libraries themselves are not installed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pipeline.mdp.tabular import MDP, expected_reward, state_reward_of


class TabularEnv(gym.Env[int, int]):
    """Discrete-state, discrete-action env sampling ``s' ~ P[s, a, :]``.

    ``step`` returns the gymnasium 5-tuple; ``terminated`` on arrival in a
    terminal state, ``truncated`` once ``horizon`` steps have been taken.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, mdp: MDP, *, horizon: int | None = None) -> None:
        self.mdp = mdp
        self._horizon = horizon if horizon is not None else mdp.horizon
        self.observation_space = spaces.Discrete(mdp.n_states)
        self.action_space = spaces.Discrete(mdp.n_actions)
        self._state = 0
        self._t = 0

    # model arrays read by tabular-IRL libraries (see the module docstring) -------------
    @property
    def transition_matrix(self) -> np.ndarray:
        """``P[s, a, s']``, shape ``(S, A, S)``."""
        return self.mdp.P

    @property
    def reward_matrix(self) -> np.ndarray:
        """State reward ``r[s]``, shape ``(S,)``; ``ValueError`` if ``R`` is not one."""
        return state_reward_of(mdp=self.mdp)

    @property
    def reward_matrix_sa(self) -> np.ndarray:
        """Expected reward ``R[s, a] = sum_s' P[s, a, s'] R[s, a, s']``, shape ``(S, A)``."""
        return expected_reward(mdp=self.mdp)

    @property
    def reward_matrix_sas(self) -> np.ndarray:
        """Full transition reward ``R[s, a, s']``, shape ``(S, A, S)``."""
        return self.mdp.R

    @property
    def initial_state_dist(self) -> np.ndarray:
        """``mu0[s]``, shape ``(S,)``."""
        return self.mdp.init

    @property
    def horizon(self) -> int | None:
        return self._horizon

    @property
    def terminal(self) -> np.ndarray:
        """Terminal-state mask, shape ``(S,)`` (absorbing rows in ``transition_matrix``)."""
        return self.mdp.terminal

    @property
    def observation_matrix(self) -> np.ndarray:
        """Identity ``O[s, o]``, shape ``(S, S)``: observations are states."""
        return np.eye(self.mdp.n_states)

    @property
    def feature_matrix(self) -> np.ndarray:
        """One-hot state features, shape ``(S, S)``."""
        return np.eye(self.mdp.n_states)

    @property
    def state_dim(self) -> int:
        return self.mdp.n_states

    @property
    def n_states(self) -> int:
        return self.mdp.n_states

    @property
    def action_dim(self) -> int:
        return self.mdp.n_actions

    @property
    def n_actions(self) -> int:
        return self.mdp.n_actions

    @property
    def obs_dim(self) -> int:
        return self.mdp.n_states

    @property
    def state_space(self) -> spaces.Discrete:
        return self.observation_space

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
            if not self.observation_space.contains(int(options["state"])):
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
        s2 = int(self.np_random.choice(self.mdp.n_states, p=self.mdp.P[s, a]))
        reward = float(self.mdp.R[s, a, s2])
        self._state = s2
        self._t += 1
        terminated = bool(self.mdp.terminal[s2])
        truncated = self._horizon is not None and self._t >= self._horizon and not terminated
        return s2, reward, terminated, bool(truncated), {}
