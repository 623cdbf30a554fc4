"""Losses and estimators as pure, documented functions."""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from scipy.special import gammaln


def bradley_terry_loss(r_chosen: torch.Tensor, r_rejected: torch.Tensor) -> torch.Tensor:
    """Reward-model loss of Bradley & Terry (1952) as used by Christiano et al. (2017) and
    Ouyang et al. (2022): L = -mean log sigmoid(r(x, y_w) - r(x, y_l)).
    Shapes: (B,), (B,) -> scalar."""
    return -F.logsigmoid(r_chosen - r_rejected).mean()


def bon_kl(n: int | np.ndarray) -> np.ndarray:
    """Analytic KL(best-of-n || base) = log n - (n - 1) / n (Stiennon et al. 2020, appendix;
    an upper bound, exact for continuous rewards without ties: Beirami et al. 2024)."""
    n = np.asarray(n, dtype=float)
    return np.log(n) - (n - 1) / n


def bon_weights(pool_size: int, n: int) -> np.ndarray:
    """Probability that the i-th smallest of ``pool_size`` items is the maximum of a uniformly
    random n-subset: w_i = C(i-1, n-1) / C(N, n), i = 1..N (zero for i < n). Shape (N,)."""
    if not 1 <= n <= pool_size:
        raise ValueError(f"n must be in [1, {pool_size}], got {n}")
    i = np.arange(1, pool_size + 1)
    log_w = np.full(pool_size, -np.inf)
    ok = i >= n
    k = i[ok] - 1
    log_w[ok] = (gammaln(k + 1) - gammaln(n) - gammaln(k - n + 2)) - (
        gammaln(pool_size + 1) - gammaln(n + 1) - gammaln(pool_size - n + 1))
    return np.exp(log_w)


def bon_estimate(selection_scores: np.ndarray, values: np.ndarray, n: int) -> float:
    """Unbiased estimate of E[value of the best-of-n sample], best by ``selection_scores``, from a
    pool of N >= n samples of one prompt, averaging over every n-subset of the pool at once
    (Gao et al. 2023, appendix; Nakano et al. 2021). Shapes: (N,), (N,) -> scalar.
    Ties in the selection score are broken by position, which is harmless when tied samples
    are the same response (so have the same value)."""
    order = np.argsort(selection_scores, kind="stable")
    return float(np.dot(bon_weights(len(order), n), values[order]))


def bon_selection_probs(selection_scores: np.ndarray, n: int, replacement: bool = True) -> np.ndarray:
    """Probability that each pool item (in pool order) is the one best-of-n selects, under the rule
    ``bon_estimate`` uses: rank the pool by score, ties broken by position (a later item ranks higher;
    stable sort), and take the highest-ranked of n items. With replacement (n i.i.d. draws from the pool's
    empirical distribution, the plug-in of Beirami et al. 2024): q_i = (r_i/N)^n - ((r_i - 1)/N)^n; without
    (a uniform n-subset, the mixture ``bon_estimate`` averages over): q_i = C(r_i - 1, n - 1) / C(N, n);
    r_i is the rank of item i (1 = lowest). Shape (N,) -> (N,), summing to 1."""
    N = len(selection_scores)
    if not 1 <= n <= (np.inf if replacement else N):
        raise ValueError(f"n must be >= 1 (and <= the pool size {N} without replacement), got {n}")
    order = np.argsort(selection_scores, kind="stable")
    if replacement:
        r = np.arange(1, N + 1, dtype=float)
        w = (r / N) ** n - ((r - 1) / N) ** n
    else:
        w = bon_weights(N, n)
    q = np.empty(N)
    q[order] = w
    return q


def bon_kl_exact(selection_scores: np.ndarray, responses: Sequence[Hashable], n: int,
                 replacement: bool = True) -> float:
    """Exact KL(best-of-n || base) of one prompt's pool (Beirami et al. 2024, "Theoretical guarantees on
    the best-of-n alignment policy"): the base is the pool's empirical distribution over *distinct*
    responses, p_j = c_j / N; best-of-n puts q_j on response j, the sum of ``bon_selection_probs`` over its
    copies, and KL = sum_j q_j log(q_j / p_j). When the copies of each response share one score and
    distinct responses do not tie this is q_j = F_j^n - F_{j-1}^n, F the CDF of p over responses ordered
    by score. Ties between *different* responses are broken by pool position, exactly as in
    ``bon_estimate``, so tied responses are not merged into one and the selected distribution is the one
    whose values the estimator averages. With replacement (default) this is the plug-in estimate of the
    policy's best-of-n KL and never exceeds ``bon_kl(n)`` = log n - (n-1)/n (equal only in the limit of a
    pool of distinct responses); ``replacement=False`` gives the KL of the pool mixture that
    ``bon_estimate`` weights (log(N / c_top) at n = N, above the bound for a distinct top response).
    Shapes: (N,), (N,) -> scalar (nats); 0 at n = 1."""
    if len(responses) != len(selection_scores):
        raise ValueError(f"responses ({len(responses)}) and selection_scores ({len(selection_scores)}) "
                         "differ in length")
    q_item = bon_selection_probs(np.asarray(selection_scores, dtype=float), n, replacement)
    q: dict[Hashable, float] = {}
    c: dict[Hashable, int] = {}
    for y, qi in zip(responses, q_item):
        q[y] = q.get(y, 0.0) + float(qi)
        c[y] = c.get(y, 0) + 1
    N = len(responses)
    return max(0.0, float(sum(qy * math.log(qy * N / c[y]) for y, qy in q.items() if qy > 0)))


def r_squared(y: np.ndarray, pred: np.ndarray) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot (NaN when y is constant)."""
    ss_tot = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")


FIT_R2_FLOOR = 0.8  # a fit whose R^2 (on the points with KL > 0) is below this is "no fit", not numbers


def fit_failure(alpha: float, beta: float, r2: float, n_points: int) -> str | None:
    """Why a fitted Gao curve is not a fit, or None when it is one: fewer than 3 points with KL > 0, the
    wrong sign (alpha <= 0: no gain at small KL; beta <= 0: no turn, so no peak), or R^2 below
    ``FIT_R2_FLOOR``."""
    if n_points < 3:
        return f"{n_points} points with KL > 0 (needs 3)"
    if not alpha > 0 or not beta > 0:
        return f"wrong sign (alpha {alpha:+.3f}, beta {beta:+.3f})"
    if not r2 >= FIT_R2_FLOOR:
        return f"R^2 {r2:.2f} < {FIT_R2_FLOOR}"
    return None


def _fit(d: np.ndarray, gain: np.ndarray, second: np.ndarray) -> tuple[float, float, float, int]:
    """Least squares of gain = alpha d - beta second on the points with d > 0: the anchor (0, 0) that a
    through-origin model fits exactly would inflate R^2 (a smoke-run RM: 0.963 with it, -2.11 without)."""
    keep = d > 0
    X = np.stack([d[keep], -second[keep]], 1)
    if keep.sum() < 2:
        return float("nan"), float("nan"), float("nan"), int(keep.sum())
    coef, *_ = np.linalg.lstsq(X, gain[keep], rcond=None)
    return float(coef[0]), float(coef[1]), r_squared(gain[keep], X @ coef), int(keep.sum())


def fit_bon_curve(d: np.ndarray, gain: np.ndarray) -> dict[str, Any]:
    """Least-squares fit of Gao et al.'s best-of-n form gain(d) = d (alpha - beta d), d = sqrt(KL),
    gain = gold(d) - gold(0), on the points with d > 0. Returns alpha, beta, R^2 (those points), the peak
    d* = alpha / (2 beta), ``fit`` (bool) and ``no_fit`` (``fit_failure``'s reason, or None)."""
    d, gain = np.asarray(d, dtype=float), np.asarray(gain, dtype=float)
    alpha, beta, r2, n = _fit(d, gain, d**2)
    peak_d = alpha / (2 * beta) if beta > 0 else float("inf")
    why = fit_failure(alpha, beta, r2, n)
    return {"alpha": alpha, "beta": beta, "r2": r2, "peak_d": peak_d, "fit": why is None, "no_fit": why}


def fit_rl_curve(d: np.ndarray, gain: np.ndarray) -> dict[str, Any]:
    """Least-squares fit of Gao et al.'s RL form gain(d) = d (alpha - beta log d) on d > 0. Returns alpha,
    beta, R^2, the peak d* = exp(alpha / beta - 1), ``fit`` and ``no_fit`` as ``fit_bon_curve``."""
    d, gain = np.asarray(d, dtype=float), np.asarray(gain, dtype=float)
    second = np.where(d > 0, d * np.log(np.where(d > 0, d, 1.0)), 0.0)
    alpha, beta, r2, n = _fit(d, gain, second)
    peak_d = math.exp(alpha / beta - 1) if beta > 0 else float("inf")
    why = fit_failure(alpha, beta, r2, n)
    return {"alpha": alpha, "beta": beta, "r2": r2, "peak_d": peak_d, "fit": why is None, "no_fit": why}


# --- PPO for language models (stage `ppo`) -------------------------------------------------------------------------


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int | None = None) -> torch.Tensor:
    """Mean of ``x`` over the entries where ``mask`` is 1 (over ``dim``, or all). Shapes: (B, L), (B, L)."""
    if dim is None:
        return (x * mask).sum() / mask.sum().clamp(min=1)
    return (x * mask).sum(dim) / mask.sum(dim).clamp(min=1)


def masked_var(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Unbiased variance of ``x`` over the masked entries (Bessel-corrected). Shapes: (B, L), (B, L) -> scalar."""
    mean = masked_mean(x, mask)
    n = mask.sum()
    return ((x - mean) ** 2 * mask).sum() / (n - 1).clamp(min=1)


def whiten(x: torch.Tensor, mask: torch.Tensor, shift_mean: bool = True, eps: float = 1e-8) -> torch.Tensor:
    """Advantage whitening over the masked entries: (x - mean) / sqrt(var + eps); with ``shift_mean=False``
    the mean is added back (only the scale changes; used for rewards). Zero outside the mask.
    Shapes: (B, L), (B, L) -> (B, L). (Huang et al. 2024, "The N+ implementation details of RLHF with PPO".)"""
    mean, var = masked_mean(x, mask), masked_var(x, mask)
    out = (x - mean) * torch.rsqrt(var + eps)
    if not shift_mean:
        out = out + mean
    return out * mask


def gae(rewards: torch.Tensor, values: torch.Tensor, mask: torch.Tensor, gamma: float = 1.0,
        lam: float = 0.95) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016) along each response:
    delta_t = r_t + gamma V_{t+1} - V_t, A_t = delta_t + gamma lam A_{t+1}, returns R_t = A_t + V_t,
    with V and A zero past the end of the response (right padding; the episode ends at its last token).
    Shapes: rewards, values, mask (B, L) -> advantages (B, L), returns (B, L), zero outside the mask."""
    rewards, values = rewards * mask, values * mask
    B, L = rewards.shape
    adv = torch.zeros_like(rewards)
    last = torch.zeros(B, dtype=rewards.dtype, device=rewards.device)
    for t in reversed(range(L)):
        next_v = values[:, t + 1] if t + 1 < L else torch.zeros_like(last)
        delta = rewards[:, t] + gamma * next_v - values[:, t]
        last = (delta + gamma * lam * last) * mask[:, t]
        adv[:, t] = last
    return adv, (adv + values) * mask


def kl_k1(logp: torch.Tensor, logq: torch.Tensor) -> torch.Tensor:
    """k1 estimator of KL(p || q) from samples x ~ p: log p(x) - log q(x). Unbiased, can be negative
    (Schulman 2020, "Approximating KL divergence"). Shapes: (...), (...) -> (...)."""
    return logp - logq


def kl_k3(logp: torch.Tensor, logq: torch.Tensor) -> torch.Tensor:
    """k3 estimator of KL(p || q) from samples x ~ p: (r - 1) - log r with r = q(x) / p(x).
    Unbiased (E_p[r] = 1) and non-negative sample by sample (Schulman 2020). Shapes: (...), (...) -> (...)."""
    log_r = logq - logp
    return torch.expm1(log_r) - log_r


def clipped_policy_loss(logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor, mask: torch.Tensor,
                        clip: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's clipped surrogate (Schulman et al. 2017), as a loss to minimise:
    L = mean_t max(-A_t rho_t, -A_t clip(rho_t, 1 - eps, 1 + eps)), rho_t = exp(log pi - log pi_old).
    Shapes: (B, L) x 4 -> (loss scalar, clip fraction scalar: share of tokens where the clipped term is active)."""
    ratio = torch.exp(logp - old_logp)
    unclipped = -advantages * ratio
    clipped = -advantages * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
    loss = masked_mean(torch.maximum(unclipped, clipped), mask)
    clipfrac = masked_mean((clipped > unclipped).float(), mask)
    return loss, clipfrac


def clipped_value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor,
                       clip: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's clipped value loss (Schulman et al. 2017 code; Huang et al. 2024):
    L = 1/2 mean_t max((V_t - R_t)^2, (V_old,t + clip(V_t - V_old,t, -eps, eps) - R_t)^2).
    Shapes: (B, L) x 4 -> (loss scalar, value clip fraction scalar)."""
    v_clipped = old_values + torch.clamp(values - old_values, -clip, clip)
    l1, l2 = (values - returns) ** 2, (v_clipped - returns) ** 2
    return 0.5 * masked_mean(torch.maximum(l1, l2), mask), masked_mean((l2 > l1).float(), mask)


def explained_variance(values: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor) -> float:
    """1 - Var(R - V) / Var(R) over the masked entries: 1 is a perfect value function, <= 0 no better
    than a constant. Shapes: (B, L) x 3 -> float."""
    var_r = masked_var(returns, mask)
    return float("nan") if var_r <= 0 else float(1.0 - masked_var(returns - values, mask) / var_r)


def adaptive_kl_coef(coef: float, kl: float, target: float, n_steps: int, horizon: int) -> float:
    """Ziegler et al. (2019)'s proportional KL controller: e = clip(KL / target - 1, -0.2, 0.2),
    beta <- beta (1 + e n_steps / horizon), with n_steps the samples of this update."""
    error = float(np.clip(kl / target - 1.0, -0.2, 0.2))
    return coef * (1.0 + error * n_steps / horizon)


def dpo_loss(policy_chosen: torch.Tensor, policy_rejected: torch.Tensor, ref_chosen: torch.Tensor,
             ref_rejected: torch.Tensor, beta: float, loss_type: str = "sigmoid") -> tuple[torch.Tensor, torch.Tensor]:
    """Direct Preference Optimization (Rafailov et al. 2023):
    L = -mean log sigmoid(beta * ((log pi(y_w) - log ref(y_w)) - (log pi(y_l) - log ref(y_l)))),
    or IPO (Azar et al. 2023): mean (h - 1/(2 beta))^2 with h the same log-ratio difference (unscaled).
    Inputs are sequence log-probabilities, each (B,). Returns (loss, implicit reward margin (B,)),
    the margin being beta * h (DPO's implicit reward r = beta log pi/ref)."""
    h = (policy_chosen - ref_chosen) - (policy_rejected - ref_rejected)
    if loss_type == "sigmoid":
        loss = -F.logsigmoid(beta * h).mean()
    elif loss_type == "ipo":
        loss = ((h - 1.0 / (2.0 * beta)) ** 2).mean()
    else:
        raise ValueError(f"loss_type must be 'sigmoid' or 'ipo', got {loss_type!r}")
    return loss, beta * h.detach()
