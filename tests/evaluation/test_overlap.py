"""The two notions of where a test route meets the training data (relocalize.evaluation.overlap)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from relocalize.errors import DataError
from relocalize.evaluation import covered_by_training, posenet_overlap

# Route A along the x axis heading east (0 … 100 m), route B 8 m north of it (0 … 50 m), also east.
ROUTE_A = np.column_stack([np.arange(0.0, 101.0), np.zeros(101)])
ROUTE_B = np.column_stack([np.arange(0.0, 51.0), np.full(51, 8.0)])


def test_covered_needs_a_training_frame_near_in_place_and_view() -> None:
    training = np.array([[0.0, 0.0, 0.0], [20.0, 0.0, math.pi]])
    query = np.array(
        [
            [3.0, 3.9, 0.5],  # 4.92 m, 0.5 rad < 30°: covered
            [3.0, 3.9, 0.6],  # 0.6 rad > 30°: not
            [20.0, 3.0, -3.0],  # 3 m from the second, heading π vs −3.0: 0.14 rad across ±π: covered
            [10.0, 0.0, 0.0],  # 10 m from both: not
        ]
    )
    np.testing.assert_array_equal(covered_by_training(training, query), [True, False, True, False])
    np.testing.assert_array_equal(
        covered_by_training(training, query, radius_m=11.0, heading_rad=math.radians(40)),
        [True, True, True, True],
    )
    assert covered_by_training(training[:0], query).sum() == 0


def test_posenet_overlap_needs_every_route_near() -> None:
    xy = np.array([[25.0, 5.0], [25.0, -5.0], [75.0, 0.0]])
    # (25, 5) is 5 m from A and 3 m from B; (25, −5) 13 m from B; (75, 0) on A, 25 m past B's end.
    np.testing.assert_array_equal(posenet_overlap([ROUTE_A, ROUTE_B], xy), [True, False, False])
    np.testing.assert_array_equal(posenet_overlap([ROUTE_A], xy), [True, True, True])
    np.testing.assert_array_equal(posenet_overlap([ROUTE_A, ROUTE_B], xy, radius_m=4.0), [False] * 3)
    with pytest.raises(DataError, match="no training route given"):
        posenet_overlap([], xy)
    with pytest.raises(DataError, match="training route 1 has no positions"):
        posenet_overlap([ROUTE_A, ROUTE_B[:0]], xy)


def test_the_two_notions_differ() -> None:
    training = np.column_stack([np.vstack([ROUTE_A, ROUTE_B]), np.zeros(152)])  # both routes east
    east_past_b = np.array([[75.0, 0.0, 0.0]])  # one training route saw it in this view
    west_between = np.array([[25.0, 4.0, math.pi]])  # both routes passed, but looking the other way
    assert covered_by_training(training, east_past_b)[0]
    assert not posenet_overlap([ROUTE_A, ROUTE_B], east_past_b[:, :2])[0]
    assert not covered_by_training(training, west_between)[0]
    assert posenet_overlap([ROUTE_A, ROUTE_B], west_between[:, :2])[0]
