"""The probe's ridge readout against NumPy's least squares."""
import numpy as np

from experiments.diagnostics.probe import _ridge_squared_errors


def test_ridge_readout_matches_least_squares_and_shrinks_with_the_weight():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 6))
    y = x @ rng.normal(size=(6, 2)) + 0.3 + 0.05 * rng.normal(size=(200, 2))
    x_tr, y_tr, x_te, y_te = x[:150], y[:150], x[150:], y[150:]
    a = np.c_[x_tr, np.ones(150)]
    w = np.linalg.lstsq(a, y_tr, rcond=None)[0]
    ref = (np.c_[x_te, np.ones(50)] @ w - y_te) ** 2
    np.testing.assert_allclose(_ridge_squared_errors(x_tr, y_tr, x_te, y_te, 1e-9), ref, rtol=1e-6, atol=1e-10)
    # A huge weight leaves only the intercept: the test error of predicting the training mean.
    np.testing.assert_allclose(_ridge_squared_errors(x_tr, y_tr, x_te, y_te, 1e12), (y_tr.mean(0) - y_te) ** 2,
                               rtol=1e-4)
