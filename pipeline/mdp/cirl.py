"""Cooperative IRL (Hadfield-Menell et al. 2016) and the off-switch game (2017).

CIRL: the human knows the reward parameter theta, the robot only has a
prior; both maximise the same reward.  With theta hidden from the robot the
game reduces to a POMDP over ``(s, theta)`` whose "coordinator" picks, each
step, a human decision rule ``delta: theta -> a_H`` and a robot action; the
robot's belief is updated from the observed ``a_H``.  We solve it exactly by
enumerating decision rules over a short horizon.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.special import expit
from scipy.stats import norm


@dataclass(frozen=True)
class CirlGame:
    """Finite two-player game with shared reward ``R[s, a_H, a_R, theta]``."""

    R: np.ndarray  # indexed as R[s, a_H, a_R, theta]
    next_state: np.ndarray  # deterministic, indexed as next_state[s, a_H, a_R]
    prior: np.ndarray  # indexed as prior[theta]
    horizon: int
    robot_noop: int = 0
    human_labels: tuple[str, ...] = ()
    robot_labels: tuple[str, ...] = ()
    theta_labels: tuple[str, ...] = ()


def detour_game() -> CirlGame:
    """Human walks to the door (step 0), then the robot fetches one object (step 1).

    theta in {A, B}: which object the human wants.  Human moves at s=0:
    'straight' (10 | 10), 'via A' (9 | 6), 'via B' (6 | 9) under (theta=A | B);
    robot at s=1: 'fetch A' (10 | 0), 'fetch B' (0 | 10).  A demonstrator goes
    straight whatever theta is, which tells the robot nothing.
    """
    n_s, n_h, n_r = 3, 3, 3  # s: 0 human's move, 1 robot's move, 2 done
    R = np.zeros((n_s, n_h, n_r, 2))  # indexed as R[s, a_H, a_R, theta]
    R[0, :, :, :] = np.array([[10.0, 10.0], [9.0, 6.0], [6.0, 9.0]])[:, None, :]
    R[1, :, 1, :] = [10.0, 0.0]
    R[1, :, 2, :] = [0.0, 10.0]
    nxt = np.zeros((n_s, n_h, n_r), dtype=int)
    nxt[0], nxt[1], nxt[2] = 1, 2, 2
    return CirlGame(R=R, next_state=nxt, prior=np.array([0.5, 0.5]), horizon=2,
                    human_labels=("straight", "via A", "via B"),
                    robot_labels=("wait", "fetch A", "fetch B"), theta_labels=("A", "B"))


def solve_cirl(
    *, game: CirlGame, fixed_rule: np.ndarray | None = None
) -> tuple[float, dict]:
    """Exact value and plan of the reduced POMDP (coordinator over ``(s, belief)``).

    ``V_t(s, b) = max_{delta, a_R} sum_th b(th) R[s, delta(th), a_R, th]
    + sum_{a_H} P_b(a_H) V_{t+1}(s', b_{a_H})``, with ``b_{a_H}`` the posterior
    given the observed human action.  ``fixed_rule[t, s, theta]`` fixes the
    human instead (the robot then best-responds).
    """
    n_s, n_h, n_r, n_th = game.R.shape
    rules = list(itertools.product(range(n_h), repeat=n_th))
    plan: dict = {}

    @cache
    def value(t: int, s: int, belief: tuple[float, ...]) -> float:
        if t == game.horizon:
            return 0.0
        b = np.array(belief)
        cands = [tuple(fixed_rule[t, s])] if fixed_rule is not None else rules
        best, arg = -np.inf, None
        for rule in cands:
            for a_r in range(n_r):
                v = float(sum(b[th] * game.R[s, rule[th], a_r, th] for th in range(n_th)))
                for a_h in set(rule):
                    mask = np.array([rule[th] == a_h for th in range(n_th)], dtype=float)
                    p = float((b * mask).sum())
                    if p > 0:
                        post = tuple(np.round(b * mask / p, 12))
                        v += p * value(t + 1, int(game.next_state[s, a_h, a_r]), post)
                if v > best + 1e-12:
                    best, arg = v, (rule, a_r)
        plan[(t, s, belief)] = arg
        return best

    root = tuple(np.round(game.prior, 12))
    return value(0, 0, root), plan


def demonstrator_rule(*, game: CirlGame) -> np.ndarray:
    """Human acting as if alone (robot always no-op): ``rule[t, s, theta]``."""
    n_s, n_h, n_r, n_th = game.R.shape
    rule = np.zeros((game.horizon, n_s, n_th), dtype=int)
    for th in range(n_th):
        V = np.zeros(n_s)
        for t in reversed(range(game.horizon)):
            Q = game.R[:, :, game.robot_noop, th] + V[game.next_state[:, :, game.robot_noop]]
            rule[t, :, th] = np.argmax(Q, axis=1)
            V = Q.max(axis=1)
    return rule


def human_reward(*, game: CirlGame, rule: np.ndarray) -> float:
    """Expected reward of the human's own step-0 move under ``rule`` (robot idle)."""
    return float(sum(game.prior[th] * game.R[0, rule[th], game.robot_noop, th]
                     for th in range(len(game.prior))))


def cirl_experiment() -> dict[str, object]:
    """Pedagogic (CIRL-optimal) human vs demonstration-only human."""
    game = detour_game()
    v_ped, plan_ped = solve_cirl(game=game)
    demo = demonstrator_rule(game=game)
    v_demo, _ = solve_cirl(game=game, fixed_rule=demo)
    root = tuple(np.round(game.prior, 12))
    rule_ped, _ = plan_ped[(0, 0, root)]
    rule_demo = tuple(int(x) for x in demo[0, 0])
    h_ped = human_reward(game=game, rule=np.array(rule_ped))
    h_demo = human_reward(game=game, rule=np.array(rule_demo))
    label = game.theta_labels
    return {
        "pedagogic_human": {label[th]: game.human_labels[a] for th, a in enumerate(rule_ped)},
        "demonstrator_human": {label[th]: game.human_labels[a] for th, a in enumerate(rule_demo)},
        "joint_value_pedagogic": v_ped,
        "joint_value_demonstrator": v_demo,
        "human_reward_pedagogic": h_ped,
        "human_reward_demonstrator": h_demo,
        "robot_value_pedagogic": v_ped - h_ped,
        "robot_value_demonstrator": v_demo - h_demo,
    }


# ----------------------------------------------------------------------------- off-switch game


def human_policy(*, u: np.ndarray, temperature: float) -> np.ndarray:
    """``pi_H(U)``: probability the human lets the robot act. 0 temperature = rational."""
    u = np.asarray(u, dtype=float)
    if temperature == 0:
        return (u > 0).astype(float)
    return expit(u / temperature)


def delta_discrete(*, values: np.ndarray, probs: np.ndarray, temperature: float = 0.0) -> float:
    """``Delta = E[pi_H(U) U] - max(E[U], 0)`` for a discrete belief over U (HM 2017, Thm 1)."""
    wait = float(np.sum(probs * human_policy(u=values, temperature=temperature) * values))
    return wait - max(float(np.sum(probs * values)), 0.0)


def delta_uniform(*, low: float, high: float) -> float:
    """Rational human, ``U ~ Uniform[low, high]``: ``E[max(U, 0)] - max(E[U], 0)``."""
    e_pos = (max(high, 0.0) ** 2 - max(low, 0.0) ** 2) / (2 * (high - low))
    return e_pos - max((low + high) / 2, 0.0)


def delta_gaussian(*, mean: float, std: float, temperature: float = 0.0) -> float:
    """``Delta`` for ``U ~ N(mean, std^2)``; closed form if rational, else quadrature.

    Rational: ``E[max(U, 0)] = mean Phi(mean/std) + std phi(mean/std)``.
    """
    if std == 0:
        return float(human_policy(u=np.array(mean), temperature=temperature) * mean) - max(mean, 0.0)
    if temperature == 0:
        z = mean / std
        return float(mean * norm.cdf(z) + std * norm.pdf(z)) - max(mean, 0.0)
    z = np.linspace(-12.0, 12.0, 24_001)  # trapezoid rule on the standardised utility
    u = mean + std * z
    wait = float(np.trapezoid(norm.pdf(z) * human_policy(u=u, temperature=temperature) * u, z))
    return wait - max(mean, 0.0)


def delta_monte_carlo(
    *, samples: np.ndarray, rng: np.random.Generator, temperature: float = 0.0
) -> float:
    """Play the off-switch game on sampled utilities ``U``.

    ``w(a)`` (wait): the human, seeing U, allows the action with prob ``pi_H(U)``
    (payoff U) or switches the robot off (payoff 0); compare with the best of
    acting now (payoff U) and switching off (0).
    """
    allowed = rng.random(samples.shape) < human_policy(u=samples, temperature=temperature)
    wait = float(np.mean(np.where(allowed, samples, 0.0)))
    return wait - max(float(np.mean(samples)), 0.0)


def offswitch_experiment(*, seed: int = 0, n_mc: int = 200_000) -> dict[str, object]:
    """Delta for U ~ U[-40, 60], MC check, and Delta over (std, temperature)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-40, 60, size=n_mc)
    stds = np.linspace(0.0, 5.0, 26)
    temps = [0.0, 0.5, 1.0, 2.0, 4.0]
    grid = {str(t): [delta_gaussian(mean=1.0, std=s, temperature=t) for s in stds] for t in temps}
    return {
        "uniform_-40_60": {"analytic": delta_uniform(low=-40, high=60),
                           "monte_carlo": delta_monte_carlo(samples=u, rng=rng),
                           "n_samples": n_mc},
        "point_mass_delta": delta_discrete(values=np.array([3.0]), probs=np.array([1.0])),
        "gaussian_mean": 1.0,
        "stds": stds.tolist(),
        "delta_by_temperature": grid,
    }
