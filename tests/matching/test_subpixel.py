"""Photometric sub-pixel refinement against a known affine warp between two images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from pmatch_sfm.configuration import parse_setting, setting_spelling
from pmatch_sfm.coordinates import normalized_grid, normalized_to_pixels, pixels_to_normalized
from pmatch_sfm.matching.patches import match_correlation, standardize
from pmatch_sfm.matching.subpixel import (
    SubpixelConfig,
    gauss_newton_step,
    intensity_and_gradients,
    local_affine,
    refine_and_correlate,
    refine_matches,
)
from pmatch_sfm.model.result import MatchResult, SparseMatches

SIZE0, SIZE1 = (160, 200), (170, 210)  # (H, W)
# Image 0 -> image 1 in COLMAP pixels: q = A p + c (a 10 degree rotation and a 1.1x zoom).
ANGLE = np.deg2rad(10)
A = 1.1 * np.array([[np.cos(ANGLE), -np.sin(ANGLE)], [np.sin(ANGLE), np.cos(ANGLE)]])
C = np.array([12.3, -8.6])


def smooth_texture(size_hw: tuple[int, int], seed: int = 0) -> np.ndarray:
    """Blurred random noise with a full intensity range, ``(H, W, 3)`` uint8."""
    noise = np.random.default_rng(seed).random(size_hw).astype(np.float32)
    blurred = cv2.GaussianBlur(noise, (0, 0), 2.0)
    grey = (blurred - blurred.min()) / (blurred.max() - blurred.min()) * 255
    return np.repeat(grey.round().astype(np.uint8)[..., None], 3, axis=2)


def warp_image(image0: np.ndarray) -> np.ndarray:
    """Image 1: image 0 through ``q = A p + C`` (COLMAP pixels), sampled bicubically."""
    # OpenCV pixels are COLMAP pixels - 0.5: q' = A p' + C + (A - I) 0.5.
    forward = np.hstack([A, (C + (A - np.eye(2)) @ [0.5, 0.5])[:, None]])
    return cv2.warpAffine(image0, forward, (SIZE1[1], SIZE1[0]), flags=cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)


def affine_result(grid_hw: tuple[int, int] = (80, 100)) -> MatchResult:
    """A one-direction dense result whose warp is exactly ``A p + C``, on a half-resolution grid."""
    source = normalized_to_pixels(normalized_grid(*grid_hw, dtype=torch.float64), SIZE0)
    target = source @ torch.from_numpy(A).T + torch.from_numpy(C)
    warp = pixels_to_normalized(target, SIZE1).float()[None]
    return MatchResult(warp, torch.ones(1, *grid_hw), None, None, SIZE0, SIZE1)


def truth(points0: np.ndarray) -> np.ndarray:
    return points0 @ A.T + C


def interior_points(count: int, seed: int = 1) -> np.ndarray:
    """Points of image 0 whose patches lie inside both images."""
    rng = np.random.default_rng(seed)
    points = rng.uniform([30, 30], [SIZE0[1] - 30, SIZE0[0] - 30], (count * 4, 2))
    mapped = truth(points)
    inside = np.all((mapped > 15) & (mapped < [SIZE1[1] - 15, SIZE1[0] - 15]), axis=1)
    return points[inside][:count]


def matches_with_error(points0: np.ndarray, error: np.ndarray) -> SparseMatches:
    return SparseMatches(torch.from_numpy(points0).float(), torch.from_numpy(truth(points0) + error).float(),
                         torch.ones(len(points0)))


def test_the_local_affine_map_is_the_jacobian_of_the_warp():
    affine = local_affine(affine_result(), torch.from_numpy(interior_points(50)).float())
    assert affine.shape == (50, 2, 2)
    torch.testing.assert_close(affine, torch.from_numpy(A).float().expand(50, 2, 2), atol=1e-3, rtol=0)


def test_refinement_recovers_a_known_warp_to_a_small_fraction_of_a_pixel():
    image0 = smooth_texture(SIZE0)
    image1 = warp_image(image0)
    points0 = interior_points(300)
    error = np.random.default_rng(2).uniform(-1.5, 1.5, (len(points0), 2))
    refined = refine_matches(image0, image1, matches_with_error(points0, error), affine_result())
    remaining = np.linalg.norm(refined.keypoints1.numpy() - truth(points0), axis=1)
    assert np.median(np.linalg.norm(error, axis=1)) > 0.8
    assert np.median(remaining) < 0.05 and np.quantile(remaining, 0.95) < 0.15
    torch.testing.assert_close(refined.keypoints0, torch.from_numpy(points0).float())


def test_converged_matches_stop_iterating_where_the_others_would_end_too():
    image0 = smooth_texture(SIZE0)
    image1 = warp_image(image0)
    points0 = interior_points(300)
    matches = matches_with_error(points0, np.random.default_rng(2).uniform(-1.5, 1.5, (len(points0), 2)))
    every_step = refine_matches(image0, image1, matches, affine_result(), SubpixelConfig(converged_step=0.0))
    stopping = refine_matches(image0, image1, matches, affine_result())
    apart = (every_step.keypoints1 - stopping.keypoints1).norm(dim=1)
    assert float(apart.median()) < 1e-3 and float(apart.max()) < 0.01


def test_the_batched_step_is_the_damped_gauss_newton_step_of_the_standardised_residual():
    generator = torch.Generator().manual_seed(3)
    samples = torch.rand(3, 200, 121, generator=generator)
    samples[1:] -= 0.3  # gradients with a mean that the step must take out
    template, _ = standardize(torch.rand(200, 121, generator=generator))
    patch, deviation = standardize(samples[0])
    jacobian = ((samples[1:] - samples[1:].mean(dim=2, keepdim=True)) / deviation).permute(1, 2, 0)  # (n, P, 2)
    hessian = jacobian.transpose(1, 2) @ jacobian
    hessian += 1e-3 * hessian.diagonal(dim1=1, dim2=2).sum(-1)[:, None, None] * torch.eye(2)
    step = -torch.linalg.solve(hessian, (jacobian.transpose(1, 2) @ (patch - template)[..., None])[..., 0])
    step = step / step.norm(dim=1, keepdim=True).clamp_min(1)
    ones = torch.ones_like(template)
    correlation, batched = gauss_newton_step(samples.clone(), torch.stack([template, ones], dim=1))
    torch.testing.assert_close(correlation, (patch * template).mean(dim=1), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(batched, step, rtol=1e-3, atol=1e-5)
    assert (batched.norm(dim=1) <= 1 + 1e-6).all() and (step.norm(dim=1) < 0.999).any()


def test_a_match_s_own_affine_map_shapes_its_patch_and_stays_with_it():
    """A result whose warp is a plain translation has the wrong Jacobian; matches that carry the
    true map (as propagated ones do) still refine, and keep the map through the verification."""
    image0 = smooth_texture(SIZE0, seed=6)
    image1 = warp_image(image0)
    points0 = interior_points(200)
    source = normalized_to_pixels(normalized_grid(80, 100), SIZE0)
    translation = MatchResult(pixels_to_normalized(source + torch.tensor([12.0, -8.0]), SIZE1)[None],
                              torch.ones(1, 80, 100), None, None, SIZE0, SIZE1)
    error = np.random.default_rng(7).uniform(-1.5, 1.5, (len(points0), 2))
    plain = matches_with_error(points0, error)
    carried = SparseMatches(plain.keypoints0, plain.keypoints1, plain.scores,
                            torch.from_numpy(A).float().expand(len(points0), 2, 2).clone())

    def median_error(matches: SparseMatches) -> float:
        return float(np.median(np.linalg.norm(matches.keypoints1.numpy() - truth(points0), axis=1)))
    assert median_error(refine_matches(image0, image1, carried, translation)) < 0.05
    assert median_error(refine_matches(image0, image1, plain, translation)) > 0.2
    verified = refine_matches(image0, image1, carried, translation, SubpixelConfig(discard_below=0.5))
    assert len(verified) > 0.9 * len(points0) and verified.affine.shape == (len(verified), 2, 2)


def test_gain_and_bias_changes_do_not_stop_the_refinement():
    image0 = smooth_texture(SIZE0, seed=3)
    image1 = (0.5 * warp_image(image0).astype(np.float32) + 60).astype(np.uint8)
    points0 = interior_points(200)
    error = np.full((len(points0), 2), 0.8)
    refined = refine_matches(image0, image1, matches_with_error(points0, error), affine_result())
    assert np.median(np.linalg.norm(refined.keypoints1.numpy() - truth(points0), axis=1)) < 0.1


def test_flat_patches_keep_their_position_and_wrong_matches_move_at_most_max_shift():
    image0 = smooth_texture(SIZE0, seed=4)
    image0[:, : SIZE0[1] // 2] = 128  # flat left half
    image1 = warp_image(image0)
    flat = np.array([[40.0, 60.0], [50.0, 100.0], [45.0, 130.0]])
    refined = refine_matches(image0, image1, matches_with_error(flat, np.full((3, 2), 0.7)), affine_result())
    torch.testing.assert_close(refined.keypoints1, torch.from_numpy(truth(flat) + 0.7).float())
    textured = interior_points(100)
    textured = textured[textured[:, 0] > SIZE0[1] // 2 + 20][:20]
    wrong = matches_with_error(textured, np.full((len(textured), 2), 12.0))  # far outside the basin
    config = SubpixelConfig()
    moved = (refine_matches(image0, image1, wrong, affine_result(), config).keypoints1 - wrong.keypoints1).norm(dim=1)
    assert len(textured) == 20 and moved.max() <= config.max_shift + 1e-4


@pytest.mark.parametrize("discard_below", [None, 0.9])
def test_the_correlation_measured_by_the_refinement_is_that_of_the_returned_matches(discard_below):
    image0 = smooth_texture(SIZE0, seed=6)
    image1 = warp_image(image0)
    points0 = interior_points(90)
    error = np.full((len(points0), 2), 0.6)
    error[::3] = 15.0  # every third is wrong: it keeps its position, and with a threshold it goes
    config = SubpixelConfig(discard_below=discard_below)
    refined, correlation = refine_and_correlate(image0, image1, matches_with_error(points0, error), affine_result(),
                                                config)
    affine = torch.from_numpy(A).float().expand(len(refined), 2, 2)
    expected = match_correlation(image0, image1, refined.keypoints0, refined.keypoints1, affine, config.radius,
                                 config.sigma)
    assert len(refined) == (60 if discard_below else 90)
    torch.testing.assert_close(correlation, expected, rtol=0, atol=1e-4)
    assert correlation.min() < 0.5 if discard_below is None else correlation.min() >= 0.9


def test_photometric_verification_drops_the_matches_that_do_not_correlate():
    image0 = smooth_texture(SIZE0, seed=5)
    image1 = warp_image(image0)
    points0 = interior_points(60)
    error = np.zeros((len(points0), 2))
    error[::3] = 15.0  # every third match is wrong
    matches = matches_with_error(points0, error)
    verified = refine_matches(image0, image1, matches, affine_result(), SubpixelConfig(discard_below=0.9))
    kept = np.linalg.norm(verified.keypoints1.numpy() - truth(verified.keypoints0.numpy().astype(np.float64)), axis=1)
    assert len(verified) == len(points0) - len(points0[::3]) and kept.max() < 0.2
    assert len(refine_matches(image0, image1, matches, affine_result())) == len(points0)


def test_no_matches_and_bad_inputs():
    image0, result = smooth_texture(SIZE0), affine_result()
    image1 = warp_image(image0)
    empty = SparseMatches(torch.zeros(0, 2), torch.zeros(0, 2), torch.zeros(0))
    assert len(refine_matches(image0, image1, empty, result)) == 0
    with pytest.raises(ValueError, match="image1 is"):
        refine_matches(image0, image0, empty, result)
    with pytest.raises(ValueError, match="uint8/uint16"):
        intensity_and_gradients(image0.astype(np.float32), 1.0)
    with pytest.raises(ValueError, match="3 colour channels"):
        intensity_and_gradients(np.zeros((10, 10, 4), np.uint8), 1.0)
    grey16 = intensity_and_gradients((image0[..., 0].astype(np.uint16) * 257), 0.0)
    torch.testing.assert_close(grey16[0], intensity_and_gradients(image0, 0.0)[0], atol=1e-5, rtol=0)
    for field, value, message in (("radius", 0, "radius"), ("sigma", -1.0, "sigma"), ("iterations", 0, "iterations"),
                                  ("max_shift", 0.0, "max_shift"), ("min_correlation", 1.0, "min_correlation"),
                                  ("jacobian_span", 0, "jacobian_span"), ("discard_below", 1.0, "discard_below")):
        with pytest.raises(ValueError, match=message):
            SubpixelConfig(**{field: value})


def test_the_command_line_spelling_of_the_refinement():
    assert parse_setting(SubpixelConfig, "off") is None
    assert parse_setting(SubpixelConfig, "4") == SubpixelConfig(radius=4)
    assert parse_setting(SubpixelConfig, "3:1.5") == SubpixelConfig(radius=3, sigma=1.5)
    assert parse_setting(SubpixelConfig, "5:0.7:0.8") == SubpixelConfig(radius=5, sigma=0.7, discard_below=0.8)
    assert parse_setting(SubpixelConfig, "5::0.8") == SubpixelConfig(radius=5, discard_below=0.8)
    for config in (None, SubpixelConfig(), SubpixelConfig(radius=3, sigma=1.5, discard_below=0.8)):
        assert parse_setting(SubpixelConfig, setting_spelling(config)) == config
    for text in ("big", "0", "3:x", "5:0.7:2", "5:0.7:0.8:1"):
        with pytest.raises(ValueError, match="RADIUS"):
            parse_setting(SubpixelConfig, text)
