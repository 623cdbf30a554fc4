"""Tabular MDPs: representation and exact solvers (gridworlds: ``grid``; Q-learning: ``qlearning``).

Conventions used throughout ``pipeline.mdp``:

* ``P[s, a, s']`` transition probabilities, ``R[s, a, s']`` transition rewards.
* Terminal states end the episode on arrival: their value is 0 and nothing is
  collected after them (``V(terminal) = 0``).  Their rows in ``P`` are
  self-loops only so that the arrays stay stochastic.
* Policies are ``pi[s, a]`` row-stochastic arrays; deterministic policies are
  ``pi[s]`` integer arrays and are converted with :func:`as_stochastic`;
  finite-horizon ones are ``pi[t, s, a]``.
* A state reward ``r(s)`` (:func:`state_reward`) is paid on leaving a live state and
  on arriving in a terminal one; :func:`state_visits` counts states the same way, so
  ``E[return] = sum_s d(s) r(s)`` for discounted and finite-horizon occupancies alike.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.special import logsumexp

# Gridworld actions, as (d_row, d_col).
UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
MOVES: tuple[tuple[int, int], ...] = ((-1, 0), (0, 1), (1, 0), (0, -1))
ACTION_NAMES: tuple[str, ...] = ("up", "right", "down", "left")


@dataclass(frozen=True)
class MDP:
    """A finite MDP ``(S, A, P, R, gamma, mu0)`` with terminal states."""

    P: np.ndarray  # indexed as P[s, a, s']
    R: np.ndarray  # indexed as R[s, a, s']
    gamma: float
    init: np.ndarray  # indexed as init[s]
    terminal: np.ndarray  # indexed as terminal[s] (bool)
    horizon: int | None = None  # episode length for envs / rollouts; solvers use gamma

    def __post_init__(self) -> None:
        n_s, n_a, n_s2 = self.P.shape
        if n_s != n_s2 or self.R.shape != self.P.shape:
            raise ValueError(f"P {self.P.shape} and R {self.R.shape} must both be [S, A, S]")
        if not np.allclose(self.P.sum(axis=2), 1.0, atol=1e-9) or (self.P < -1e-12).any():
            raise ValueError("P[s, a, :] must be probability vectors")
        if self.init.shape != (n_s,) or not np.isclose(self.init.sum(), 1.0):
            raise ValueError("init must be a probability vector over states")
        if self.terminal.shape != (n_s,) or self.terminal.dtype != bool:
            raise ValueError("terminal must be a boolean mask over states")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError("gamma must lie in [0, 1]")

    @property
    def n_states(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.P.shape[1])

    def with_reward(self, R: np.ndarray) -> MDP:
        """Same dynamics, new reward ``R[s, a, s']`` (broadcast if needed)."""
        return dataclasses.replace(self, R=np.broadcast_to(R, self.P.shape).astype(float))

    def with_gamma(self, gamma: float) -> MDP:
        return dataclasses.replace(self, gamma=float(gamma))


def state_reward(*, mdp: MDP, r: np.ndarray) -> np.ndarray:
    """Transition reward ``R[s, a, s']`` whose return is ``sum_t gamma^t r(s_t)``.

    ``r(s)`` is paid on leaving a non-terminal state and, discounted, on
    arriving in a terminal one, so ``E[return] = sum_s d(s) r(s)`` with ``d``
    the discounted state occupancy of :func:`occupancy`.
    """
    r = np.asarray(r, dtype=float)  # indexed as r[s]
    R = np.broadcast_to(r[:, None, None], mdp.P.shape).copy()
    R = R + mdp.gamma * (mdp.terminal * r)[None, None, :]
    R[mdp.terminal] = 0.0
    return R


def state_reward_of(*, mdp: MDP, atol: float = 1e-9) -> np.ndarray:
    """Inverse of :func:`state_reward`: the ``r[s]`` with ``state_reward(r) == R``.

    Live ``s``: ``r(s) = R[s, a, s']`` for live ``s'``; terminal ``t``:
    ``r(t) = (R[s, a, t] - r(s)) / gamma`` (0 at ``gamma = 0``).  Raises ``ValueError``
    where no state reward reproduces ``R`` (it depends on the action or the next state).
    """
    live, term = ~mdp.terminal, mdp.terminal
    r = np.zeros(mdp.n_states)
    r[live] = mdp.R[live][:, :, live].mean(axis=(1, 2)) if live.sum() > 0 else 0.0
    if mdp.gamma > 0 and live.any():
        r[term] = (mdp.R[live][:, :, term] - r[live][:, None, None]).mean(axis=(0, 1)) / mdp.gamma
    if not np.allclose(state_reward(mdp=mdp, r=r), mdp.R, atol=atol):
        raise ValueError("R[s, a, s'] is not a state reward (it depends on the action or s')")
    return r


def random_mdp(
    *, n_states: int, n_actions: int, gamma: float, rng: np.random.Generator, n_terminal: int = 0
) -> MDP:
    """Random dense MDP: Dirichlet transitions, Gaussian ``R[s, a, s']``."""
    P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))  # indexed as P[s, a, s']
    R = rng.normal(size=(n_states, n_actions, n_states))
    terminal = np.zeros(n_states, dtype=bool)
    terminal[n_states - n_terminal :] = True
    for t in np.flatnonzero(terminal):
        P[t] = 0.0
        P[t, :, t] = 1.0
        R[t] = 0.0
    init = np.zeros(n_states)
    init[~terminal] = 1.0 / (~terminal).sum()
    return MDP(P=P, R=R, gamma=gamma, init=init, terminal=terminal)


# ----------------------------------------------------------------------------- exact solvers


def as_stochastic(*, policy: np.ndarray, n_actions: int) -> np.ndarray:
    """Deterministic ``pi[s]`` -> one-hot ``pi[s, a]`` (stochastic input passes through)."""
    policy = np.asarray(policy)
    if policy.ndim == 2:
        return policy.astype(float)
    return np.eye(n_actions)[policy.astype(int)]


def expected_reward(*, mdp: MDP) -> np.ndarray:
    """Expected immediate reward ``r(s,a) = sum_s' P(s'|s,a) R(s,a,s')``, indexed as r[s, a]."""
    return np.einsum("sat,sat->sa", mdp.P, mdp.R)


def q_from_v(*, mdp: MDP, V: np.ndarray, r: np.ndarray | None = None) -> np.ndarray:
    """Bellman backup ``Q(s,a) = sum_s' P(s'|s,a) [R(s,a,s') + gamma (1-term(s')) V(s')]``; ``r``:
    ``expected_reward(mdp)`` where the caller has it (it does not change between sweeps)."""
    cont = np.where(mdp.terminal, 0.0, V)  # indexed as cont[s']
    Q = (expected_reward(mdp=mdp) if r is None else r) + mdp.gamma * mdp.P @ cont  # indexed as Q[s, a]
    Q[mdp.terminal] = 0.0
    return Q


def value_iteration(
    *, mdp: MDP, tol: float = 1e-12, max_iter: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal ``(Q*[s, a], V*[s])`` by iterating ``V <- max_a Q(V)`` (Bellman 1957)."""
    V = np.zeros(mdp.n_states)  # indexed as V[s]
    r = expected_reward(mdp=mdp)
    for _ in range(max_iter):
        Q = q_from_v(mdp=mdp, V=V, r=r)
        V_new = Q.max(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return q_from_v(mdp=mdp, V=V_new, r=r), V_new
        V = V_new
    return Q, V


def greedy(*, Q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Greedy ``pi[s]``: the first action within ``tol`` of ``max_a Q[s, a]``."""
    return np.argmax(Q >= Q.max(axis=1, keepdims=True) - tol, axis=1)


def policy_matrices(*, mdp: MDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(M[s, s'], r[s])`` of the Markov chain induced by ``pi`` (terminal rows zero)."""
    pi = as_stochastic(policy=policy, n_actions=mdp.n_actions)  # indexed as pi[s, a]
    M = np.einsum("sa,sat->st", pi, mdp.P)
    r = np.einsum("sa,sat,sat->s", pi, mdp.P, mdp.R)
    M[mdp.terminal] = 0.0
    r[mdp.terminal] = 0.0
    return M, r


def policy_evaluation(*, mdp: MDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``(Q_pi[s, a], V_pi[s])`` from ``V = (I - gamma M_pi)^-1 r_pi``."""
    M, r = policy_matrices(mdp=mdp, policy=policy)
    M = M * ~mdp.terminal[None, :]  # arriving in a terminal stops the sum
    V = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * M, r)  # indexed as V[s]
    return q_from_v(mdp=mdp, V=V), V


Backup = Literal["mce", "maxent2008"]


class SoftVIConvergenceWarning(RuntimeWarning):
    """Soft value iteration stopped before ``max |V_{k+1} - V_k| < tol``."""


class SoftVIConvergenceError(RuntimeError):
    """Soft value iteration did not converge and ``on_fail="raise"`` was asked."""


def soft_backup(
    *, mdp: MDP, V: np.ndarray, temperature: float = 1.0, backup: Backup = "mce"
) -> np.ndarray:
    """Soft Q-values ``Q[s, a]`` from next-state values ``V[s']`` (terminal ``V`` ignored).

    * ``"mce"`` (maximum causal entropy, Ziebart et al. 2010, eq. 9.2 of Ziebart's thesis):
      ``Q(s,a) = sum_s' P(s'|s,a) [R(s,a,s') + gamma V(s')]``, the expectation over the
      dynamics: the agent knows the dynamics but not their outcome.
    * ``"maxent2008"`` (Ziebart et al. 2008, the trajectory partition function
      ``P(xi) ~ exp(theta^T f_xi) prod P``): ``Q(s,a) = tau log sum_s' P(s'|s,a)
      exp((R(s,a,s') + gamma V(s')) / tau)``, a log-expectation-exp that lets the agent
      pick the dynamics' outcome; ``>= "mce"`` by Jensen, equal on deterministic dynamics.
    """
    if backup == "mce":
        return q_from_v(mdp=mdp, V=V)
    if backup != "maxent2008":
        raise ValueError(f"backup must be 'mce' or 'maxent2008', got {backup!r}")
    cont = np.where(mdp.terminal, 0.0, V)  # indexed as cont[s']
    X = (mdp.R + mdp.gamma * cont[None, None, :]) / temperature  # indexed as X[s, a, s']
    Q = temperature * logsumexp(X, axis=2, b=mdp.P)  # indexed as Q[s, a]
    Q[mdp.terminal] = 0.0
    return Q


def soft_max(*, Q: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """``V(s) = tau log sum_a exp(Q(s, a) / tau)`` over the last axis."""
    return temperature * logsumexp(Q / temperature, axis=-1)


def soft_value_iteration(
    *,
    mdp: MDP,
    temperature: float = 1.0,
    tol: float = 1e-10,
    max_iter: int = 100_000,
    V0: np.ndarray | None = None,
    backup: Backup = "mce",
    on_fail: Literal["warn", "raise"] = "warn",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discounted soft values and policy, iterating ``V <- tau log sum_a exp(Q(V) / tau)``.

    ``Q`` is :func:`soft_backup` (default: MCE, Ziebart et al. 2010; ``"maxent2008"``:
    Ziebart et al. 2008); ``pi(a|s) = exp((Q(s,a) - V(s)) / tau)`` (Haarnoja et al. 2017).
    At ``gamma = 1`` the values are finite only if the soft-optimal behaviour ends
    (terminal states) with bounded reward plus entropy; otherwise ``V`` grows without
    bound.  It stops once the error estimate ``delta / (1 - rate)`` (``delta`` the last
    update, ``rate`` the observed contraction) is below ``tol``, or early once that rate
    projects past ``max_iter``; non-convergence warns (:class:`SoftVIConvergenceWarning`)
    or raises (:class:`SoftVIConvergenceError`).  Returns ``(Q[s, a], V[s], pi[s, a])``.
    """
    V = np.zeros(mdp.n_states) if V0 is None else np.array(V0, dtype=float)
    deltas: list[float] = []
    window, converged = 200, False
    for k in range(max_iter):
        V_new = soft_max(Q=soft_backup(mdp=mdp, V=V, temperature=temperature, backup=backup),
                         temperature=temperature)
        V_new[mdp.terminal] = 0.0
        delta = float(np.max(np.abs(V_new - V)))
        V = V_new
        rate = min(delta / deltas[-1], 1.0) if deltas else 1.0  # contraction estimate
        if delta < tol * max(1.0 - rate, 1e-3) or delta < 1e-3 * tol:  # error ~ delta/(1-rate)
            converged = True
            break
        if not np.isfinite(delta):
            break
        deltas.append(delta)
        if k >= 2 * window and k % window == 0:  # projected iterations left to reach tol
            rate = (delta / deltas[-1 - window]) ** (1.0 / window)
            if rate >= 1.0 or np.log(tol / delta) / np.log(rate) > max_iter - k:
                break
    if not converged:
        last = deltas[-1] if deltas else np.nan
        msg = (f"soft value iteration ({backup}, gamma={mdp.gamma}) did not converge after "
               f"{len(deltas) + 1} iterations (last update {last:.3g}); "
               "at gamma = 1 the soft values may be infinite")
        if on_fail == "raise":
            raise SoftVIConvergenceError(msg)
        warnings.warn(msg, SoftVIConvergenceWarning, stacklevel=2)
    Q = soft_backup(mdp=mdp, V=V, temperature=temperature, backup=backup)
    pi = np.exp((Q - V[:, None]) / temperature)
    pi[mdp.terminal] = 1.0 / mdp.n_actions
    return Q, V, pi / pi.sum(axis=1, keepdims=True)


def soft_value_iteration_fh(
    *, mdp: MDP, horizon: int, temperature: float = 1.0, backup: Backup = "mce"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finite-horizon, time-dependent soft values (Ziebart 2010, thesis eqs. 9.1-9.3).

    ``V_T = 0``; for ``t = T-1 .. 0``: ``Q_t = soft_backup(V_{t+1})``,
    ``V_t(s) = tau log sum_a exp(Q_t(s,a) / tau)``, ``pi_t(a|s) = exp((Q_t - V_t) / tau)``.
    ``T`` actions are taken; any ``gamma`` in [0, 1] is allowed.  This is the form
    tabular-IRL libraries use for episodic problems (``imitation``'s ``mce_partition_fh``).
    Returns ``(Q[t, s, a], V[t, s]`` with ``T + 1`` rows, ``pi[t, s, a])``.
    """
    if horizon < 1:
        raise ValueError("horizon must be positive")
    n_s, n_a = mdp.n_states, mdp.n_actions
    Q = np.zeros((horizon, n_s, n_a))  # indexed as Q[t, s, a]
    V = np.zeros((horizon + 1, n_s))  # indexed as V[t, s]
    for t in reversed(range(horizon)):
        Q[t] = soft_backup(mdp=mdp, V=V[t + 1], temperature=temperature, backup=backup)
        V[t] = soft_max(Q=Q[t], temperature=temperature)
        V[t, mdp.terminal] = 0.0
    pi = np.exp((Q - V[:-1, :, None]) / temperature)  # indexed as pi[t, s, a]
    pi[:, mdp.terminal] = 1.0 / n_a
    return Q, V, pi / pi.sum(axis=2, keepdims=True)


def tilted_dynamics(
    *, mdp: MDP, Q: np.ndarray, V_next: np.ndarray, temperature: float = 1.0
) -> np.ndarray:
    """Tilted dynamics ``P~(s'|s,a) = P(s'|s,a) exp((R + gamma V(s') - Q(s,a)) / tau)``.

    ``Q`` is the ``"maxent2008"`` backup of ``V_next``.  Under the 2008 model the agent
    reaches ``s'`` as if it chose the outcome:
    ``d V(s0) / d r`` is the occupancy of ``pi`` rolled out in ``P~``, not in ``P``.
    """
    cont = np.where(mdp.terminal, 0.0, V_next)  # indexed as cont[s']
    X = (mdp.R + mdp.gamma * cont[None, None, :] - Q[:, :, None]) / temperature
    Pt = np.where(mdp.P > 0, mdp.P * np.exp(np.minimum(X, 700.0)), 0.0)  # indexed as Pt[s, a, s']
    Pt[mdp.terminal] = mdp.P[mdp.terminal]
    return Pt / Pt.sum(axis=2, keepdims=True)


def occupancy(
    *, mdp: MDP, policy: np.ndarray, horizon: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted occupancies ``d[s] = sum_t gamma^t Pr(s_t = s)`` and ``rho[s, a]``.

    Terminal states are counted on arrival and then stop (``rho[terminal] = 0``).
    Infinite horizon solves ``(I - gamma M_pi^T) d = mu0``; else sums ``t < horizon``.
    """
    pi = as_stochastic(policy=policy, n_actions=mdp.n_actions)  # indexed as pi[s, a]
    M, _ = policy_matrices(mdp=mdp, policy=pi)
    if horizon is None:
        d = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * M.T, mdp.init)
    else:
        d, p = np.zeros(mdp.n_states), mdp.init.copy()
        for t in range(horizon):
            d += mdp.gamma**t * p
            p = p @ M
    rho = d[:, None] * pi
    rho[mdp.terminal] = 0.0
    return d, rho


def occupancy_fh(
    *, mdp: MDP, policy: np.ndarray, horizon: int, P: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancies ``(d[s], rho[s, a])`` of ``T = horizon`` actions under ``pi_t``.

    ``p_0 = mu0``, ``p_{t+1}(s') = sum_{s non-terminal, a} p_t(s) pi_t(a|s) P_t(s'|s,a)``;
    ``rho(s, a) = sum_{t<T} gamma^t p_t(s) pi_t(a|s)`` (0 at terminals) and the state
    visits of :func:`state_visits`: ``d(s) = sum_{t<T} gamma^t p_t(s)`` for non-terminal
    ``s``, ``sum_{t<=T} gamma^t p_t(s)`` (arrivals) for terminal ``s``.  ``policy`` is
    ``pi[t, s, a]`` or stationary ``pi[s, a]``; ``P`` (``[s, a, s']`` or ``[t, s, a, s']``,
    default ``mdp.P``) replaces the dynamics.
    """
    n_s, n_a = mdp.n_states, mdp.n_actions
    pi = np.asarray(policy, dtype=float)
    pi = np.broadcast_to(pi, (horizon, n_s, n_a)) if pi.ndim == 2 else pi  # pi[t, s, a]
    dyn = mdp.P if P is None else np.asarray(P, dtype=float)
    dyn = np.broadcast_to(dyn, (horizon, *mdp.P.shape)) if dyn.ndim == 3 else dyn
    live = (~mdp.terminal).astype(float)  # indexed as live[s]
    p = mdp.init.astype(float)  # indexed as p[s], at time t
    d, rho = np.zeros(n_s), np.zeros((n_s, n_a))
    for t in range(horizon):
        d += mdp.gamma**t * p
        flow = (p * live)[:, None] * pi[t]  # indexed as flow[s, a]
        rho += mdp.gamma**t * flow
        p = np.einsum("sa,sat->t", flow, dyn[t])
    d += mdp.gamma**horizon * p * mdp.terminal  # arrivals at the last step
    return d, rho


def state_visits(*, mdp: MDP, rho: np.ndarray, P: np.ndarray | None = None) -> np.ndarray:
    """State counts ``d[s]`` where a state reward is paid (see :func:`state_reward`).

    Non-terminal ``s``: ``d(s) = sum_a rho(s, a)`` (paid on leaving); terminal ``s``:
    arrivals ``d(s) = mu0(s) + gamma sum_{s',a} rho(s', a) P(s|s', a)`` (the Bellman flow).
    The same formula serves expert and learner, discounted or finite-horizon, so a
    feature on a terminal state is counted identically on both sides;
    ``E[return of r] = sum_s d(s) r(s)``.  ``P`` (``[s, a, s']``) replaces the dynamics.
    """
    dyn = mdp.P if P is None else P
    arrivals = mdp.init + mdp.gamma * np.einsum("sa,sat->t", rho, dyn)  # indexed as [s]
    return np.where(mdp.terminal, arrivals, rho.sum(axis=1))


def finite_horizon_vi(*, mdp: MDP, horizon: int) -> np.ndarray:
    """Time-indexed optimal ``Q[t, s, a]`` for an episode of ``horizon`` steps."""
    Q = np.zeros((horizon, mdp.n_states, mdp.n_actions))  # indexed as Q[t, s, a]
    V = np.zeros(mdp.n_states)
    for t in reversed(range(horizon)):
        Q[t] = q_from_v(mdp=mdp, V=V)
        V = Q[t].max(axis=1)
    return Q


def normalised(*, rho: np.ndarray) -> np.ndarray:
    """``rho / sum(rho)``."""
    return rho / rho.sum()


def occupancy_gap(*, rho_a: np.ndarray, rho_b: np.ndarray) -> float:
    """L1 distance between two occupancy measures, each normalised to sum 1."""
    return float(np.abs(normalised(rho=rho_a) - normalised(rho=rho_b)).sum())

