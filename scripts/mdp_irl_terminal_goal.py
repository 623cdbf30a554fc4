"""MCE IRL on the 6x6 IRL grid with a terminal goal, at gamma = 0.9 and gamma = 1.

Prints, for each gamma and for the discounted and finite-horizon forms, the recovered
weights, the occupancy L1 gap to the expert, the feature gap and whether the recovered
reward's optimal policy equals the true one.  Usage:
``python scripts/mdp_irl_terminal_goal.py [--horizon 30]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pipeline.mdp import irl
from pipeline.mdp.grid import make_grid
from pipeline.mdp.tabular import MDP, greedy, occupancy, occupancy_fh, occupancy_gap, state_reward, value_iteration

THETA = np.array([-1.5, -3.0, 5.0])  # plain, water, goal (terminal)


def optimal(mdp: MDP, phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Greedy optimal actions on live states for the state reward ``r = phi theta``."""
    Q, _ = value_iteration(mdp=mdp.with_reward(state_reward(mdp=mdp, r=phi @ theta)))
    return greedy(Q=Q)[~mdp.terminal]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=30)
    args = parser.parse_args()
    print(f"true theta (plain, water, goal) = {THETA.tolist()}")
    for gamma in (0.9, 1.0):
        grid = make_grid(irl.IRL_LAYOUT, gamma=gamma, terminal_kinds="G", slip=0.1)
        mdp, phi = grid.mdp, irl.kind_features(grid=grid)
        for horizon in (None, args.horizon):
            pi_E = irl.soft_expert(mdp=mdp, features=phi, theta=THETA, horizon=horizon)
            occ = (lambda pi: occupancy(mdp=mdp, policy=pi)[1]) if horizon is None else (
                lambda pi: occupancy_fh(mdp=mdp, policy=pi, horizon=horizon)[1])
            rho_E = occ(pi_E)
            theta0 = np.full(3, -2.0) if (gamma == 1.0 and horizon is None) else None
            t0 = time.perf_counter()
            res = irl.mce_irl(mdp=mdp, features=phi, expert_rho=rho_E, horizon=horizon,
                              theta0=theta0)
            wall = time.perf_counter() - t0
            form = "discounted" if horizon is None else f"horizon {horizon}"
            start = "" if theta0 is None else f", theta0 = {theta0.tolist()}"
            same = np.array_equal(optimal(mdp, phi, res.theta), optimal(mdp, phi, THETA))
            print(f"gamma {gamma}, {form}{start}: theta = {np.round(res.theta, 4).tolist()}, "
                  f"occupancy gap {occupancy_gap(rho_a=occ(res.policy), rho_b=rho_E):.2e}, "
                  f"feature gap {res.feature_gap:.2e}, L-BFGS steps {len(res.gaps) - 1}, "
                  f"same optimal policy {same}, {wall:.2f} s")


if __name__ == "__main__":
    main()
