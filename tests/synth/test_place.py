"""The camera carries place information: nearest-neighbour lookup of raw downsampled frames of a test
session (other season and light) against training sessions finds the place, except in the featureless
field and the look-alike blocks."""

from __future__ import annotations

import numpy as np

from relocalize.synth.place import nearest_neighbour_poses, session_descriptors
from relocalize.synth.session import make_session
from relocalize.synth.world import ALIASED, FEATURELESS, ORDINARY, World
from tests.synth.conftest import small_config

TRAIN = ("2012-01-08", "2012-03-17", "2012-05-26", "2012-08-04", "2012-10-28", "2012-06-15")
TEST = "2012-11-04"


def test_nearest_neighbour_lookup_finds_the_place(small_world: World) -> None:
    cfg = small_config(duration_s=300.0)
    descriptors, poses = [], []
    for date in TRAIN:
        d, truth = session_descriptors(make_session(small_world, date, cfg, 0, measurements=False))
        descriptors.append(d)
        poses.append(truth)
    test_d, truth = session_descriptors(make_session(small_world, TEST, cfg, 0, measurements=False))
    found = nearest_neighbour_poses(np.concatenate(descriptors), np.concatenate(poses), test_d)
    within = np.linalg.norm(found[:, :2] - truth[:, :2], axis=1) < 5.0
    labels = small_world.region_labels(truth[:, :2])
    assert min(np.sum(labels == k) for k in (ORDINARY, FEATURELESS, ALIASED)) > 50
    overall = within.mean()
    ordinary, featureless, aliased = (within[labels == k].mean() for k in (ORDINARY, FEATURELESS, ALIASED))
    assert overall >= 0.6, overall
    assert featureless < ordinary - 0.3 and aliased < ordinary - 0.1, (ordinary, featureless, aliased)
