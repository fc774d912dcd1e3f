"""Propagation of neighbours' warps at a synthetic depth edge whose warp bleeds across it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from pmatch_sfm.configuration import parse_setting, setting_spelling
from pmatch_sfm.coordinates import normalized_grid, normalized_to_pixels, pixels_to_normalized
from pmatch_sfm.matching.dense import DenseMatchingConfig
from pmatch_sfm.matching.propagation import PropagationConfig, best_per_row, neighbour_offsets, propagate_matches
from pmatch_sfm.matching.screening import ScreeningConfig
from pmatch_sfm.model.result import MatchResult, SparseMatches
from pmatch_sfm.sfm.reconstruct import screening_matching

from .test_subpixel import smooth_texture

SIZE = (120, 200)  # (H, W) of both images
# A foreground square (columns [FRONT_LEFT, FRONT_RIGHT) of image 0) moves DISPARITY px to the
# left in image 1; the background stays. The network-like warp gives the foreground's motion to
# BLEED px of background on its right, where the background is visible in both images.
FRONT_LEFT, FRONT_RIGHT, FRONT_TOP, FRONT_BOTTOM = 60, 120, 20, 100
DISPARITY, BLEED = 16.0, 8.0
STILL = (np.eye(2), np.zeros(2))
# A background that zooms, shears and moves instead (q = A p + c in COLMAP pixels): A is far from
# symmetric, so carrying a neighbour's match with A.T instead of A misses by 1 px or more.
SHEARED = (np.array([[1.1, 0.15], [-0.1, 1.05]]), np.array([-22.0, -4.0]))


def depth_edge_pair(background_motion: tuple[np.ndarray, np.ndarray] = STILL) -> tuple[np.ndarray, np.ndarray]:
    """Image 0 and image 1 of the scene: two different textures, the front one shifted in image 1,
    the background moved by ``background_motion`` ``(A, c)``."""
    background, front = smooth_texture(SIZE, seed=3), smooth_texture(SIZE, seed=4)
    a, c = background_motion
    # OpenCV pixels are COLMAP pixels - 0.5: q' = A p' + c + (A - I) 0.5.
    forward = np.hstack([a, (c + (a - np.eye(2)) @ [0.5, 0.5])[:, None]])
    image0 = background.copy()
    image1 = cv2.warpAffine(background, forward, (SIZE[1], SIZE[0]), flags=cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REFLECT)
    rows = slice(FRONT_TOP, FRONT_BOTTOM)
    image0[rows, FRONT_LEFT:FRONT_RIGHT] = front[rows, FRONT_LEFT:FRONT_RIGHT]
    shift = int(DISPARITY)
    image1[rows, FRONT_LEFT - shift:FRONT_RIGHT - shift] = front[rows, FRONT_LEFT:FRONT_RIGHT]
    return image0, image1


def in_front(points: torch.Tensor, right: float = FRONT_RIGHT) -> torch.Tensor:
    """Whether COLMAP pixels of image 0 lie on the foreground square (extended to ``right``)."""
    x, y = points[..., 0], points[..., 1]
    return (x >= FRONT_LEFT) & (x < right) & (y >= FRONT_TOP) & (y < FRONT_BOTTOM)


def true_matches(points0: torch.Tensor, background_motion: tuple[np.ndarray, np.ndarray] = STILL,
                 right: float = FRONT_RIGHT) -> torch.Tensor:
    """Image-1 pixels of image-0 points ``(..., 2)``: the foreground (extended to ``right``) moves
    ``DISPARITY`` px to the left, the background by ``background_motion``."""
    a, c = (torch.from_numpy(x).float() for x in background_motion)
    front = points0 - torch.tensor([DISPARITY, 0.0])
    return torch.where(in_front(points0, right)[..., None], front, points0 @ a.T + c)


def bleeding_result(background_motion: tuple[np.ndarray, np.ndarray] = STILL) -> MatchResult:
    """A one-direction dense result on the pixel grid: the true warp, except that the foreground's
    motion covers ``BLEED`` px of background on the square's right."""
    source = normalized_to_pixels(normalized_grid(*SIZE), SIZE)
    target = true_matches(source, background_motion, right=FRONT_RIGHT + BLEED)
    return MatchResult(pixels_to_normalized(target, SIZE)[None], torch.ones(1, *SIZE), None, None, SIZE, SIZE)


def matches_of(result: MatchResult, points0: torch.Tensor) -> SparseMatches:
    """The result's warp at image-0 pixel centres ``points0`` as sparse matches."""
    source, target = result.pixels("0to1")
    rows, columns = (points0[:, 1] - 0.5).long(), (points0[:, 0] - 0.5).long()
    torch.testing.assert_close(source[rows, columns], points0)
    return SparseMatches(points0, target[0, rows, columns], torch.ones(len(points0)))


def grid_points(x_range: tuple[int, int], y_range: tuple[int, int]) -> torch.Tensor:
    """Pixel centres of image 0 in a box, ``(N, 2)``."""
    ys, xs = torch.meshgrid(torch.arange(*y_range), torch.arange(*x_range), indexing="ij")
    return torch.stack([xs, ys], dim=-1).reshape(-1, 2).float() + 0.5


@pytest.mark.parametrize("config", [PropagationConfig(), PropagationConfig(finalists=2),
                                    PropagationConfig(finalists=1, screening_step=3)])
def test_matches_in_the_bleeding_band_take_the_background_motion(config):
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    # Background pixels 2 to 8 px right of the edge, away from the square's corners.
    points0 = grid_points((FRONT_RIGHT + 2, FRONT_RIGHT + int(BLEED)), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    matches = matches_of(result, points0)
    before = (matches.keypoints1 - true_matches(points0)).norm(dim=1)
    assert before.min() > DISPARITY - 1e-3  # every match starts on the wrong side
    propagated = propagate_matches(image0, image1, matches, result, config)
    after = (propagated.keypoints1 - true_matches(points0)).norm(dim=1)
    assert float((after < 0.5).float().mean()) > 0.95
    torch.testing.assert_close(propagated.keypoints0, matches.keypoints0)
    torch.testing.assert_close(propagated.scores, matches.scores)


def test_candidates_follow_the_neighbours_affine_motion():
    image0, image1 = depth_edge_pair(SHEARED)
    result = bleeding_result(SHEARED)
    points0 = grid_points((FRONT_RIGHT + 2, FRONT_RIGHT + int(BLEED)), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    truth = true_matches(points0, SHEARED)
    assert bool(((truth > 8) & (truth < torch.tensor([SIZE[1] - 8, SIZE[0] - 8]))).all())  # inside image 1
    propagated = propagate_matches(image0, image1, matches_of(result, points0), result)
    after = (propagated.keypoints1 - truth).norm(dim=1)
    assert float((after < 0.25).float().mean()) > 0.9


def test_moved_matches_take_the_winning_neighbours_affine_map():
    """The dense warp's Jacobian at a bled point is the foreground's (a translation); a match moved
    onto the background's motion carries the background's map, the others keep their own."""
    image0, image1 = depth_edge_pair(SHEARED)
    result = bleeding_result(SHEARED)
    bled = grid_points((FRONT_RIGHT + 2, FRONT_RIGHT + int(BLEED) - 2), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    front = grid_points((FRONT_LEFT + 4, FRONT_RIGHT - 4), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    matches = matches_of(result, torch.cat([bled, front]))
    propagated = propagate_matches(image0, image1, matches, result)
    moved = (propagated.keypoints1 - matches.keypoints1).norm(dim=1) > 1
    assert bool(moved[:len(bled)].float().mean() > 0.9) and not bool(moved[len(bled):].any())
    background = torch.from_numpy(SHEARED[0]).float().expand(int(moved.sum()), 2, 2)
    torch.testing.assert_close(propagated.affine[moved], background, atol=1e-3, rtol=0)
    torch.testing.assert_close(propagated.affine[~moved], torch.eye(2).expand(int((~moved).sum()), 2, 2),
                               atol=1e-3, rtol=0)


def edge_band_matches(result: MatchResult) -> SparseMatches:
    """The result's matches on a band across the square's right edge, the bled pixels included."""
    return matches_of(result, grid_points((FRONT_RIGHT - 6, FRONT_RIGHT + int(BLEED) + 2), (FRONT_TOP, FRONT_BOTTOM)))


def test_matches_at_the_image_border_stay():
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    points0 = torch.cat([grid_points((0, 3), (30, 90)), grid_points((SIZE[1] - 3, SIZE[1]), (30, 90)),
                         grid_points((20, 180), (0, 3))])
    matches = matches_of(result, points0)
    torch.testing.assert_close(propagate_matches(image0, image1, matches, result).keypoints1, matches.keypoints1)


def test_correct_matches_on_both_sides_of_the_edge_stay():
    """Within a few pixels of the edge a patch is nearly half the other side, and the other
    side's motion may fit it by chance; 4 px away it holds."""
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    front = grid_points((FRONT_LEFT + 4, FRONT_RIGHT - 4), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    back = grid_points((FRONT_RIGHT + int(BLEED) + 4, SIZE[1] - 4), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    points0 = torch.cat([front, back])
    matches = matches_of(result, points0)
    propagated = propagate_matches(image0, image1, matches, result)
    torch.testing.assert_close(propagated.keypoints1, true_matches(points0))


def test_texture_less_patches_keep_the_network_match():
    flat = np.full((*SIZE, 3), 128, np.uint8)
    result = bleeding_result()
    points0 = grid_points((FRONT_RIGHT + 2, FRONT_RIGHT + int(BLEED)), (FRONT_TOP + 10, FRONT_BOTTOM - 10))
    matches = matches_of(result, points0)
    torch.testing.assert_close(propagate_matches(flat, flat, matches, result).keypoints1, matches.keypoints1)


def test_no_matches_and_mismatched_images():
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    empty = SparseMatches(torch.zeros(0, 2), torch.zeros(0, 2), torch.zeros(0))
    assert len(propagate_matches(image0, image1, empty, result)) == 0
    with pytest.raises(ValueError, match="image1 is"):
        propagate_matches(image0, image1[:-1], empty, result)
    batch = MatchResult(result.warp0to1.repeat(2, 1, 1, 1), result.certainty0to1.repeat(2, 1, 1), None, None,
                        SIZE, SIZE)
    with pytest.raises(ValueError, match="single pair"):
        propagate_matches(image0, image1, empty, batch)


def test_screening_keeps_the_winner_of_the_whole_patch_score():
    """With every candidate a finalist, the screened propagation is the exhaustive one (up to the
    rounding of the correlations, which can swap two neighbours that propose the same point)."""
    image0, image1 = depth_edge_pair(SHEARED)
    result = bleeding_result(SHEARED)
    matches = edge_band_matches(result)
    exhaustive = propagate_matches(image0, image1, matches, result, PropagationConfig(finalists=None))
    everyone = propagate_matches(image0, image1, matches, result, PropagationConfig(finalists=40))
    assert (exhaustive.keypoints1 != matches.keypoints1).any()
    torch.testing.assert_close(everyone.keypoints1, exhaustive.keypoints1, rtol=0, atol=1e-3)
    torch.testing.assert_close(everyone.affine, exhaustive.affine, rtol=0, atol=1e-3)


def test_neighbours_looked_up_in_groups_give_the_same_matches(monkeypatch):
    from pmatch_sfm.matching import propagation
    image0, image1 = depth_edge_pair(SHEARED)
    result = bleeding_result(SHEARED)
    matches = edge_band_matches(result)
    at_once = propagate_matches(image0, image1, matches, result)
    monkeypatch.setattr(propagation, "NEIGHBOURS_AT_ONCE", 3 * len(matches) + 1)  # three rings a call
    grouped = propagate_matches(image0, image1, matches, result)
    torch.testing.assert_close(grouped.keypoints1, at_once.keypoints1, rtol=0, atol=1e-4)
    torch.testing.assert_close(grouped.affine, at_once.affine, rtol=0, atol=1e-4)


def test_matches_no_candidate_can_beat_are_not_searched_and_the_result_is_the_same(monkeypatch):
    from pmatch_sfm.matching import propagation
    image0, image1 = depth_edge_pair(SHEARED)
    result = bleeding_result(SHEARED)
    matches = edge_band_matches(result)
    searched, candidates = [], propagation.neighbour_candidates

    def recorded(keypoints0, *args):
        searched.append(len(keypoints0))
        return candidates(keypoints0, *args)

    monkeypatch.setattr(propagation, "neighbour_candidates", recorded)
    pruned = propagate_matches(image0, image1, matches, result)
    monkeypatch.setattr(propagation, "CORRELATION_ROUNDING", float("inf"))  # search every match
    everything = propagate_matches(image0, image1, matches, result)
    assert searched[1] == len(matches) and 0 < searched[0] < len(matches)
    assert torch.equal(pruned.keypoints1, everything.keypoints1) and torch.equal(pruned.affine, everything.affine)


def test_best_per_row_keeps_the_highest_scores_of_each_row_and_the_first_of_ties():
    rows = torch.tensor([2, 0, 2, 2, 0, 5, 2])
    scores = torch.tensor([0.1, 0.3, 0.9, 0.5, 0.7, -1.0, 0.9])
    assert sorted(best_per_row(rows, scores, 1).tolist()) == [2, 4, 5]
    assert sorted(best_per_row(rows, scores, 2).tolist()) == [1, 2, 4, 5, 6]
    assert len(best_per_row(rows, scores, 10)) == len(rows)
    assert len(best_per_row(rows[:0], scores[:0], 2)) == 0


def test_neighbours_lie_on_the_rings():
    config = PropagationConfig(distances=(3.0, 10.0), directions=6)
    offsets = neighbour_offsets(config)
    assert offsets.shape == (12, 2)
    torch.testing.assert_close(offsets.norm(dim=1), torch.tensor([3.0] * 6 + [10.0] * 6))


@pytest.mark.parametrize("options", [{"distances": ()}, {"distances": (4.0, -1.0)}, {"directions": 0},
                                     {"radius": 0}, {"sigma": -1.0}, {"margin": -0.1}, {"margin": 2.0},
                                     {"min_correlation": 1.0}, {"min_correlation": -1.5},
                                     {"jacobian_span": 0}, {"finalists": 0}, {"screening_step": 0},
                                     {"screening_step": 11}])
def test_invalid_settings_are_refused(options):
    with pytest.raises(ValueError):
        PropagationConfig(**options)


def test_propagation_spelling_round_trips():
    assert parse_setting(PropagationConfig, "off") is None
    assert parse_setting(PropagationConfig, "4,8:0.1") == PropagationConfig(distances=(4.0, 8.0), margin=0.1)
    assert parse_setting(PropagationConfig, "4:0.1:0.5") == PropagationConfig(distances=(4.0,), margin=0.1,
                                                                              min_correlation=0.5)
    assert parse_setting(PropagationConfig, "4:0.1:0.5:all").finalists is None
    assert parse_setting(PropagationConfig, "4:0.1:0.5:3").finalists == 3
    for config in (None, PropagationConfig(), PropagationConfig(distances=(2.5, 6.0), margin=0.2, min_correlation=0),
                   PropagationConfig(finalists=None)):
        assert parse_setting(PropagationConfig, setting_spelling(config)) == config
    for bad in ("", "4,x", "4:0.1:2", "4:0.1:0.5:0", "4:0.1:0.5:1:2", "4:0.1:0.5:x", "-4"):
        with pytest.raises(ValueError, match="DISTANCES"):
            parse_setting(PropagationConfig, bad)


def test_matching_propagates_by_default_but_screening_does_not():
    assert DenseMatchingConfig().propagation == PropagationConfig()
    assert screening_matching(DenseMatchingConfig(), ScreeningConfig()).propagation is None
