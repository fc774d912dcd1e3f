"""An image whose matches do not support its pose is left out after the triangulation pass."""

from __future__ import annotations

import numpy as np

from pmatch_sfm.sfm.mapping import MIN_TRIANGULATED_SHARE, drop_inconsistent_images
from pmatch_sfm.synthetic.colmap_scenes import model_with_points


def _keep_share_of_observations(model, image_id: int, share: float) -> None:
    """Delete observations of one image until only ``share`` of its keypoints have a point."""
    image = model.image(image_id)
    observed = [i for i, p in enumerate(image.points2D) if p.has_point3D()]
    for index in observed[int(share * image.num_points2D()):]:
        model.delete_observation(image_id, index)


def test_an_image_with_few_triangulated_keypoints_is_deregistered_and_the_others_stay(scene_views):
    names = [f"view_{i}.jpg" for i in range(len(scene_views))]
    model = model_with_points(scene_views, names, 150, np.random.default_rng(0))
    shares = [model.image(i).num_points3D / model.image(i).num_points2D() for i in model.reg_image_ids()]
    assert min(shares) > 0.5  # exact points: every keypoint of the ground truth is triangulated
    suspect = sorted(model.reg_image_ids())[2]
    _keep_share_of_observations(model, suspect, 0.5 * MIN_TRIANGULATED_SHARE)
    dropped = drop_inconsistent_images(model)
    assert list(dropped) == [model.image(suspect).name]
    assert suspect not in model.reg_image_ids() and model.num_reg_images() == len(names) - 1


def test_a_model_of_consistent_images_is_left_alone(scene_views):
    names = [f"view_{i}.jpg" for i in range(len(scene_views))]
    model = model_with_points(scene_views, names, 150, np.random.default_rng(0))
    _keep_share_of_observations(model, sorted(model.reg_image_ids())[2], 0.5)  # fewer, still well supported
    assert drop_inconsistent_images(model) == {} and model.num_reg_images() == len(names)


def test_a_wrongly_posed_image_is_registered_again_from_its_matches(scene_dir, tmp_path):
    import pycolmap

    from pmatch_sfm.sfm.evaluate import pose_errors
    from pmatch_sfm.sfm.mapping import MappingConfig, complete_model
    from pmatch_sfm.sfm.mapping_budget import copy_verified_matches
    from pmatch_sfm.sfm.reconstruct import reconstruct

    image_dir, truth_dir, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "run", matcher=oracle)
    model = pycolmap.Reconstruction(str(tmp_path / "run" / "sparse" / "0"))
    target = sorted(model.reg_image_ids())[3]
    for index, point in enumerate(model.image(target).points2D):  # as if mapped from a few wrong matches
        if point.has_point3D():
            model.delete_observation(target, index)
    frame = model.frame(model.image(target).frame_id)
    half = np.radians(60) / 2
    turn = pycolmap.Rotation3d(np.array([0.0, np.sin(half), 0.0, np.cos(half)]))
    frame.rig_from_world = pycolmap.Rigid3d(turn * frame.rig_from_world.rotation, frame.rig_from_world.translation)
    copy_verified_matches(tmp_path / "run" / "database.db", tmp_path / "verified.db")
    (tmp_path / "scratch").mkdir()
    completed = complete_model(model, tmp_path / "verified.db", image_dir, tmp_path / "scratch", MappingConfig())
    errors = pose_errors(completed, pycolmap.Reconstruction(str(truth_dir))).summary()
    assert target in completed.reg_image_ids() and errors["registered"] == 6
    assert errors["auc@5"] > 90  # every pair's relative pose right again, the turned image's too
