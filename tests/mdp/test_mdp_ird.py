"""Inverse reward design on the lava gridworld (Hadfield-Menell et al. 2017)."""

import numpy as np
import pytest

from pipeline.mdp import ird


@pytest.fixture(scope="module", params=[0, 1])
def result(request):
    return ird.ird_experiment(seed=request.param)


def test_literal_agent_walks_through_lava_ird_agent_does_not(result):
    assert result["lava_share_literal"] == 1.0
    assert result["lava_share_ird"] == 0.0
    assert all(m["ird_reaches_target"] for m in result["maps"])
    assert all(m["ird_path_len"] > m["literal_path_len"] for m in result["maps"])


def test_ird_agent_keeps_the_approved_behaviour_when_nothing_is_new(result):
    assert result["ird_matches_proxy_in_training"]
    assert result["ird_matches_proxy_with_off_path_lava"]


def test_plain_worst_case_is_no_worse_than_literal(result):
    assert result["lava_share_ird_plain_min"] <= result["lava_share_literal"]


def test_posterior_leaves_lava_at_the_prior_and_learns_known_features():
    train = ird.lava_grid(lava=False)
    post = ird.ird_posterior(train=train, proxy=ird.PROXY, rng=np.random.default_rng(0),
                             n_samples=400)
    assert post.proxy_features[3] == 0.0  # lava never seen in training
    prior_std = 2 / np.sqrt(12)
    std = post.samples.std(axis=0)
    assert abs(std[3] - prior_std) < 0.1
    assert std[0] < 0.5 * prior_std and std[1] < 0.5 * prior_std
    mean = post.samples.mean(axis=0)
    assert mean[1] < mean[0] < 0  # grass worse than dirt, both costs


def test_literal_plan_goes_straight_and_proxy_trajectory_in_training_uses_dirt():
    train, test = ird.lava_grid(lava=False), ird.lava_grid()
    phi_train = ird.path_features(grid=train, path=ird.plan(grid=train, w=ird.PROXY))
    assert phi_train.tolist() == [7.0, 0.0, 1.0, 0.0]
    phi_test = ird.path_features(grid=test, path=ird.plan(grid=test, w=ird.PROXY))
    assert phi_test.tolist() == [2.0, 0.0, 1.0, 3.0]


def test_both_risk_averse_planners_are_reported_with_lava_share_and_target_reach(result):
    for key in ird.PLANNERS:
        assert 0.0 <= result["lava_share"][key] <= 1.0
        assert 0.0 <= result["target_reach"][key] <= 1.0
    assert result["lava_share"]["ird_relative"] == result["lava_share_ird"] == 0.0
    assert result["target_reach"]["ird_relative"] == 1.0
    assert result["lava_share_ird_per_state"] == result["lava_share"]["ird_per_state"]
    assert result["matches_proxy_in_training"]["ird_relative"]


def test_per_state_planner_is_the_plan_for_the_pointwise_minimum_reward():
    samples = np.array([[-0.2, -0.4, 1.0, -0.9], [-0.3, -0.1, 0.5, 0.2]])
    grid = ird.lava_grid()
    r = np.minimum(ird.features(grid=grid) @ samples[0], ird.features(grid=grid) @ samples[1])
    assert ird.per_state_worst_case_path(grid=grid, samples=samples) == ird.plan_reward(
        grid=grid, r=r)
    # With one sample the per-state worst case is that sample's plan.
    assert ird.per_state_worst_case_path(grid=grid, samples=samples[:1]) == ird.plan(
        grid=grid, w=samples[0])


def test_a_non_negative_terrain_weight_makes_the_planner_loiter():
    grid = ird.lava_grid(lava=False)
    direct = ird.plan(grid=grid, w=ird.PROXY)
    assert ird.reaches_target(grid=grid, path=direct) and len(direct) - 1 < ird.HORIZON
    loiter = np.array([0.1, -0.5, 1.0, 0.0])  # dirt pays: wander on dirt, target last
    assert len(ird.plan(grid=grid, w=loiter)) - 1 == ird.HORIZON


def test_maxent_features_count_entered_cells_and_tend_to_the_optimal_plan():
    train = ird.lava_grid(lava=False)
    soft = ird.maxent_features(grid=train, w=ird.PROXY)
    assert soft.sum() <= ird.HORIZON + 1e-9 and soft[3] == 0.0  # no lava in training
    cold = ird.maxent_features(grid=train, w=200 * ird.PROXY)  # low temperature: optimal
    optimal = ird.path_features(grid=train, path=ird.plan(grid=train, w=ird.PROXY))
    assert np.abs(cold - optimal).max() < 1e-6
