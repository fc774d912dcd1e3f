"""Selection of oversampled matches by patch correlation, within cells of image 0."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pmatch_sfm.configuration import parse_setting, setting_spelling
from pmatch_sfm.matching.dense import DenseMatchingConfig, refinement_correlates_as_selection, sample_pair_matches
from pmatch_sfm.matching.patches import match_correlation
from pmatch_sfm.matching.screening import ScreeningConfig
from pmatch_sfm.matching.selection import SelectionConfig, cell_ranks, select_matches
from pmatch_sfm.matching.subpixel import SubpixelConfig, matches_affine
from pmatch_sfm.model.result import SparseMatches
from pmatch_sfm.sfm.reconstruct import screening_matching

from .test_propagation import bleeding_result, depth_edge_pair, true_matches
from .test_subpixel import SIZE0, affine_result, interior_points, smooth_texture, truth, warp_image


def cell_of(points: torch.Tensor, size_hw: tuple[int, int], bins: int) -> torch.Tensor:
    column_row = (points / torch.tensor([size_hw[1], size_hw[0]]) * bins).long()
    return column_row[:, 1] * bins + column_row[:, 0]


def test_ranks_count_from_the_best_of_each_cell_as_a_fraction_of_its_size():
    # Cells of a 2x2 grid over a 100x100 image: three matches top-left, one bottom-right; points on
    # or beyond the border belong to the nearest cell.
    points = torch.tensor([[10.0, 10.0], [20.0, 30.0], [-1.0, 5.0], [80.0, 90.0], [100.0, 100.0]])
    scores = torch.tensor([0.2, 0.9, 0.5, 0.1, 0.3])
    torch.testing.assert_close(cell_ranks(points, scores, (100, 100), 2),
                               torch.tensor([2 / 3, 0.0, 1 / 3, 0.5, 0.0]))


def test_selecting_keeps_every_field_of_the_chosen_rows():
    matches = SparseMatches(torch.arange(8.0).reshape(4, 2), torch.arange(8.0).reshape(4, 2) + 1,
                            torch.tensor([0.1, 0.2, 0.3, 0.4]), torch.arange(16.0).reshape(4, 2, 2))
    kept = matches.select(torch.tensor([2, 0]))
    torch.testing.assert_close(kept.keypoints1, matches.keypoints1[[2, 0]])
    torch.testing.assert_close(kept.scores, torch.tensor([0.3, 0.1]))
    torch.testing.assert_close(kept.affine, matches.affine[[2, 0]])
    assert SparseMatches(matches.keypoints0, matches.keypoints1, matches.scores).select(
        torch.tensor([True, False, True, False])).affine is None


def test_wrong_matches_give_way_to_right_ones_in_every_cell():
    image0 = smooth_texture(SIZE0, seed=9)
    image1 = warp_image(image0)
    points0 = interior_points(400)
    error = np.zeros((len(points0), 2))
    error[1::2] = 7.0  # every other match is wrong
    matches = SparseMatches(torch.from_numpy(points0).float(), torch.from_numpy(truth(points0) + error).float(),
                            torch.ones(len(points0)))
    config = SelectionConfig(bins=4)
    kept = select_matches(image0, image1, matches, affine_result(), len(points0) // 2, config)
    assert len(kept) == len(points0) // 2
    remaining = np.linalg.norm(kept.keypoints1.numpy() - truth(kept.keypoints0.numpy().astype(np.float64)), axis=1)
    # Half of them were wrong; a cell with more wrong than right matches must still keep its share.
    assert np.mean(remaining > 1e-3) < 0.05
    # Every cell keeps its share: half of its matches.
    before = torch.bincount(cell_of(matches.keypoints0, SIZE0, 4), minlength=16)
    after = torch.bincount(cell_of(kept.keypoints0, SIZE0, 4), minlength=16)
    assert ((after - before / 2).abs() <= 1).all()


def test_a_cell_with_one_match_keeps_it_even_when_it_correlates_worst():
    image0 = smooth_texture(SIZE0, seed=10)
    image1 = warp_image(image0)
    points0 = interior_points(200)
    lone = np.array([[SIZE0[1] - 35.0, SIZE0[0] - 35.0]])  # the bottom-right cell of a 2x2 grid
    points0 = np.concatenate([points0[(points0[:, 0] < SIZE0[1] / 2) & (points0[:, 1] < SIZE0[0] / 2)], lone])
    error = np.zeros((len(points0), 2))
    error[-1] = 7.0
    matches = SparseMatches(torch.from_numpy(points0).float(), torch.from_numpy(truth(points0) + error).float(),
                            torch.ones(len(points0)))
    kept = select_matches(image0, image1, matches, affine_result(), 10, SelectionConfig(bins=2))
    assert len(kept) == 10 and bool((kept.keypoints0 == matches.keypoints0[-1]).all(dim=1).any())


def test_oversampled_matches_at_a_bleeding_depth_edge_keep_the_right_ones():
    """Matches at a depth edge where the warp bleeds: the sampling draws twice as many as asked
    for, the propagation mends most, and the selection drops those it could not."""
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    without = sample_pair_matches(result, image0, image1, DenseMatchingConfig(num_matches=800, selection=None), 0)
    with_selection = sample_pair_matches(result, image0, image1, DenseMatchingConfig(num_matches=800), 0)

    def wrong(matches: SparseMatches) -> float:
        return float(((matches.keypoints1 - true_matches(matches.keypoints0)).norm(dim=1) > 1).float().mean())
    assert len(without) == len(with_selection) == 800
    assert wrong(without) > 0.05 and wrong(with_selection) < 0.7 * wrong(without)


def test_fewer_matches_than_asked_for_are_all_kept_and_bad_inputs_refused():
    image0 = smooth_texture(SIZE0)
    matches = SparseMatches(torch.tensor([[50.0, 50.0]]), torch.tensor([[60.0, 40.0]]), torch.ones(1))
    assert select_matches(image0, warp_image(image0), matches, affine_result(), 5) is matches
    with pytest.raises(ValueError, match="num"):
        select_matches(image0, warp_image(image0), matches, affine_result(), 0)
    with pytest.raises(ValueError, match="image1 is"):
        select_matches(image0, warp_image(image0)[:-1], matches, affine_result(), 5)


def test_a_correlation_measured_before_is_the_one_that_ranks():
    image0 = smooth_texture(SIZE0, seed=9)
    image1 = warp_image(image0)
    points0 = interior_points(200)
    error = np.zeros((len(points0), 2))
    error[1::2] = 7.0
    matches = SparseMatches(torch.from_numpy(points0).float(), torch.from_numpy(truth(points0) + error).float(),
                            torch.ones(len(points0)))
    flipped = torch.from_numpy(np.where(error[:, 0] > 0, 0.9, 0.1)).float()  # the wrong ones rank first

    def wrong_share(kept: SparseMatches) -> float:
        errors = np.linalg.norm(kept.keypoints1.numpy() - truth(kept.keypoints0.numpy().astype(np.float64)), axis=1)
        return float(np.mean(errors > 1))
    assert wrong_share(select_matches(image0, image1, matches, affine_result(), 100, SelectionConfig(bins=4))) <= 0.1
    given = select_matches(image0, image1, matches, affine_result(), 100, SelectionConfig(bins=4), flipped)
    assert wrong_share(given) > 0.9
    with pytest.raises(ValueError, match="one value per match"):
        select_matches(image0, image1, matches, affine_result(), 100, correlation=flipped[:-1])


@pytest.mark.parametrize("options", [{"oversample": 0.5}, {"bins": 0}, {"radius": 0}, {"sigma": -1.0}])
def test_invalid_settings_are_refused(options):
    with pytest.raises(ValueError):
        SelectionConfig(**options)


def test_selection_spelling_round_trips():
    assert parse_setting(SelectionConfig, "off") is None
    assert parse_setting(SelectionConfig, "3") == SelectionConfig(oversample=3.0)
    assert parse_setting(SelectionConfig, "1.5:8") == SelectionConfig(oversample=1.5, bins=8)
    for config in (None, SelectionConfig(), SelectionConfig(oversample=2.5, bins=24)):
        assert parse_setting(SelectionConfig, setting_spelling(config)) == config
    for bad in ("", "x", "0.5", "2:0", "2:8:1", "2:8.5"):
        with pytest.raises(ValueError, match="OVERSAMPLE"):
            parse_setting(SelectionConfig, bad)


@pytest.mark.parametrize("selection", [SelectionConfig(), SelectionConfig(radius=4)])
def test_pair_matching_hands_the_selection_the_refinement_s_correlation_of_the_same_patches(monkeypatch, selection):
    from pmatch_sfm.matching import dense
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    config = DenseMatchingConfig(num_matches=800, selection=selection)
    given = []
    select = dense.select_matches

    def recorded(image0, image1, matches, result, num, config, correlation):
        given.append((matches, correlation))
        return select(image0, image1, matches, result, num, config, correlation)

    monkeypatch.setattr(dense, "select_matches", recorded)
    sample_pair_matches(result, image0, image1, config, 0)
    (matches, correlation), = given
    if selection.radius != config.subpixel.radius:
        assert correlation is None  # other patches: the selection measures its own
        return
    expected = match_correlation(image0, image1, matches.keypoints0, matches.keypoints1,
                                 matches_affine(result, matches), selection.radius, selection.sigma)
    torch.testing.assert_close(correlation, expected, rtol=0, atol=1e-4)


@pytest.mark.parametrize(("options", "reused"), [
    ({}, True),
    ({"selection": SelectionConfig(sigma=1.0)}, False),
    ({"subpixel": None}, False),
    ({"selection": None}, False),
    ({"propagation": None}, True),
    ({"propagation": None, "subpixel": SubpixelConfig(jacobian_span=3)}, False),
    ({"subpixel": SubpixelConfig(jacobian_span=3)}, True),  # the propagation's maps, whatever the span
])
def test_the_refinement_s_correlation_is_reused_only_where_the_selection_would_compute_it(options, reused):
    assert refinement_correlates_as_selection(DenseMatchingConfig(**options)) is reused


def test_matching_selects_by_default_but_screening_does_not():
    assert DenseMatchingConfig().selection == SelectionConfig()
    assert SelectionConfig().candidates(5000) == 10000
    assert screening_matching(DenseMatchingConfig(), ScreeningConfig()).selection is None


def test_more_matches_than_the_grids_hold_are_capped_there_with_a_warning(caplog):
    image0, image1 = depth_edge_pair()
    result = bleeding_result()
    grid = result.certainty0to1.shape[-2] * result.certainty0to1.shape[-1]
    with caplog.at_level("WARNING"):
        matches = sample_pair_matches(result, image0, image1, DenseMatchingConfig(num_matches=10**12), 0)
    assert 0 < len(matches) <= grid
    assert f"num_matches 1000000000000 is more than the {grid} points of the matching grids" in caplog.text
