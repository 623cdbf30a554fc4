"""Maximum causal entropy (Ziebart 2010) against MaxEnt (Ziebart 2008) on RiskyPath.

Both models make the demonstrator soft-optimal; they differ in who owns the dice.

* MCE, ``Q(s,a) = r(s) + E_{s'}[V(s')]``: the agent picks actions, nature picks
  outcomes; the policy is the maximum causal entropy one (Ziebart, Bagnell & Dey 2010).
* MaxEnt 2008, ``P(xi) ~ exp(theta^T f_xi) prod P``, whose backward pass is
  ``Q(s,a) = r(s) + log E_{s'}[exp V(s')]``: a log-expectation-exp that acts as if the
  agent could choose the outcome of its own coin flips (Ziebart 2010, section 6.2.3).

By Jensen the 2008 ``Q`` is never lower; on deterministic dynamics they coincide.
RiskyPath (seals, ``seals/RiskyPath-v0``) makes the gap stark: from ``s0`` the safe
action reaches the goal ``s2`` (reward 1) in two steps, the risky one in one step with
probability 1/2 and otherwise falls into ``s3`` (reward -100) for good.  The MCE
demonstrator all but never gambles; the 2008 model prices the risky action by its good
branch alone and takes it most of the time.  Fitting each model to the same MCE
demonstrations shows the consequence for IRL: the 2008 fit must explain a safe expert
with a reward that is not the true one (see :func:`mce_vs_2008_experiment`).
"""

from __future__ import annotations

import numpy as np

from pipeline.mdp.irl import mce_irl
from pipeline.mdp.tabular import MDP, Backup, occupancy_fh, occupancy_gap, soft_value_iteration_fh, state_reward

SAFE, RISKY = 0, 1
RISKY_REWARD = np.array([0.0, 0.0, 1.0, -100.0])  # indexed as r[s]
RISKY_HORIZON = 5
BACKUPS: tuple[Backup, ...] = ("mce", "maxent2008")


def risky_path(*, reward: np.ndarray = RISKY_REWARD) -> MDP:
    """seals' RiskyPath: 4 states, 2 actions, state reward, horizon 5, undiscounted.

    ``s0 -safe-> s1 -safe-> s2``; ``s0 -risky-> s2 or s3`` (1/2 each); ``s1 -risky-> s1``;
    ``s2`` and ``s3`` absorb (no terminal states: the reward keeps being paid).
    """
    P = np.zeros((4, 2, 4))  # indexed as P[s, a, s']
    P[0, SAFE, 1] = 1.0
    P[0, RISKY, [2, 3]] = 0.5
    P[1, SAFE, 2] = 1.0
    P[1, RISKY, 1] = 1.0
    P[[2, 3], :, [2, 3]] = 1.0
    init = np.array([1.0, 0.0, 0.0, 0.0])
    mdp = MDP(P=P, R=np.zeros_like(P), gamma=1.0, init=init,
              terminal=np.zeros(4, dtype=bool), horizon=RISKY_HORIZON)
    return mdp.with_reward(state_reward(mdp=mdp, r=reward))


def behaviour(*, mdp: MDP, pi: np.ndarray, reward: np.ndarray) -> dict[str, float]:
    """``P(risky | s0, t=0)``, expected true return and ``P(s3)`` at the end, in ``P``."""
    horizon = pi.shape[0]
    d, _ = occupancy_fh(mdp=mdp, policy=pi, horizon=horizon)
    p = mdp.init.copy()
    for t in range(horizon):
        p = np.einsum("s,sa,sat->t", p, pi[t], mdp.P)
    return {"p_risky": float(pi[0, 0, RISKY]), "expected_return": float(d @ reward),
            "p_end_in_s3": float(p[3])}


def mce_vs_2008_experiment() -> dict[str, object]:
    """Forward (true reward) and inverse (fit to MCE demonstrations) comparison."""
    mdp = risky_path()
    T = RISKY_HORIZON
    forward: dict[str, dict[str, float]] = {}
    policies: dict[str, np.ndarray] = {}
    for backup in BACKUPS:
        Q, V, pi = soft_value_iteration_fh(mdp=mdp, horizon=T, backup=backup)
        policies[backup] = pi
        forward[backup] = {"Q_safe": float(Q[0, 0, SAFE]), "Q_risky": float(Q[0, 0, RISKY]),
                           **behaviour(mdp=mdp, pi=pi, reward=RISKY_REWARD)}
    # Inverse: one-hot state features, exact occupancy of the MCE demonstrator.
    phi = np.eye(mdp.n_states)
    _, rho_E = occupancy_fh(mdp=mdp, policy=policies["mce"], horizon=T)
    inverse: dict[str, dict[str, object]] = {}
    for backup in BACKUPS:
        fit = mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, horizon=T, backup=backup)
        _, rho = occupancy_fh(mdp=mdp, policy=fit.policy, horizon=T)
        theta = fit.theta - fit.theta[0]  # rewards are known up to a constant per step
        inverse[backup] = {"theta_minus_theta_s0": theta.round(4).tolist(),
                           "occupancy_gap_in_true_dynamics": occupancy_gap(rho_a=rho, rho_b=rho_E),
                           "own_model_feature_gap": fit.feature_gap, "converged": fit.converged,
                           **behaviour(mdp=mdp, pi=fit.policy, reward=RISKY_REWARD)}
    return {"reward": RISKY_REWARD.tolist(), "horizon": T, "forward": forward,
            "inverse_from_mce_demos": inverse,
            "_arrays": {"policies": policies}}
