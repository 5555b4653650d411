"""experiments.stats: the IQM against scipy's trimmed mean, and the stratified bootstrap."""
import numpy as np
import pytest
from scipy.stats import trim_mean

from experiments.stats import interquartile_mean, stratified_bootstrap_ci


@pytest.mark.parametrize("n", [4, 5, 10, 11])
def test_iqm_is_scipys_trimmed_mean(n):
    x = np.random.default_rng(n).uniform(size=n)
    assert interquartile_mean(x) == pytest.approx(trim_mean(x, 0.25))


def test_the_bootstrap_resamples_within_each_task():
    """Two tasks, one all failures, one all successes: resampling seeds within each task keeps
    the mean at 0.5 in every draw; pooled resampling would not."""
    point, lo, hi = stratified_bootstrap_ci([np.zeros(5), np.ones(5)], np.mean)
    assert point == lo == hi == 0.5
    point, lo, hi = stratified_bootstrap_ci([[0, 0.5, 1, 1, 1], [0.2, 0.3]], interquartile_mean)
    assert lo < point < hi
    with pytest.raises(ValueError, match="every task"):
        stratified_bootstrap_ci([[1.0], []], np.mean)
