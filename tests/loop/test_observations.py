"""Ordering a localiser's detections by the robots' marker ids."""

from types import SimpleNamespace

import numpy as np

from testbed.loop.observations import rows_from_detections


def test_detections_are_put_in_robot_order_keeping_the_more_confident_of_a_repeated_id():
    detections = SimpleNamespace(
        ids=np.array([7, 3, 9, 3, 5]), t_exposure=1.25,
        poses=np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [9.0, 9.0, 9.0], [0.7, 0.8, 0.9], [np.nan, 0.0, 0.0]]),
        confidence=np.array([0.9, 0.4, 1.0, 0.6, 1.0]))
    obs = rows_from_detections(detections, [3, 5, 7, 11])
    assert obs.t_exposure == 1.25
    assert obs.seen.tolist() == [True, False, True, False]  # 5 has a NaN pose, 11 is missing, 9 is no robot
    np.testing.assert_array_equal(obs.poses[0], [0.7, 0.8, 0.9])  # the more confident of the two 3s
    np.testing.assert_array_equal(obs.poses[2], [0.1, 0.2, 0.3])
    assert np.isnan(obs.poses[[1, 3]]).all()
    np.testing.assert_array_equal(obs.confidence, [0.6, 0.0, 0.9, 0.0])


def test_no_detections_and_no_confidence_given():
    empty = rows_from_detections(SimpleNamespace(ids=np.zeros(0, int), poses=np.zeros((0, 3)), t_exposure=0.0), [1, 2])
    assert not empty.seen.any() and np.isnan(empty.poses).all()
    plain = rows_from_detections(SimpleNamespace(ids=[2], poses=[[1.0, 2.0, 3.0]], t_exposure=0.5), [1, 2])
    assert plain.seen.tolist() == [False, True] and plain.confidence.tolist() == [0.0, 1.0]
