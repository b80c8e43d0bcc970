"""The calibration's threshold is the middle of the plateau of equally good thresholds, and always one of
the grid's own values (``training.embedded.train.plateau_centre``), so the validation row it reports exists."""

from __future__ import annotations

import numpy as np

from training.embedded.train import plateau_centre


def test_an_odd_plateau_gives_its_middle_threshold() -> None:
    assert plateau_centre([0.07, 0.05, 0.06]) == 0.06


def test_an_even_plateau_gives_a_threshold_of_the_grid_not_the_point_between_two() -> None:
    grid = [float(t) for t in np.round(np.arange(0.05, 0.951, 0.01), 3)]
    plateau = grid[1:3]  # 0.06, 0.07: their median, 0.065, is in no row of the table
    centre = plateau_centre(plateau)
    assert centre == 0.06 and centre in grid


def test_a_single_threshold_is_its_own_centre() -> None:
    assert plateau_centre([0.41]) == 0.41
