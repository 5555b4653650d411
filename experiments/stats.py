"""Interval estimates for success over seeds and over tasks (the rliable recipe, in numpy).

A cell of a table is one method on one task: its per-seed success, its mean and a
percentile-bootstrap 95% interval over seeds (`experiments.common.bootstrap_ci`).  An
aggregate over tasks pools the task x seed scores: their mean and interquartile mean
(IQM, the mean of the middle half), with a stratified bootstrap: each task's seeds are
resampled on their own, so every task keeps its weight (Agarwal et al. 2021, "Deep RL at
the edge of the statistical precipice"; rliable is their library).
"""
from __future__ import annotations

import numpy as np

__all__ = ["interquartile_mean", "stratified_bootstrap_ci", "AGGREGATES"]


def interquartile_mean(scores) -> float:
    """The mean of the scores left after cutting a quarter (rounded down) off each end,
    as `scipy.stats.trim_mean(scores, 0.25)`."""
    s = np.sort(np.asarray(scores, float).ravel())
    if s.size == 0:
        raise ValueError("interquartile_mean of no scores")
    cut = int(0.25 * s.size)
    return float(s[cut:s.size - cut].mean())


AGGREGATES = {"mean": lambda s: float(np.mean(s)), "iqm": interquartile_mean}


def stratified_bootstrap_ci(scores_by_task, statistic, n_boot: int = 2000, seed: int = 0):
    """(point, lo, hi): `statistic` of the pooled scores and its percentile 95% interval
    under a bootstrap that resamples each task's seeds with replacement.
    `scores_by_task`: a list of 1-D per-seed score arrays, one per task (lengths may differ)."""
    groups = [np.asarray(g, float).ravel() for g in scores_by_task]
    if not groups or any(g.size == 0 for g in groups):
        raise ValueError("stratified_bootstrap_ci needs at least one score for every task")
    rng = np.random.default_rng(seed)
    point = statistic(np.concatenate(groups))
    draws = [g[rng.integers(0, g.size, (n_boot, g.size))] for g in groups]
    pooled = np.concatenate(draws, axis=1)  # [n_boot, all scores]
    boot = np.array([statistic(row) for row in pooled])
    return float(point), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))
