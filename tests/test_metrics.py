import numpy as np
import pytest

from pmatch_sfm.metrics import homography_errors, precision_at

from .two_view import K, project, random_points, y_rotation


def test_perfect_matches_score_100_and_shifted_ones_0():
    rng = np.random.default_rng(0)
    h = np.array([[1.1, 0.02, 5.0], [0.01, 0.9, -3.0], [1e-4, 0.0, 1.0]])
    kpts0 = rng.uniform(0, 100, (50, 2))
    ph = np.c_[kpts0, np.ones(50)] @ h.T
    kpts1 = ph[:, :2] / ph[:, 2:]
    assert precision_at(homography_errors(h, kpts0, kpts1))["@1px"] == 100.0
    assert precision_at(homography_errors(h, kpts0, kpts1 + [4.0, 0.0])) == {"@1px": 0.0, "@3px": 0.0, "@5px": 100.0}
    assert precision_at(np.array([]))["@3px"] == 0.0


def test_auc_of_perfect_failing_and_known_errors():
    from pmatch_sfm.metrics import auc
    assert auc(np.zeros(10), (3, 5)) == {"auc@3": 100.0, "auc@5": 100.0}
    assert auc(np.full(4, np.inf), (3,)) == {"auc@3": 0.0}
    # One error of 5 at threshold 10, trapezoid from (0, 0): 0.5 * 5 * 1 + 5 * 1 = 7.5 of 10.
    assert abs(auc(np.array([5.0]), (10,))["auc@10"] - 75.0) < 1e-9
    assert abs(auc(np.array([0.0, np.inf]), (10,))["auc@10"] - 50.0) < 1e-9


def test_corner_error_of_exact_shifted_and_missing_estimates():
    from pmatch_sfm.metrics import corner_error, estimate_homography
    rng = np.random.default_rng(1)
    h = np.array([[1.1, 0.02, 5.0], [0.01, 0.9, -3.0], [1e-4, 0.0, 1.0]])
    kpts0 = rng.uniform(0, 100, (200, 2))
    ph = np.c_[kpts0, np.ones(200)] @ h.T
    kpts1 = ph[:, :2] / ph[:, 2:]
    kpts1[:40] = rng.uniform(0, 100, (40, 2))  # 20% outliers
    assert corner_error(h, estimate_homography(kpts0, kpts1), (100, 100)) < 1e-4
    shifted = np.array([[1, 0, 2.0], [0, 1, 0], [0, 0, 1]]) @ h
    assert abs(corner_error(h, shifted, (100, 100)) - 2.0) < 1e-9
    assert corner_error(h, None, (100, 100)) == np.inf
    assert estimate_homography(kpts0[:3], kpts1[:3]) is None


def test_relative_pose_error_of_true_and_random_matches():
    from pmatch_sfm.metrics import relative_pose_error
    rng = np.random.default_rng(2)
    k, r, t = K, y_rotation(10), np.array([-1.0, 0.1, 0.2])
    points = random_points(rng)
    kpts0, kpts1 = project(points), project(points @ r.T + t)
    assert relative_pose_error(kpts0, kpts1, k, k, r, t) < 0.1
    random = relative_pose_error(rng.uniform(0, 320, (300, 2)), rng.uniform(0, 320, (300, 2)), k, k, r, t)
    assert random > 5
    assert relative_pose_error(kpts0[:4], kpts1[:4], k, k, r, t) == np.inf


def test_epipolar_errors_are_zero_for_true_matches_and_measure_moves_off_the_line():
    from pmatch_sfm.metrics import epipolar_errors
    rng = np.random.default_rng(3)
    k = K
    points = random_points(rng, 200)
    # A sideways stereo pair: the epipolar lines are the image rows in both images.
    r, t = np.eye(3), np.array([-0.5, 0.0, 0.0])
    kpts0, kpts1 = project(points), project(points + t)
    assert np.abs(epipolar_errors(kpts0, kpts1, k, k, r, t)).max() < 1e-9
    along = kpts1 + [[7.0, 0.0]]
    assert np.abs(epipolar_errors(kpts0, along, k, k, r, t)).max() < 1e-9
    across = kpts1 + [[0.0, 2.0]]
    np.testing.assert_allclose(epipolar_errors(kpts0, across, k, k, r, t), 2.0 / np.sqrt(2), rtol=1e-9)
    # A general pose and two different cameras: true projections fit, swapped cameras or a random
    # pairing do not.
    r, t = y_rotation(10), np.array([-1.0, 0.1, 0.2])
    k1 = np.array([[450.0, 0, 200], [0, 450, 90], [0, 0, 1]])
    kpts1 = project(points @ r.T + t, k1)
    assert np.abs(epipolar_errors(kpts0, kpts1, k, k1, r, t)).max() < 1e-9
    assert np.median(epipolar_errors(kpts0, kpts1, k1, k, r, t)) > 1
    assert np.median(epipolar_errors(kpts0, kpts1[rng.permutation(200)], k, k1, r, t)) > 5
    with pytest.raises(ValueError, match="translation is zero"):
        epipolar_errors(kpts0, kpts1, k, k1, r, np.zeros(3))


def test_disparity_errors_follow_x_right_equals_x_left_minus_d():
    from pmatch_sfm.metrics import disparity_errors
    disparity = np.full((10, 20), 4.0)
    disparity[0, 0] = np.inf
    kpts0 = np.array([[10.5, 5.5], [0.5, 0.5], [30.0, 5.0]])
    kpts1 = np.array([[6.5, 5.5], [0.0, 0.0], [0.0, 0.0]])
    errors, valid = disparity_errors(disparity, kpts0, kpts1)
    assert valid.tolist() == [True, False, False]
    assert errors[0] == 0.0 and np.isnan(errors[1:]).all()


def test_distance_to_depth_edges_measures_from_disparity_steps_and_holes():
    from pmatch_sfm.metrics import distance_to_depth_edges, values_at_pixels
    disparity = np.full((40, 60), 10.0)
    disparity[:, 30:] = 20.0                  # a step between columns 29 and 30
    disparity[:, :10] += (np.arange(10) - 9) * 1.5  # a slant of 1.5 px steps into the flat part: no edge
    disparity[35:, 50:] = np.nan              # a hole: its border is an edge
    distance = distance_to_depth_edges(disparity)
    assert distance[10, 29] == 0 and distance[10, 30] == 0
    assert distance[10, 40] == pytest.approx(10, abs=0.01)
    assert distance[10, 5] == pytest.approx(24, abs=0.01)
    assert distance[20, 55] == pytest.approx(14, abs=0.01)  # to row 34, which borders the hole
    assert values_at_pixels(distance, np.array([[40.5, 10.5], [-1.0, 3.0]]))[0] == pytest.approx(10, abs=0.01)
    assert np.isnan(values_at_pixels(distance, np.array([[-1.0, 3.0]]))).all()


def test_distance_to_depth_edges_of_a_smooth_map_exceeds_its_diagonal():
    from pmatch_sfm.metrics import distance_to_depth_edges
    distance = distance_to_depth_edges(np.tile(np.arange(50, dtype=np.float32), (30, 1)))
    assert distance.min() > np.hypot(30, 50)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        distance_to_depth_edges(np.zeros((3, 4, 2)))
