"""The mapping budget: tracks from verified matches, which of them the mapper sees, and the full model."""

import numpy as np
import pycolmap
import pytest

from pmatch_sfm.sfm.evaluate import pose_errors
from pmatch_sfm.sfm.mapping import MappingConfig, read_budget_report, run_mapping
from pmatch_sfm.sfm.mapping_budget import MappingBudget, connected_components, pick_tracks, write_budget_database
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct


def components_by_search(num_nodes, edges):
    """Reference labels: the smallest node of each component, by breadth-first search."""
    neighbours = [[] for _ in range(num_nodes)]
    for a, b in edges:
        neighbours[a].append(b)
        neighbours[b].append(a)
    labels = [-1] * num_nodes
    for start in range(num_nodes):
        if labels[start] < 0:
            frontier, members = [start], [start]
            labels[start] = start
            while frontier:
                node = frontier.pop()
                for other in neighbours[node]:
                    if labels[other] < 0:
                        labels[other] = start
                        frontier.append(other)
                        members.append(other)
    return labels


@pytest.mark.parametrize("seed", range(3))
def test_connected_components_agree_with_a_graph_search(seed):
    rng = np.random.default_rng(seed)
    edges = rng.integers(0, 300, size=(250, 2))
    assert connected_components(300, edges).tolist() == components_by_search(300, edges)


def three_image_tracks():
    """Three 100x100 images; track A in all three (top-left), B in images 0-1 (top-left), C in 0-1 (bottom-right)."""
    keypoints = [np.array([[10.0, 10], [20, 20], [90, 90]]), np.array([[11.0, 10], [21, 20], [91, 90]]),
                 np.array([[12.0, 10]])]
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    matches = [np.array([[0, 0], [1, 1], [2, 2]]), np.array([[0, 0]]), np.array([[0, 0]])]
    return keypoints, [(100, 100)] * 3, pairs, matches


def test_the_longest_track_is_picked_first():
    keypoints, sizes, pairs, matches = three_image_tracks()
    masks, report = pick_tracks(keypoints, sizes, pairs, matches, MappingBudget(per_image=1, grid=1))
    assert [m.tolist() for m in masks] == [[True, False, False], [True], [True]]  # only track A
    assert (report.tracks, report.picked_tracks, report.matches, report.picked_matches) == (3, 1, 5, 3)
    assert report.max_observations_per_image == 1


def test_every_cell_gives_its_best_track_before_any_gives_a_second():
    keypoints, sizes, pairs, matches = three_image_tracks()
    # Two cells per side: A and B share the top-left cell, C is alone bottom-right; two picks per image.
    masks, _ = pick_tracks(keypoints, sizes, pairs, matches, MappingBudget(per_image=2, grid=2))
    assert masks[0].tolist() == [True, False, True]  # A (longest there) and C (its cell's best), not B


def test_the_pair_cap_keeps_the_longest_tracks():
    keypoints, sizes, pairs, matches = three_image_tracks()
    masks, _ = pick_tracks(keypoints, sizes, pairs, matches, MappingBudget(per_image=10, grid=1, per_pair=1))
    assert masks[0].tolist() == [True, False, False]


@pytest.mark.parametrize("field, value", [("per_image", 0), ("grid", 0), ("per_pair", 0)])
def test_bad_budgets_are_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        MappingBudget(**{field: value})


def test_budgeted_mapping_sees_fewer_matches_and_returns_every_track(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    summary = reconstruct(image_dir, tmp_path / "run", ReconstructConfig(mapping=MappingConfig(budget=None)),
                          matcher=oracle)
    database, truth_model = tmp_path / "run" / "database.db", pycolmap.Reconstruction(str(truth))
    budget = MappingBudget(per_image=150)
    report = write_budget_database(database, tmp_path / "budget.db", budget)
    with pycolmap.Database.open(str(tmp_path / "budget.db")) as db:
        kept = sum(len(g.inlier_matches) for g in db.read_two_view_geometries()[1])
        assert db.num_matches() == 0 and db.num_keypoints() > 0  # raw matches left out, keypoints kept
    assert kept == report.picked_matches < report.matches / 2
    models = run_mapping(database, image_dir, tmp_path / "sparse", MappingConfig(budget=budget))
    assert read_budget_report(tmp_path / "sparse") == report
    budgeted = models[0]
    assert budgeted.num_reg_images() == 6
    # Every track is triangulated after mapping: about as many points as mapping everything.
    assert budgeted.num_points3D() > 0.9 * summary["points"]
    errors = pose_errors(budgeted, truth_model).summary()
    assert errors["median_rotation_error_deg"] < 0.1 and errors["auc@5"] > 90
