"""The near-miss probe's scores on hand-made returns, against brute-force counts."""
import numpy as np

from experiments.diagnostics.near_miss import per_frame_agreement, ranking_scores


def test_ranking_scores_count_pairs_within_a_placement_only():
    # Placement 0: successes 3, 2; failures 2.5 (near), 1 (far). Placement 1's low
    # success return must not be compared with placement 0's failures.
    returns = np.array([[3.0, 2.0, 2.5, 1.0], [0.0, -1.0, 5.0, 5.0]])
    success = np.array([[True, True, False, False], [True, False, False, False]])
    miss_cm = np.array([[0.0, 0.5, 2.0, 4.0], [0.0, 2.2, 2.4, 3.0]])
    s = ranking_scores(returns, success, miss_cm, near_cm=2.5)
    # Placement 0: (3>2.5, 3>1, 2<2.5, 2>1) -> 3 of 4; placement 1: 0 > -1 only, of 3.
    assert s["pairs_all"] == 7 and np.isclose(s["pairwise_all"], 4 / 7)
    # Near misses (< 2.5 cm): placement 0 only 2.5 (1 of 2 wins); placement 1: -1 and 5 (1 of 2).
    assert s["pairs_near"] == 4 and np.isclose(s["pairwise_near"], 2 / 4)
    ties = ranking_scores(np.ones((1, 2)), np.array([[True, False]]), np.array([[0.0, 2.0]]))
    assert ties["pairwise_all"] == 0.5


def test_per_frame_agreement_is_one_for_a_monotone_reward_and_minus_one_reversed():
    rng = np.random.default_rng(0)
    oracle = rng.normal(size=(3, 6, 8))
    phases = {"early": range(0, 4), "late": range(4, 8)}
    same = per_frame_agreement(np.exp(oracle), oracle, phases)
    assert np.allclose(list(same.values()), 1.0)
    flipped = per_frame_agreement(-oracle, oracle, phases)
    assert np.allclose(list(flipped.values()), -1.0)
    mixed = oracle.copy()
    mixed[..., 4:] = -mixed[..., 4:]
    both = per_frame_agreement(mixed, oracle, phases)
    assert np.isclose(both["early"], 1.0) and np.isclose(both["late"], -1.0)
