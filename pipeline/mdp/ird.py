"""Inverse reward design (Hadfield-Menell et al. 2017) on the lava gridworld.

The designer wrote a proxy reward ``w~`` that works in the *training* MDP
(dirt, grass, target).  IRD treats ``w~`` as evidence about the true ``w*``:

    P(w~ | w*) = exp(beta w*^T phi~(w~)) / Z~(w*),   Z~(w) = int exp(beta w^T phi~(w')) dw'

with ``phi~(w)`` the feature counts of the agent's behaviour for ``w`` in training;
``Z~`` is approximated by sampling proxies, the prior is uniform on ``[-1, 1]^4`` and
the posterior is sampled by importance resampling.  Lava never occurs in training, so
the posterior over its weight stays at the prior.  Two risk-averse planners use the
posterior samples ``w_i`` in the test MDP (both are run and reported side by side):

* the lecture's equation, a worst case *per state*: plan with
  ``r(s) = min_i w_i^T phi(s)`` (:func:`per_state_worst_case_path`);
* the project's trajectory form, the paper's risk-averse trajectory optimisation:
  ``argmax_xi min_i w_i^T (phi(xi) - c)`` (:func:`risk_averse_path`), with ``c = 0``
  (reported as "plain") or, the default, ``c = phi~(w~)``.

Deviations from the lecture (1, 4) and from the paper (2, 3), and why:

1. **Trajectory instead of per-state worst case, offset by ``c = phi~(w~)``.**  The
   per-state minimum takes every feature's posterior spread at face value: grass,
   whose weight training bounds only from above, gets a per-state worst case about as
   low as lava's prior minimum, so that planner cannot tell lava from grass and cuts
   through lava on maps where that is shorter (``rlhf mdp ird`` prints its lava share
   and target reach beside the others).  Rewards are known only up to such
   offsets, and the worst case over a whole path is dominated by samples that rescale
   the well-known features.  Subtracting the features of the behaviour the designer
   approved in training cancels what training did pin down, so the minimum is driven
   by the feature that is new at test time (lava): that planner avoids lava on every
   test map and keeps the proxy's behaviour where nothing is new.
2. **Candidate paths.**  The trajectory argmax runs over the paths optimal for the
   proxy or for some posterior sample, not over every path of the horizon.
3. **Likelihood from optimal, not MaxEnt, trajectories.**  The paper's ``phi~(w)`` is
   an expectation under ``P(xi) ~ exp(w^T phi(xi))`` (``likelihood="maxent"``,
   :func:`maxent_features`); the default is the feature count of the optimal
   (finite-horizon VI) plan, the agent that is deployed; ``beta = 4`` in the
   likelihood still softens the evidence.  At the proxies' scale (weights in
   [-1, 1], against an entropy of up to log 4 per step) the MaxEnt trajectory
   distribution mostly wanders and seldom reaches the target within the horizon, so
   ``phi~`` says little about the weights: the posterior stays near the prior on
   every feature, and the relative planner, with nothing cancelled, often stops
   reaching the target (``rlhf mdp ird`` reports it under ``maxent_likelihood``).
4. **Proxy weights** ``w~ = (dirt -0.1, grass -0.5, target +1, lava 0)``.  Both
   terrains cost, so every step before the (terminal) target costs and the planner
   heads for the target within the horizon; dirt is cheaper than grass, so the
   training plan takes the dirt detour and ``phi~`` records dirt, not grass.  The
   lecture's weights are not in this repository; they are reported to make the
   planner loiter, which a non-negative dirt weight does here: wandering on dirt for
   the whole horizon and entering the target only at the last step then beats the
   direct 8-step path (``tests/mdp/test_mdp_ird.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.mdp.grid import Grid, make_grid
from pipeline.mdp.tabular import finite_horizon_vi, occupancy_fh, soft_value_iteration_fh

FEATURES = ("dirt", "grass", "target", "lava")
KIND_GROUPS = ("dS", "g", "T", "L")  # layout chars of each feature ('S' = start, on dirt)
PROXY = np.array([-0.1, -0.5, 1.0, 0.0])  # designer's proxy weights; lava was never considered
HORIZON = 16


def lava_layout(*, width: int = 7, lava: bool = True, detour_row: int = 1) -> tuple[str, ...]:
    """5-row world: a direct row ``S d [middle] d T`` and a longer dirt detour.

    The middle cells of row 2 are grass in training and lava at test time.
    ``detour_row`` (1 or 3) says whether the detour runs above or below.
    """
    mid = "L" if lava else "g"
    rows = [["g"] * width for _ in range(5)]
    rows[2] = ["S", "d"] + [mid] * (width - 4) + ["d", "T"]
    for j in range(1, width - 1):
        rows[detour_row][j] = "d"
    return tuple("".join(r) for r in rows)


def lava_grid(
    *, width: int = 7, lava: bool = True, detour_row: int = 1, corner_lava: bool = False
) -> Grid:
    """The world of :func:`lava_layout`; ``corner_lava`` adds an off-path lava cell."""
    layout = list(lava_layout(width=width, lava=lava, detour_row=detour_row))
    if corner_lava:
        layout[4] = "L" + layout[4][1:]
    return make_grid(layout, gamma=1.0, terminal_kinds="T", horizon=HORIZON)


def features(*, grid: Grid) -> np.ndarray:
    """One-hot feature ``phi[s, k]`` of each cell (k over :data:`FEATURES`)."""
    return np.array([[float(k in g) for g in KIND_GROUPS] for k in grid.kinds])


def plan_reward(*, grid: Grid, r: np.ndarray, horizon: int = HORIZON) -> list[int]:
    """Optimal path (states) for the reward ``r[s']`` paid on entering ``s'`` (finite horizon)."""
    mdp = grid.mdp
    R = np.broadcast_to(np.asarray(r, dtype=float)[None, None, :], mdp.P.shape).copy()
    R[mdp.terminal] = 0.0
    Q = finite_horizon_vi(mdp=mdp.with_reward(R), horizon=horizon)  # indexed as Q[t, s, a]
    s = int(np.argmax(mdp.init))
    path = [s]
    for t in range(horizon):
        if mdp.terminal[s]:
            break
        s = int(np.argmax(mdp.P[s, int(np.argmax(Q[t, s]))]))
        path.append(s)
    return path


def plan(*, grid: Grid, w: np.ndarray, horizon: int = HORIZON) -> list[int]:
    """Optimal path under reward ``w^T phi(s')`` paid on entering ``s'``."""
    return plan_reward(grid=grid, r=features(grid=grid) @ w, horizon=horizon)


def path_features(*, grid: Grid, path: list[int]) -> np.ndarray:
    """Feature counts ``phi(xi)`` of the cells entered along ``path``."""
    return features(grid=grid)[path[1:]].sum(axis=0)


@dataclass
class Posterior:
    samples: np.ndarray  # indexed as samples[i, k]
    log_weights: np.ndarray  # of the prior candidates, indexed as lw[j]
    proxy_features: np.ndarray  # phi~(w~), indexed as [k]


def maxent_features(*, grid: Grid, w: np.ndarray, horizon: int = HORIZON) -> np.ndarray:
    """``E[phi(xi)]`` under the MaxEnt trajectory distribution ``P(xi) ~ exp(w^T phi(xi))``.

    On a deterministic grid the 2008 and MCE forms coincide: the finite-horizon soft
    policy of :func:`soft_value_iteration_fh` for the reward ``w^T phi(s')`` paid on
    entering ``s'``; entered cells are counted by the flow ``sum_{s,a} rho(s,a) P(s'|s,a)``.
    """
    mdp = grid.mdp
    R = np.broadcast_to((features(grid=grid) @ w)[None, None, :], mdp.P.shape).copy()
    R[mdp.terminal] = 0.0
    _, _, pi = soft_value_iteration_fh(mdp=mdp.with_reward(R), horizon=horizon)
    _, rho = occupancy_fh(mdp=mdp, policy=pi, horizon=horizon)
    return features(grid=grid).T @ np.einsum("sa,sat->t", rho, mdp.P)


def ird_posterior(
    *,
    train: Grid,
    proxy: np.ndarray,
    rng: np.random.Generator,
    beta: float = 4.0,
    n_candidates: int = 4000,
    n_proxies: int = 300,
    n_samples: int = 100,
    likelihood: Literal["optimal", "maxent"] = "optimal",
) -> Posterior:
    """Sample ``w ~ P(w | w~, M_train)`` by importance-resampling a uniform prior on [-1, 1]^K.

    ``phi~(w)`` is the optimal plan's feature count (default) or, as in the paper,
    the MaxEnt expectation of :func:`maxent_features`.
    """
    if likelihood == "optimal":
        def phi_of(w: np.ndarray) -> np.ndarray:
            return path_features(grid=train, path=plan(grid=train, w=w))
    elif likelihood == "maxent":
        def phi_of(w: np.ndarray) -> np.ndarray:
            return maxent_features(grid=train, w=w)
    else:
        raise ValueError(f"likelihood must be 'optimal' or 'maxent', got {likelihood!r}")
    k = len(FEATURES)
    phi_tilde = phi_of(proxy)
    proxies = rng.uniform(-1, 1, size=(n_proxies, k))
    phi_j = np.array([phi_of(w) for w in proxies])
    cand = rng.uniform(-1, 1, size=(n_candidates, k))  # indexed as cand[j, k]
    logits = beta * cand @ phi_j.T  # indexed as logits[j, proxy]
    m = logits.max(axis=1, keepdims=True)
    log_Z = (m + np.log(np.exp(logits - m).mean(axis=1, keepdims=True)))[:, 0]
    lw = beta * cand @ phi_tilde - log_Z
    p = np.exp(lw - lw.max())
    idx = rng.choice(n_candidates, size=n_samples, p=p / p.sum())
    return Posterior(samples=cand[idx], log_weights=lw, proxy_features=phi_tilde)


def candidate_paths(*, grid: Grid, samples: np.ndarray, proxy: np.ndarray) -> list[tuple[int, ...]]:
    """The distinct paths optimal for the proxy or for some posterior sample, sorted."""
    return sorted({tuple(plan(grid=grid, w=w)) for w in [proxy, *samples]})


def risk_averse_path(
    *, grid: Grid, samples: np.ndarray, proxy: np.ndarray, reference: np.ndarray | None = None,
    candidates: list[tuple[int, ...]] | None = None,
) -> list[int]:
    """``argmax_xi min_i w_i^T (phi(xi) - c)`` over paths optimal for some sample or the proxy.

    ``c = reference`` (feature counts, default 0) is a common baseline; ``candidates``
    (from :func:`candidate_paths`) saves re-planning.
    """
    c = np.zeros(len(FEATURES)) if reference is None else np.asarray(reference, dtype=float)
    if candidates is None:
        candidates = candidate_paths(grid=grid, samples=samples, proxy=proxy)
    best, best_val = None, -np.inf
    for path in candidates:
        val = float((samples @ (path_features(grid=grid, path=list(path)) - c)).min())
        if val > best_val:
            best, best_val = list(path), val
    assert best is not None
    return best


def per_state_worst_case_path(
    *, grid: Grid, samples: np.ndarray, horizon: int = HORIZON
) -> list[int]:
    """The lecture's planner: the optimal path for ``r(s) = min_i w_i^T phi(s)`` (per state)."""
    return plan_reward(grid=grid, r=(features(grid=grid) @ samples.T).min(axis=1), horizon=horizon)


def reaches_target(*, grid: Grid, path: list[int]) -> bool:
    return bool(grid.mdp.terminal[path[-1]])


def through_lava(*, grid: Grid, path: list[int]) -> bool:
    return any(grid.kinds[s] == "L" for s in path)


def lava_test_family() -> list[Grid]:
    """The test family: widths 6..9, detour above or below the lava."""
    return [lava_grid(width=w, detour_row=r) for w in (6, 7, 8, 9) for r in (1, 3)]


PLANNERS = ("literal", "ird_relative", "ird_plain", "ird_per_state")


def ird_paths(*, grid: Grid, post: Posterior) -> dict[str, list[int]]:
    """The path of each planner of :data:`PLANNERS` on ``grid``."""
    s = post.samples
    cands = candidate_paths(grid=grid, samples=s, proxy=PROXY)
    return {
        "literal": plan(grid=grid, w=PROXY),
        "ird_relative": risk_averse_path(grid=grid, samples=s, proxy=PROXY,
                                         reference=post.proxy_features, candidates=cands),
        "ird_plain": risk_averse_path(grid=grid, samples=s, proxy=PROXY, candidates=cands),
        "ird_per_state": per_state_worst_case_path(grid=grid, samples=s),
    }


def _shares(*, post: Posterior) -> tuple[dict[str, list[bool]], dict[str, list[bool]]]:
    """Per planner: through lava, and target reached, on each map of the test family."""
    lava: dict[str, list[bool]] = {k: [] for k in PLANNERS}
    reach: dict[str, list[bool]] = {k: [] for k in PLANNERS}
    for grid in lava_test_family():
        for k, path in ird_paths(grid=grid, post=post).items():
            lava[k].append(through_lava(grid=grid, path=path))
            reach[k].append(reaches_target(grid=grid, path=path))
    return lava, reach


def maxent_likelihood_check(*, seed: int = 0) -> dict[str, object]:
    """Deviation 3 measured: the posterior and planners with the paper's MaxEnt likelihood."""
    train = lava_grid(lava=False)
    post = ird_posterior(train=train, proxy=PROXY, rng=np.random.default_rng(seed),
                         likelihood="maxent")
    lava, reach = _shares(post=post)
    return {"proxy_features": dict(zip(FEATURES, post.proxy_features.round(3).tolist())),
            "posterior_mean": dict(zip(FEATURES, post.samples.mean(axis=0).round(3).tolist())),
            "posterior_std": dict(zip(FEATURES, post.samples.std(axis=0).round(3).tolist())),
            "lava_share": {k: float(np.mean(v)) for k, v in lava.items()},
            "target_reach": {k: float(np.mean(v)) for k, v in reach.items()}}


def ird_experiment(*, seed: int = 0, maxent_likelihood: bool = False) -> dict[str, object]:
    """Literal proxy agent vs the IRD planners on the lava test family.

    ``maxent_likelihood`` adds :func:`maxent_likelihood_check` under ``"maxent_likelihood"``.
    """
    rng = np.random.default_rng(seed)
    train = lava_grid(lava=False)
    post = ird_posterior(train=train, proxy=PROXY, rng=rng)
    lava, reach = _shares(post=post)
    maps = []
    for grid in lava_test_family():
        paths = ird_paths(grid=grid, post=post)
        maps.append({"width": grid.shape[1], "literal_path_len": len(paths["literal"]) - 1,
                     "ird_path_len": len(paths["ird_relative"]) - 1,
                     "ird_reaches_target": reaches_target(grid=grid, path=paths["ird_relative"]),
                     "per_state_path_len": len(paths["ird_per_state"]) - 1,
                     "per_state_through_lava": through_lava(grid=grid,
                                                            path=paths["ird_per_state"])})
    train_paths = ird_paths(grid=train, post=post)
    off = lava_grid(lava=False, corner_lava=True)  # lava present but off every useful path
    off_paths = ird_paths(grid=off, post=post)
    fig_grid = lava_grid()
    fig_paths = ird_paths(grid=fig_grid, post=post)
    extra = {"maxent_likelihood": maxent_likelihood_check(seed=seed)} if maxent_likelihood else {}
    return {
        "proxy": dict(zip(FEATURES, PROXY.tolist())),
        "posterior_mean": dict(zip(FEATURES, post.samples.mean(axis=0).round(3).tolist())),
        "posterior_std": dict(zip(FEATURES, post.samples.std(axis=0).round(3).tolist())),
        "posterior_min": dict(zip(FEATURES, post.samples.min(axis=0).round(3).tolist())),
        "n_test_maps": len(maps),
        "lava_share_literal": float(np.mean(lava["literal"])),
        "lava_share_ird": float(np.mean(lava["ird_relative"])),
        "lava_share_ird_plain_min": float(np.mean(lava["ird_plain"])),
        "lava_share_ird_per_state": float(np.mean(lava["ird_per_state"])),
        "lava_share": {k: float(np.mean(v)) for k, v in lava.items()},
        "target_reach": {k: float(np.mean(v)) for k, v in reach.items()},
        "matches_proxy_in_training": {k: p == train_paths["literal"]
                                      for k, p in train_paths.items()},
        "ird_matches_proxy_in_training": train_paths["ird_relative"] == train_paths["literal"],
        "ird_matches_proxy_with_off_path_lava": off_paths["ird_relative"] == off_paths["literal"],
        "maps": maps,
        **extra,
        "_arrays": {"grid": fig_grid, "literal": fig_paths["literal"],
                    "ird": fig_paths["ird_relative"], "per_state": fig_paths["ird_per_state"]},
    }
