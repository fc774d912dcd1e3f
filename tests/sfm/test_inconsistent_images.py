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
