"""Tabular GAIL (Ho & Ermon 2016): imitation by matching the expert's occupancy measure through a discriminator."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.mdp.tabular import MDP, occupancy, occupancy_gap, policy_evaluation


@dataclass
class GailResult:
    policy: np.ndarray  # indexed as pi[s, a]
    logits: np.ndarray  # discriminator logits, indexed as z[s, a]
    gaps: list[float] = field(default_factory=list)


def gail(
    *,
    mdp: MDP,
    expert_rho: np.ndarray,
    rng: np.random.Generator,
    iters: int = 150,
    batch: int = 2000,
    disc_steps: int = 5,
    disc_lr: float = 0.05,
    policy_lr: float = 0.1,
) -> GailResult:
    """Generative adversarial imitation (Ho & Ermon 2016) with a tabular discriminator.

    ``D(s, a) = sigmoid(z[s, a])`` ascends ``E_E[log D] + E_pi[log(1 - D)]`` (Adam)
    on minibatches of ``(s, a)`` drawn from the two (exact) occupancy measures;
    the policy takes a natural-gradient step ``pi <- pi exp(eta A_pi)`` with
    ``A_pi`` evaluated exactly under the reward ``-log(1 - D)``.
    """
    n_s, n_a = mdp.n_states, mdp.n_actions
    pi = np.full((n_s, n_a), 1.0 / n_a)
    z = np.zeros((n_s, n_a))  # indexed as z[s, a]
    m, v, k = np.zeros_like(z), np.zeros_like(z), 0
    p_E = (expert_rho / expert_rho.sum()).ravel()
    gaps = []
    for _ in range(iters):
        _, rho = occupancy(mdp=mdp, policy=pi)
        gaps.append(occupancy_gap(rho_a=rho, rho_b=expert_rho))
        p_pi = (rho / rho.sum()).ravel()
        for _ in range(disc_steps):
            n_E = np.bincount(rng.choice(p_E.size, size=batch, p=p_E), minlength=p_E.size)
            n_pi = np.bincount(rng.choice(p_pi.size, size=batch, p=p_pi), minlength=p_pi.size)
            D = 1.0 / (1.0 + np.exp(-z.ravel()))
            grad = ((n_E * (1 - D) - n_pi * D) / batch).reshape(n_s, n_a)
            k += 1
            m = 0.9 * m + 0.1 * grad
            v = 0.999 * v + 0.001 * grad**2
            z = z + disc_lr * (m / (1 - 0.9**k)) / (np.sqrt(v / (1 - 0.999**k)) + 1e-8)
        reward = np.logaddexp(0.0, z)  # -log(1 - D) = softplus(z), indexed as r[s, a]
        Q, V = policy_evaluation(mdp=mdp.with_reward(reward[:, :, None]), policy=pi)
        logits = np.log(pi) + policy_lr * (Q - V[:, None])
        pi = np.exp(logits - logits.max(axis=1, keepdims=True))
        pi /= pi.sum(axis=1, keepdims=True)
    _, rho = occupancy(mdp=mdp, policy=pi)
    gaps.append(occupancy_gap(rho_a=rho, rho_b=expert_rho))
    return GailResult(policy=pi, logits=z, gaps=gaps)
