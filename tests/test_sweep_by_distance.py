"""The validation tools' by-distance summaries and fits (experiments.diagnostics.sweep, .roles)."""
import numpy as np

from experiments.diagnostics.roles import _fit_errors, _px_per_mm, _r2, parse_seeds
from experiments.diagnostics.sweep import mean_by_distance


def test_mean_by_distance_bands_by_the_nearest_demo():
    demos = np.array([[0.0, 0.0], [0.1, 0.0]])
    placements = np.array([[0.01, 0.0], [0.0, 0.05], [0.0, -0.07], [0.0, 0.09], [0.1, 0.02]])
    out = mean_by_distance(placements, demos, np.array([1.0, 1.0, 0.0, 0.0, 1.0]))
    assert out == {"0-4": [1.0, 2], "4-6": [1.0, 1], "6-8": [0.0, 1], "8-12": [0.0, 1]}


def test_fits_see_an_affine_map_and_not_a_still_point():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 2))
    y = x @ np.array([[2.0, 0.5], [-1.0, 1.0]]) + 3.0
    assert np.allclose(_fit_errors(x, y), 0, atol=1e-9) and abs(_r2(x, y) - 1) < 1e-9
    assert _r2(x, np.ones((50, 2))) == 0.0  # a keypoint that never moves tracks nothing
    assert _r2(x, rng.normal(size=(50, 2))) < 0.3
    assert parse_seeds("100-103") == [100, 101, 102, 103] and parse_seeds("3,7") == [3, 7]


def test_roles_from_the_demos_alone_needs_two_demos(capsys):
    import pytest
    from experiments.diagnostics.roles import main
    with pytest.raises(SystemExit) as e:
        main(["--task", "peg_in_cup_one_demo", "--roles-from", "demos"])
    assert e.value.code == 2 and "two or more demos" in capsys.readouterr().err


def test_px_per_mm_reads_a_points_rate_off_the_placements():
    rng = np.random.default_rng(0)
    placements = rng.uniform(-0.003, 0.003, (30, 2))  # m
    rate = np.array([[3.0, 0.5], [-0.2, -2.5]])  # px per mm: rows placement x, y; columns image x, y
    y = (1000 * placements @ rate + 7.0) / 42  # image units of an 84-pixel image
    np.testing.assert_allclose(_px_per_mm(placements, y, 84), rate, atol=1e-9)
    assert np.abs(_px_per_mm(placements, np.full((30, 2), 0.3), 84)).max() < 1e-9  # a still point
