import cv2  # noqa: F401
import numpy as np
import pycolmap

from pmatch_sfm.sfm.evaluate import pose_auc, pose_errors
from pmatch_sfm.synthetic.colmap_scenes import ground_truth_model, orbit_cameras


def test_pose_auc_of_perfect_failing_and_known_errors():
    assert pose_auc(np.zeros(10)) == {"auc@5": 100.0, "auc@10": 100.0, "auc@20": 100.0}
    assert pose_auc(np.full(10, np.inf))["auc@5"] == 0.0
    # Half the pairs exact, half failed: recall 0.5 everywhere.
    assert abs(pose_auc(np.array([0.0, np.inf]))["auc@10"] - 50.0) < 1e-9
    # One pair with error 5 deg: the recall rises linearly to 1 at 5 deg (trapezoid) -> AUC@10 = 75.
    assert abs(pose_auc(np.array([5.0]))["auc@10"] - 75.0) < 1e-9


def test_a_similarity_transformed_truth_has_zero_error_and_a_missing_image_fails():
    cameras = orbit_cameras(5, (240, 320), elevation_wobble_deg=5)
    names = [f"{i}.jpg" for i in range(5)]
    truth = ground_truth_model(cameras, names)
    moved = pycolmap.Reconstruction(truth)
    rotation = pycolmap.Rotation3d(np.array([0.1, 0.2, 0.3, 0.927]))
    moved.transform(pycolmap.Sim3d(2.5, rotation, np.array([1.0, -2.0, 3.0])))
    errors = pose_errors(moved, truth)
    assert errors.registered == 5
    assert max(errors.rotation_deg.values()) < 1e-6
    assert max(errors.centre.values()) < 1e-6
    assert errors.summary()["auc@5"] > 99.99
    moved.deregister_frame(moved.image(1).frame_id)
    partial = pose_errors(moved, truth)
    assert partial.registered == 4
    assert sum(np.isinf(list(partial.relative_deg.values()))) == 4  # the 4 pairs with image 1
