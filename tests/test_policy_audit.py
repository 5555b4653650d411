"""The policy audit's scores on hand-made rollouts, against counts done by hand."""
import numpy as np

from experiments.diagnostics.policy_audit import audit_scores


def test_audit_scores_count_within_placements_and_locate_the_outscoring_failures():
    # Placement 0: successes 3, 1; failures 2 (ends 3 cm behind the cup), 0.  Placement 1:
    # all fail (not mixed).  Placement 2: success 5 beats failure 4.
    returns = np.array([[3.0, 1.0, 2.0, 0.0], [9.0, 8.0, 7.0, 6.0], [5.0, 4.0, 4.0, 4.0]])
    success = np.array([[True, True, False, False], [False] * 4, [True, False, False, False]])
    dense = -np.array([[0.5, 0.6, 3.0, 5.0], [4.0, 4.0, 4.0, 4.0], [0.4, 2.0, 3.0, 4.0]])
    offset = np.zeros((3, 4, 2))
    offset[0, 2] = [0.005, 0.03]
    s = audit_scores(returns, success, dense, offset)
    # pairs: placement 0 has 2 x 2 (3>2, 3>0, 1<2, 1>0: 3 wins), placement 2 has 1 x 3 (3 wins)
    assert s["pairs"] == 7 and np.isclose(s["pairwise"], 6 / 7)
    assert s["mixed_placements"] == 2 and s["top_return_success"] == 1.0
    assert np.isclose(s["mixed_success"], (0.5 + 0.25) / 2)
    assert s["outscoring_failures"] == 1  # placement 0's failure with return 2 > the success's 1
    assert np.isclose(s["outscoring_abs_dx_cm"], 0.5) and np.isclose(s["outscoring_abs_dy_cm"], 3.0)
    assert np.isclose(s["success"], 3 / 12)
    # placement 1 has a constant dense reward (no correlation defined); placements 0 and 2 rank alike
    assert -1.0 <= s["spearman_dense"] <= 1.0
