"""Reward-model and best-of-n maths against hand computations and brute force."""

import itertools
import math

import numpy as np
import pytest
import torch

from pipeline.losses import (
    FIT_R2_FLOOR,
    bon_estimate,
    bon_kl,
    bon_kl_exact,
    bon_selection_probs,
    bon_weights,
    bradley_terry_loss,
    fit_bon_curve,
    fit_rl_curve,
)


def test_bt_loss_by_hand():
    rc, rr = torch.tensor([2.0, 0.0, -1.0]), torch.tensor([1.0, 0.0, 1.0])
    by_hand = -(math.log(1 / (1 + math.exp(-1))) + math.log(0.5) + math.log(1 / (1 + math.exp(2)))) / 3
    assert bradley_terry_loss(rc, rr).item() == pytest.approx(by_hand, rel=1e-6)
    assert bradley_terry_loss(torch.tensor([50.0]), torch.tensor([-50.0])).item() == pytest.approx(0.0, abs=1e-6)


def test_bt_loss_gradient_pushes_margin_up():
    rc = torch.tensor([0.3], requires_grad=True)
    rr = torch.tensor([0.5], requires_grad=True)
    bradley_terry_loss(rc, rr).backward()
    assert rc.grad.item() < 0 < rr.grad.item()


def test_bon_kl():
    assert bon_kl(1) == pytest.approx(0.0)
    assert bon_kl(4) == pytest.approx(math.log(4) - 0.75)


def test_bon_weights_sum_to_one_and_match_enumeration():
    N, n = 7, 3
    w = bon_weights(N, n)
    assert w.sum() == pytest.approx(1.0)
    counts = np.zeros(N)
    for subset in itertools.combinations(range(N), n):
        counts[max(subset)] += 1
    assert np.allclose(w, counts / counts.sum())


def test_bon_estimator_matches_brute_force_simulation():
    """On a pool drawn from a known distribution, the estimator equals the average over random
    n-subsets (Monte Carlo, within 4 standard errors) for every n."""
    rng = np.random.default_rng(0)
    N = 40
    proxy = rng.normal(size=N)
    gold = proxy + rng.normal(scale=1.0, size=N) - 0.3 * proxy**2  # a proxy that overoptimizes
    for n in (1, 2, 5, 13, 40):
        est = bon_estimate(proxy, gold, n)
        sims = np.array([gold[s[np.argmax(proxy[s])]] for s in
                         (rng.choice(N, size=n, replace=False) for _ in range(20000))])
        assert abs(est - sims.mean()) < 4 * sims.std() / math.sqrt(len(sims)) + 1e-12, (n, est, sims.mean())
    assert bon_estimate(proxy, gold, 1) == pytest.approx(gold.mean())
    assert bon_estimate(proxy, gold, N) == pytest.approx(gold[np.argmax(proxy)])


def test_bon_estimator_against_iid_sampling_from_known_distribution():
    """With a large pool from N(0, 1) and selection by the value itself, best-of-n approaches the
    expected maximum of n standard normals (exact values by numerical integration)."""
    rng = np.random.default_rng(1)
    pool = rng.normal(size=20000)
    x = np.linspace(-8, 8, 20001)
    pdf = np.exp(-x**2 / 2) / math.sqrt(2 * math.pi)
    cdf = np.cumsum(pdf) * (x[1] - x[0])
    for n in (2, 8, 32):
        exact = np.trapezoid(x * n * pdf * cdf ** (n - 1), x)
        assert bon_estimate(pool, pool, n) == pytest.approx(exact, abs=0.03)


# a pool with repeated responses (same score per copy) and a proxy tie between two *different* responses
TIED_RESPONSES = ["a", "b", "a", "c", "b", "a", "d", "c"]
TIED_SCORES = np.array([0.1, 0.5, 0.1, 0.5, 0.5, 0.1, 0.9, 0.5])


def _brute_force_bon(scores: np.ndarray, responses: list[str], n: int, replacement: bool) -> dict[str, float]:
    """Distribution of the selected response over every n-tuple (with) or n-subset (without) of pool
    indices, the maximum taken by (score, position) -- bon_estimate's tie rule."""
    N = len(scores)
    draws = itertools.product(range(N), repeat=n) if replacement else itertools.combinations(range(N), n)
    counts: dict[str, float] = {}
    total = 0
    for idx in draws:
        best = max(idx, key=lambda i: (scores[i], i))
        counts[responses[best]] = counts.get(responses[best], 0) + 1
        total += 1
    return {y: c / total for y, c in counts.items()}


@pytest.mark.parametrize("replacement", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_bon_kl_exact_matches_brute_force_with_ties(n, replacement):
    q = _brute_force_bon(TIED_SCORES, TIED_RESPONSES, n, replacement)
    N = len(TIED_RESPONSES)
    p = {y: TIED_RESPONSES.count(y) / N for y in set(TIED_RESPONSES)}
    brute = sum(qy * math.log(qy / p[y]) for y, qy in q.items())
    assert bon_kl_exact(TIED_SCORES, TIED_RESPONSES, n, replacement=replacement) == pytest.approx(brute, abs=1e-12)
    # the selection probabilities are those whose values bon_estimate averages (without replacement)
    item_q = bon_selection_probs(TIED_SCORES, n, replacement)
    assert item_q.sum() == pytest.approx(1.0)
    for y, qy in q.items():
        assert sum(item_q[i] for i, r in enumerate(TIED_RESPONSES) if r == y) == pytest.approx(qy, abs=1e-12)
    if not replacement:
        values = np.arange(N, dtype=float) ** 2  # distinct per item, so a wrong item weight shows
        assert bon_estimate(TIED_SCORES, values, n) == pytest.approx(float(item_q @ values))


def test_bon_kl_exact_special_cases():
    """n = 1 gives 0; without replacement n = N picks the top response surely (KL = log(N / c_top)); the
    issue's toy case: the best response has probability 0.3, so KL -> log(1/0.3) = 1.20 while the
    formula gives 4.55 at n = 256; a pool of distinct responses approaches the formula (Riemann sum)."""
    assert bon_kl_exact(TIED_SCORES, TIED_RESPONSES, 1) == pytest.approx(0.0, abs=1e-12)
    assert bon_kl_exact(TIED_SCORES, TIED_RESPONSES, 8, replacement=False) == pytest.approx(math.log(8 / 1))
    toy = ["best"] * 3 + [f"r{i}" for i in range(7)]
    scores = np.array([1.0] * 3 + [0.0] * 7)
    kl = bon_kl_exact(scores, toy, 256)
    assert kl == pytest.approx(math.log(1 / 0.3), abs=1e-6) and float(bon_kl(256)) == pytest.approx(4.55, abs=0.01)
    rng = np.random.default_rng(0)
    distinct = rng.normal(size=4000)
    names = list(range(4000))
    for n in (2, 4, 16):
        assert bon_kl_exact(distinct, names, n) == pytest.approx(float(bon_kl(n)), abs=5e-3)


def test_bon_kl_exact_never_exceeds_analytic_bound_with_replacement():
    """Beirami et al. 2024, Theorem 1: KL(best-of-n || p) <= log n - (n-1)/n for any discrete p."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        N = int(rng.integers(2, 40))
        responses = rng.integers(0, max(1, N // 2), size=N).tolist()
        table = rng.normal(size=N)
        scores = np.round(table[responses], 1)  # copies share a score; rounding makes different responses tie
        for n in (1, 2, 7, 64):
            assert bon_kl_exact(scores, responses, n) <= float(bon_kl(n)) + 1e-12


def test_fits_recover_known_coefficients():
    d = np.linspace(0.1, 3.0, 12)
    a = fit_bon_curve(d, d * (0.8 - 0.35 * d))
    assert a["alpha"] == pytest.approx(0.8) and a["beta"] == pytest.approx(0.35) and a["r2"] == pytest.approx(1.0)
    assert a["peak_d"] == pytest.approx(0.8 / 0.7)
    b = fit_rl_curve(d, d * (0.5 - 0.4 * np.log(d)))
    assert b["alpha"] == pytest.approx(0.5) and b["beta"] == pytest.approx(0.4) and b["r2"] == pytest.approx(1.0)
    noisy = d * (0.8 - 0.35 * d) + np.random.default_rng(0).normal(scale=0.01, size=len(d))
    f = fit_bon_curve(d, noisy)
    assert abs(f["alpha"] - 0.8) < 0.05 and 0.9 < f["r2"] <= 1.0 and f["fit"] and f["no_fit"] is None


def test_fits_ignore_the_anchor_and_say_when_they_fail():
    """R^2 is computed without the (0, 0) point a through-origin model fits exactly; a wrong sign or an R^2
    below the floor is no fit."""
    d = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    flat = np.array([0.0, 0.05, -0.04, 0.06, -0.05])  # noise around 0: the anchor alone would look like a fit
    f = fit_bon_curve(d, flat)
    assert not f["fit"] and f["r2"] < FIT_R2_FLOOR
    rising = d * (0.3 + 0.1 * d)  # no turn: beta < 0
    g = fit_bon_curve(d, rising)
    assert g["r2"] == pytest.approx(1.0) and not g["fit"] and "wrong sign" in g["no_fit"]
    h = fit_rl_curve(d, d * (0.5 - 0.4 * np.log(np.where(d > 0, d, 1))))
    assert h["fit"] and h["beta"] == pytest.approx(0.4)
    assert not fit_bon_curve(d[:3], rising[:3])["fit"]  # two points with KL > 0
