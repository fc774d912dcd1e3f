"""The mapping budget: which keypoints and matches the mapper sees, and the full model."""

import numpy as np
import pycolmap
import pytest

from pmatch_sfm.sfm.evaluate import pose_errors
from pmatch_sfm.sfm.mapping import MappingConfig, read_budget_report, run_mapping
from pmatch_sfm.sfm.mapping_budget import MappingBudget, pick_matches, write_budget_database
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct


def three_image_tracks():
    """Three 100x100 images; track A in all three (top-left), B in images 0-1 (top-left), C in 0-1 (bottom-right)."""
    keypoints = [np.array([[10.0, 10], [20, 20], [90, 90]]), np.array([[11.0, 10], [21, 20], [91, 90]]),
                 np.array([[12.0, 10]])]
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    matches = [np.array([[0, 0], [1, 1], [2, 2]]), np.array([[0, 0]]), np.array([[0, 0]])]
    return keypoints, [(100, 100)] * 3, pairs, matches


def test_the_keypoint_matched_in_most_pairs_is_kept_first_with_its_matches():
    keypoints, sizes, pairs, matches = three_image_tracks()
    masks, report = pick_matches(keypoints, sizes, pairs, matches, MappingBudget(per_image=1, grid=1))
    assert [m.tolist() for m in masks] == [[True, False, False], [True], [True]]  # only track A
    assert (report.keypoints, report.picked_keypoints, report.matches, report.picked_matches) == (7, 3, 5, 3)
    assert report.max_observations_per_image == 1


def test_every_cell_gives_its_best_seed_before_any_gives_a_second():
    keypoints, sizes, pairs, matches = three_image_tracks()
    # Two cells per side: A and B share the top-left cell, C is alone bottom-right; two per image.
    masks, _ = pick_matches(keypoints, sizes, pairs, matches, MappingBudget(per_image=2, grid=2))
    assert masks[0].tolist() == [True, False, True]  # A (longest there) and C (its cell's best), not B


def test_the_pair_cap_keeps_the_matches_of_the_strongest_keypoints():
    keypoints, sizes, pairs, matches = three_image_tracks()
    masks, _ = pick_matches(keypoints, sizes, pairs, matches, MappingBudget(per_image=10, grid=1, per_pair=1))
    assert masks[0].tolist() == [True, False, False]


@pytest.mark.parametrize("per_image", [5, 40, 150])
def test_no_image_keeps_more_than_its_budget_and_every_kept_match_joins_kept_keypoints(per_image):
    rng = np.random.default_rng(per_image)
    keypoints = [rng.uniform(0, 100, (200, 2)) for _ in range(6)]
    pairs = np.array([(i, j) for i in range(6) for j in range(i + 1, 6)])
    matches = [np.stack([rng.permutation(200)[:120], rng.permutation(200)[:120]], 1) for _ in pairs]
    masks, report = pick_matches(keypoints, [(100, 100)] * 6, pairs, matches, MappingBudget(per_image=per_image))
    used = [set() for _ in range(6)]
    for (i, j), m, keep in zip(pairs, matches, masks, strict=True):
        used[i].update(m[keep, 0].tolist())
        used[j].update(m[keep, 1].tolist())
    assert max(len(u) for u in used) == report.max_observations_per_image <= per_image
    # Images agree on what they keep: most of each image's budget is matched to other kept keypoints.
    assert min(len(u) for u in used) >= 0.8 * per_image
    assert report.picked_matches == sum(int(k.sum()) for k in masks)


@pytest.mark.parametrize("field, value", [("per_image", 0), ("grid", 0), ("per_pair", 0)])
def test_bad_budgets_are_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        MappingBudget(**{field: value})


def test_budgeted_mapping_sees_fewer_matches_and_returns_every_point(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    summary = reconstruct(image_dir, tmp_path / "run", ReconstructConfig(mapping=MappingConfig(budget=None)),
                          matcher=oracle)
    database, truth_model = tmp_path / "run" / "database.db", pycolmap.Reconstruction(str(truth))
    budget = MappingBudget(per_image=400)
    report = write_budget_database(database, tmp_path / "budget.db", budget)
    with pycolmap.Database.open(str(tmp_path / "budget.db")) as db:
        kept = sum(len(g.inlier_matches) for g in db.read_two_view_geometries()[1])
        assert db.num_matches() == 0 and db.num_keypoints() > 0  # raw matches left out, keypoints kept
    assert kept == report.picked_matches < report.matches / 2
    models = run_mapping(database, image_dir, tmp_path / "sparse", MappingConfig(budget=budget))
    assert read_budget_report(tmp_path / "sparse") == report
    budgeted = models[0]
    assert budgeted.num_reg_images() == 6
    # Every match is triangulated after mapping: about as many points as mapping everything.
    assert budgeted.num_points3D() > 0.9 * summary.total.points
    errors = pose_errors(budgeted, truth_model).summary()
    assert errors["median_rotation_error_deg"] < 0.1 and errors["auc@5"] > 90


def observation_errors(model: pycolmap.Reconstruction) -> np.ndarray:
    """Reprojection error in pixels of every observation of every point of ``model``."""
    errors = []
    for point in model.points3D.values():
        for element in point.track.elements:
            image = model.image(element.image_id)
            projected = image.camera.img_from_cam(image.cam_from_world() * point.xyz)
            errors.append(np.linalg.norm(projected - image.points2D[element.point2D_idx].xy))
    return np.array(errors)


def test_the_final_adjustment_refines_the_completed_model(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "run", ReconstructConfig(mapping=MappingConfig(
        budget=MappingBudget(400), final_adjustment=False)), matcher=oracle)
    config = MappingConfig(budget=MappingBudget(per_image=400), final_adjustment=True)
    adjusted = run_mapping(tmp_path / "run" / "database.db", image_dir, tmp_path / "sparse", config)[0]
    plain = pycolmap.Reconstruction(str(tmp_path / "run" / "sparse" / "0"))
    assert adjusted.num_reg_images() == plain.num_reg_images() == 6
    moved = [np.linalg.norm(adjusted.image(i).cam_from_world().translation
                            - plain.image(i).cam_from_world().translation) for i in plain.reg_image_ids()]
    assert max(moved) > 0  # the poses were refined, not only the points
    errors = pose_errors(adjusted, pycolmap.Reconstruction(str(truth))).summary()
    assert errors["median_rotation_error_deg"] < 0.1


@pytest.mark.parametrize("max_error", [0.5, 1.0])
def test_no_observation_is_farther_than_the_reprojection_threshold(scene_dir, tmp_path, max_error):
    image_dir, _, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "run", ReconstructConfig(mapping=MappingConfig(budget=None)), matcher=oracle)
    config = MappingConfig(budget=MappingBudget(per_image=400), max_reprojection_error=max_error)
    model = run_mapping(tmp_path / "run" / "database.db", image_dir, tmp_path / "sparse", config)[0]
    # The oracle's matches carry 0.3 px of noise, so the default 2 px would keep errors above these.
    assert model.num_reg_images() == 6 and observation_errors(model).max() <= max_error + 1e-6


@pytest.mark.parametrize("field, value", [("max_reprojection_error", 0.0), ("final_adjustment_iterations", 0),
                                          ("final_adjustment_loss_scale", -1.0)])
def test_bad_mapping_settings_are_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        MappingConfig(**{field: value})
