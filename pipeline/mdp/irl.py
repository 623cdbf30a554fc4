"""Inverse RL on tabular MDPs: LP-IRL and MCE IRL (and the MaxEnt 2008 form); tabular GAIL is ``gail.py``.

Rewards are not identifiable from behaviour (shaping, scaling and constant
shifts all leave the optimal policy alone), so results are judged on the
behaviour they induce: optimality of the expert, and occupancy measures.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from pipeline.mdp.gail import gail
from pipeline.mdp.grid import Grid, make_grid
from pipeline.mdp.tabular import (
    MDP,
    Backup,
    SoftVIConvergenceError,
    occupancy,
    occupancy_fh,
    occupancy_gap,
    soft_value_iteration,
    soft_value_iteration_fh,
    state_reward,
    state_visits,
    tilted_dynamics,
    value_iteration,
)

# 6x6 world without terminals: '~' water (bad), 'G' goal (good), '.'/'S' plain.
IRL_LAYOUT = ("......", ".~~...", ".~~.~.", "....~G", "S...~.", "......")
IRL_KINDS = (".S", "~", "G")


def irl_grid(*, gamma: float = 0.9, slip: float = 0.1) -> Grid:
    """The 6x6 IRL world; no terminal states, start bottom-left."""
    return make_grid(IRL_LAYOUT, gamma=gamma, terminal_kinds="", slip=slip)


def kind_features(*, grid: Grid, kinds: tuple[str, ...] = IRL_KINDS) -> np.ndarray:
    """One-hot cell-type features ``phi[s, k]``."""
    return np.array([[float(k in group) for group in kinds] for k in grid.kinds])


def soft_expert(
    *, mdp: MDP, features: np.ndarray, theta: np.ndarray, horizon: int | None = None,
    backup: Backup = "mce",
) -> np.ndarray:
    """Soft-optimal ``pi[s, a]`` (``pi[t, s, a]`` with a horizon) for ``r = phi theta``."""
    m = mdp.with_reward(state_reward(mdp=mdp, r=features @ theta))
    if horizon is None:
        return soft_value_iteration(mdp=m, backup=backup, on_fail="raise")[2]
    return soft_value_iteration_fh(mdp=m, horizon=horizon, backup=backup)[2]


# ----------------------------------------------------------------------------- LP IRL


def lp_irl(*, mdp: MDP, expert: np.ndarray, r_max: float = 1.0, l1: float = 0.1) -> np.ndarray:
    """Linear-programming IRL (Ng & Russell 2000, section 3.2) for a state reward ``r[s]``.

    With ``G = (I - gamma P_pi)^-1`` and ``D_a(s) = (P_pi(s) - P_a(s)) G``:
    maximise ``sum_s min_{a != pi(s)} D_a(s) r - l1 |r|_1`` subject to
    ``D_a(s) r >= 0`` (the expert's action is optimal) and ``|r| <= r_max``.
    """
    if mdp.terminal.any():
        raise ValueError("lp_irl expects an MDP without terminal states")
    n, n_a = mdp.n_states, mdp.n_actions
    expert = np.asarray(expert, dtype=int)  # indexed as expert[s]
    P_pi = mdp.P[np.arange(n), expert]  # indexed as P_pi[s, s']
    G = np.linalg.inv(np.eye(n) - mdp.gamma * P_pi)
    rows, t_rows = [], []
    for s in range(n):
        for a in range(n_a):
            if a == expert[s]:
                continue
            D = (P_pi[s] - mdp.P[s, a]) @ G  # indexed as D[s'']
            rows.append(np.concatenate([-D, np.zeros(2 * n)]))  # -D r <= 0
            t = np.zeros(3 * n)
            t[:n], t[n + s] = -D, 1.0  # t_s - D r <= 0
            t_rows.append(t)
    eye, zero = np.eye(n), np.zeros((n, n))
    abs_rows = np.block([[eye, zero, -eye], [-eye, zero, -eye]])  # |r| <= u
    A_ub = np.vstack([np.array(rows), np.array(t_rows), abs_rows])
    c = np.concatenate([np.zeros(n), -np.ones(n), l1 * np.ones(n)])
    bounds = [(-r_max, r_max)] * n + [(None, None)] * n + [(0, None)] * n
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(A_ub.shape[0]), bounds=bounds, method="highs")
    if not res.success:
        raise RuntimeError(f"LP-IRL failed: {res.message}")
    return res.x[:n]


def expert_margin(*, mdp: MDP, r: np.ndarray, expert: np.ndarray) -> np.ndarray:
    """``Q(s, expert(s)) - max_a Q(s, a)`` under the state reward ``r`` (<= 0; 0 = optimal)."""
    Q, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=r)))
    return Q[np.arange(mdp.n_states), expert] - Q.max(axis=1)


def strict_share(*, mdp: MDP, r: np.ndarray, expert: np.ndarray, tol: float = 1e-6) -> float:
    """Share of states where the expert's action beats every other by more than ``tol``."""
    Q, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=r)))
    rest = Q.copy()
    rest[np.arange(mdp.n_states), expert] = -np.inf
    return float(np.mean(Q[np.arange(mdp.n_states), expert] - rest.max(axis=1) > tol))


# ----------------------------------------------------------------------------- MCE IRL


@dataclass
class MCEResult:
    theta: np.ndarray  # indexed as theta[k]
    policy: np.ndarray  # indexed as pi[s, a], or pi[t, s, a] with a horizon
    gaps: list[float] = field(default_factory=list)  # occupancy L1 gap per accepted step
    feature_gap: float = 0.0  # |mu_E - mu_theta|_1 in expected (discounted) counts
    nll: float = 0.0  # negative log-likelihood of the expert, per episode
    converged: bool = False  # stop_reason is "tolerance" or "stagnated"
    stop_reason: str = "max_iter"  # "tolerance", "stagnated", "line_search" or "max_iter"


@dataclass
class _Fit:
    nll: float
    grad: np.ndarray  # indexed as grad[k]
    policy: np.ndarray
    rho: np.ndarray  # learner's occupancy in the real dynamics, indexed as rho[s, a]
    V: np.ndarray | None  # warm start for the next soft VI


def _soft_fit(
    *, mdp: MDP, features: np.ndarray, mu_E: np.ndarray, theta: np.ndarray,
    horizon: int | None, backup: Backup, V0: np.ndarray | None, vi_tol: float = 1e-10,
) -> _Fit:
    """NLL ``mu0^T V_theta - theta^T mu_E`` and its gradient ``mu_theta - mu_E``."""
    m = mdp.with_reward(state_reward(mdp=mdp, r=features @ theta))
    if horizon is None:
        Q, V, pi = soft_value_iteration(mdp=m, V0=V0, backup=backup, tol=vi_tol, on_fail="raise")
        V_start, V_warm = V, V
        P_model = mdp.P if backup == "mce" else tilted_dynamics(mdp=m, Q=Q, V_next=V)
        d_model, _ = occupancy(mdp=dataclasses.replace(mdp, P=P_model), policy=pi)
        _, rho = occupancy(mdp=mdp, policy=pi)
    else:
        Q, V, pi = soft_value_iteration_fh(mdp=m, horizon=horizon, backup=backup)
        V_start, V_warm = V[0], None
        P_model = (mdp.P if backup == "mce" else
                   np.stack([tilted_dynamics(mdp=m, Q=Q[t], V_next=V[t + 1])
                             for t in range(horizon)]))
        d_model, _ = occupancy_fh(mdp=mdp, policy=pi, horizon=horizon, P=P_model)
        _, rho = occupancy_fh(mdp=mdp, policy=pi, horizon=horizon)
    nll = float(mdp.init @ V_start - theta @ mu_E)
    return _Fit(nll=nll, grad=features.T @ d_model - mu_E, policy=pi, rho=rho, V=V_warm)


def mce_irl(
    *,
    mdp: MDP,
    features: np.ndarray,
    expert_rho: np.ndarray,
    horizon: int | None = None,
    backup: Backup = "mce",
    theta0: np.ndarray | None = None,
    iters: int = 200,
    gtol: float = 3e-8,
    memory: int = 10,
    vi_tol: float = 1e-10,
    window: int = 10,
) -> MCEResult:
    """Maximum causal entropy IRL (Ziebart, Bagnell & Dey 2010) for a state reward ``phi theta``.

    The learner is the soft-optimal policy of :func:`soft_value_iteration` (discounted,
    ``horizon=None``, to ``vi_tol``) or :func:`soft_value_iteration_fh` (``T = horizon``
    actions).  The expert's discounted log-likelihood ``sum_{s,a} rho_E(s,a) log pi_theta(a|s)``
    equals ``theta^T mu_E - mu0^T V_theta`` (telescoping), concave, with gradient
    ``mu_E - mu_theta``, ``mu = sum_s d(s) phi(s)`` and ``d`` the :func:`state_visits` of
    each side (terminal arrivals counted on both).  No ``(1 - gamma)`` factor: any
    ``gamma`` in [0, 1] works.  Minimised by L-BFGS (Nocedal 1980) with a backtracking
    line search that also backs off where soft VI diverges (``gamma = 1``).

    The NLL is only as exact as soft VI (``eps_f = vi_tol`` plus rounding), so the Armijo test
    is relaxed by ``2 eps_f`` (Berahas, Byrd & Nocedal 2019).  Stops (``stop_reason``):
    ``"tolerance"``, ``max |gradient| < gtol``; ``"stagnated"``, at the accuracy floor:
    ``max |gradient|`` has not improved by 1% in ``window`` steps while the step's predicted
    decrease ``-grad^T step`` is below ``1e3 eps_f`` (the gradient is only as exact as soft VI,
    the expert's included, so a residual no reward removes remains); ``"line_search"``, no step
    accepted; ``"max_iter"``.  ``converged`` is true for the first two.

    ``backup="maxent2008"`` fits Ziebart et al. (2008), ``P(xi) ~ exp(theta^T f_xi) prod P``,
    by exact maximum likelihood: ``mu_theta`` is then taken in the tilted dynamics
    (:func:`tilted_dynamics`); the paper's Algorithm 1 rolls its policy out in ``P``
    instead, which is not this gradient on stochastic dynamics.
    """
    if (mdp.init[mdp.terminal] > 0).any():
        raise ValueError("mce_irl expects no initial mass on terminal states")
    if horizon is None and mdp.gamma == 1.0 and not mdp.terminal.any():
        raise ValueError("gamma = 1 without terminal states needs a horizon")
    mu_E = features.T @ state_visits(mdp=mdp, rho=expert_rho)  # indexed as mu_E[k]
    theta = np.zeros(features.shape[1]) if theta0 is None else np.array(theta0, dtype=float)
    objective = _Objective(mdp=mdp, features=features, mu_E=mu_E, horizon=horizon, backup=backup,
                           vi_tol=vi_tol)
    cur = objective(theta)
    if cur is None:
        raise SoftVIConvergenceError(
            "soft values diverge at theta0 (gamma = 1 lets the learner loiter for ever); pass "
            "theta0 whose state rewards are below -log(n_actions), or a horizon")
    return _lbfgs(objective=objective, theta=theta, cur=cur, expert_rho=expert_rho, iters=iters,
                  gtol=gtol, memory=memory, window=window)


@dataclass
class _Objective:
    """The NLL and gradient of :func:`_soft_fit` as a function of ``theta``.

    Soft VI is warm-started from ``V``, the soft values of the last accepted step
    (:func:`_lbfgs` sets it): nearby thetas have nearby soft values, so fewer sweeps are needed.
    """

    mdp: MDP
    features: np.ndarray
    mu_E: np.ndarray  # indexed as mu_E[k]
    horizon: int | None
    backup: Backup
    vi_tol: float
    V: np.ndarray | None = None

    def __call__(self, theta: np.ndarray) -> _Fit | None:
        """The fit at ``theta``, or ``None`` where soft VI diverges (the line search backs off)."""
        try:
            return _soft_fit(mdp=self.mdp, features=self.features, mu_E=self.mu_E, theta=theta,
                             horizon=self.horizon, backup=self.backup, V0=self.V, vi_tol=self.vi_tol)
        except SoftVIConvergenceError:
            return None


@dataclass
class _Curvature:
    """The last ``memory`` L-BFGS curvature pairs: ``s`` a step in theta, ``y`` its gradient change."""

    memory: int
    s_hist: list[np.ndarray] = field(default_factory=list)
    y_hist: list[np.ndarray] = field(default_factory=list)

    def keep(self, *, s: np.ndarray, y: np.ndarray) -> None:
        """Store the pair where ``s^T y > 0``: only then is the inverse-Hessian update positive definite."""
        if s @ y > 1e-12:
            self.s_hist[:] = [*self.s_hist, s][-self.memory:]
            self.y_hist[:] = [*self.y_hist, y][-self.memory:]

    def clear(self) -> None:
        self.s_hist.clear()
        self.y_hist.clear()


def _lbfgs(
    *, objective: _Objective, theta: np.ndarray, cur: _Fit, expert_rho: np.ndarray, iters: int,
    gtol: float, memory: int, window: int,
) -> MCEResult:
    """L-BFGS on the NLL from ``theta`` (fit ``cur``), stopping as :func:`mce_irl` describes."""
    gaps = [occupancy_gap(rho_a=cur.rho, rho_b=expert_rho)]
    pairs = _Curvature(memory=memory)
    best = [float(np.max(np.abs(cur.grad)))]  # best max |gradient| so far, per step
    reason = "max_iter"
    for _ in range(iters):
        if np.max(np.abs(cur.grad)) < gtol:
            reason = "tolerance"
            break
        step, slope = _search_direction(grad=cur.grad, pairs=pairs)
        eps_f = _nll_accuracy(fit=cur, theta=theta, mu_E=objective.mu_E, horizon=objective.horizon,
                              vi_tol=objective.vi_tol)
        if _stagnated(best=best, window=window, slope=slope, eps_f=eps_f):
            reason = "stagnated"
            break
        t, new = _line_search(objective=objective, theta=theta, cur=cur, step=step, slope=slope,
                              eps_f=eps_f)
        if new is None:
            reason = "line_search"
            break
        s = t * step
        pairs.keep(s=s, y=new.grad - cur.grad)
        theta, cur, objective.V = theta + s, new, new.V
        gaps.append(occupancy_gap(rho_a=cur.rho, rho_b=expert_rho))
        best.append(min(best[-1], float(np.max(np.abs(cur.grad)))))
    return MCEResult(theta=theta, policy=cur.policy, gaps=gaps,
                     feature_gap=float(np.abs(cur.grad).sum()), nll=cur.nll,
                     converged=reason in ("tolerance", "stagnated"), stop_reason=reason)


def _search_direction(*, grad: np.ndarray, pairs: _Curvature) -> tuple[np.ndarray, float]:
    """The L-BFGS step ``-H grad`` and its slope ``grad^T step``.

    With no curvature pairs yet ``H = I``, and the step is scaled to ``max |step| <= 1`` so the
    first line search starts at a sensible length.  Where the step is not a descent direction
    the pairs are dropped and the step restarts from the negative gradient.
    """
    step = -_two_loop(grad=grad, s_hist=pairs.s_hist, y_hist=pairs.y_hist)
    if not pairs.s_hist:
        step /= max(1.0, float(np.max(np.abs(step))))
    slope = float(grad @ step)
    if slope >= 0:  # not a descent direction: restart from the gradient
        pairs.clear()
        step, slope = -grad, -float(grad @ grad)
    return step, slope


def _stagnated(*, best: list[float], window: int, slope: float, eps_f: float) -> bool:
    """At the accuracy floor: no 1% gain in ``max |gradient|`` over ``window`` steps, and the
    predicted decrease ``-slope`` within ``1e3 eps_f`` (the NLL is that close to its optimum)."""
    stuck = len(best) > window and best[-1] > 0.99 * best[-1 - window]
    return stuck and -slope < 1e3 * eps_f


def _line_search(
    *, objective: _Objective, theta: np.ndarray, cur: _Fit, step: np.ndarray, slope: float,
    eps_f: float,
) -> tuple[float, _Fit | None]:
    """Relaxed Armijo backtracking: ``(t, fit at theta + t step)``, or ``(t, None)`` if none passed.

    The sufficient-decrease test allows ``2 eps_f`` of slack for the inexact NLL; a step where
    soft VI diverges counts as a failure and is halved like any other.
    """
    t, new = 1.0, None
    for _ in range(40):
        new = objective(theta + t * step)
        if new is not None and new.nll <= cur.nll + 1e-4 * t * slope + 2 * eps_f:
            break
        t, new = t / 2, None
    return t, new


def _nll_accuracy(
    *, fit: _Fit, theta: np.ndarray, mu_E: np.ndarray, horizon: int | None, vi_tol: float
) -> float:
    """Absolute accuracy ``eps_f`` of the NLL: soft VI's tolerance plus summation rounding."""
    scale = 1.0 + abs(fit.nll + float(theta @ mu_E)) + abs(float(theta @ mu_E))
    rounding = 4 * np.finfo(float).eps * (horizon or 10) * scale
    return (vi_tol if horizon is None else 0.0) + rounding


def _two_loop(
    *, grad: np.ndarray, s_hist: list[np.ndarray], y_hist: list[np.ndarray]
) -> np.ndarray:
    """L-BFGS two-loop recursion: ``H grad`` for the inverse-Hessian estimate ``H``."""
    q, alphas = grad.copy(), []
    for s, y in zip(reversed(s_hist), reversed(y_hist)):
        a = (s @ q) / (y @ s)
        alphas.append(a)
        q -= a * y
    if s_hist:
        q *= (s_hist[-1] @ y_hist[-1]) / (y_hist[-1] @ y_hist[-1])
    for (s, y), a in zip(zip(s_hist, y_hist), reversed(alphas)):
        q += (a - (y @ q) / (y @ s)) * s
    return q


# ----------------------------------------------------------------------------- the demo


def lp_tolerance(*, mdp: MDP, r_max: float, rel: float = 1e-6) -> float:
    """Optimality tolerance for Q-margins: ``rel`` of the value scale ``r_max / (1 - gamma)``.

    The LP's constraints ``D_a(s) r >= 0`` hold to the solver's feasibility tolerance
    (HiGHS: 1e-7 on scaled rows), and Q-margins are ``gamma D r``; an absolute threshold
    ignores that the margins grow with ``r_max`` and ``1 / (1 - gamma)``.
    """
    return rel * r_max / (1.0 - mdp.gamma)


def irl_experiment(*, seed: int = 0) -> dict[str, object]:
    """LP-IRL, MCE IRL and GAIL on :data:`IRL_LAYOUT`; returns the numbers."""
    grid = irl_grid()
    mdp = grid.mdp
    phi = kind_features(grid=grid)
    theta_true = np.array([0.0, -2.0, 2.0])
    # LP-IRL: deterministic optimal expert for the true reward.
    Q_true, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=phi @ theta_true)))
    expert_det = np.argmax(Q_true, axis=1)
    r_max = 1.0
    r_lp = lp_irl(mdp=mdp, expert=expert_det, r_max=r_max)
    margin = expert_margin(mdp=mdp, r=r_lp, expert=expert_det)
    tol = lp_tolerance(mdp=mdp, r_max=r_max)
    # MCE IRL and GAIL: a soft-optimal (MCE) expert.
    pi_E = soft_expert(mdp=mdp, features=phi, theta=theta_true)
    _, rho_E = occupancy(mdp=mdp, policy=pi_E)
    _, rho_uniform = occupancy(mdp=mdp, policy=np.full_like(pi_E, 1.0 / mdp.n_actions))
    me = mce_irl(mdp=mdp, features=phi, expert_rho=rho_E)
    ga = gail(mdp=mdp, expert_rho=rho_E, rng=np.random.default_rng(seed))
    _, rho_me = occupancy(mdp=mdp, policy=me.policy)
    _, rho_ga = occupancy(mdp=mdp, policy=ga.policy)
    return {
        "lp_irl": {"reward": r_lp.tolist(), "min_expert_margin": float(margin.min()),
                   "tolerance": tol, "expert_optimal": bool(margin.min() >= -tol),
                   "strictly_optimal_share": strict_share(mdp=mdp, r=r_lp, expert=expert_det)},
        "mce": {"theta": me.theta.tolist(), "occupancy_gap": me.gaps[-1],
                "feature_gap": me.feature_gap, "converged": me.converged, "gap_curve": me.gaps},
        "gail": {"occupancy_gap_start": ga.gaps[0], "occupancy_gap_end": ga.gaps[-1],
                 "gap_curve": ga.gaps},
        "uniform_occupancy_gap": occupancy_gap(rho_a=rho_uniform, rho_b=rho_E),
        "_arrays": {"rho_E": rho_E, "rho_mce": rho_me, "rho_gail": rho_ga, "r_lp": r_lp,
                    "grid": grid},
    }
