"""Each loss on hand-built tensors with known values."""

import math

import pytest
import torch

from pmatch_sfm.training.losses import (
    LossWeights,
    certainty_loss,
    global_matching_loss,
    homography_loss,
    refinement_loss,
    refinement_masks,
    total_loss,
)
from pmatch_sfm.training.supervision import DenseTruth


def test_global_matching_loss_matches_the_definition():
    logits = torch.tensor([[[2.0, 0.0], [0.0, 1.0]]])
    targets = torch.tensor([[0, -1]])  # cell 0 matches cell 0, cell 1 has no match
    p = logits.softmax(2) * logits.softmax(1)
    expected = -torch.log(p[0, 0, 0]) - torch.log(1 - p[0].flatten()[1:]).mean()
    assert global_matching_loss(logits, targets).item() == pytest.approx(expected.item(), rel=1e-5)


def _reference_global_loss(logits: torch.Tensor, targets0: torch.Tensor, targets1: torch.Tensor) -> torch.Tensor:
    """The definition, by autograd in float64: mean over both directions (the second on C^T)."""
    losses = []
    for matrix, targets in ((logits, targets0), (logits.transpose(1, 2), targets1)):
        log_p = matrix.log_softmax(2) + matrix.log_softmax(1)
        positive = torch.zeros_like(log_p, dtype=torch.bool)
        item, cell = torch.nonzero(targets >= 0, as_tuple=True)
        positive[item, cell, targets[item, cell]] = True
        losses.append(-log_p[positive].mean() - torch.log(-torch.expm1(log_p[~positive])).mean())
    return sum(losses) / 2


@pytest.mark.parametrize("spread", [3.0, 8.0])
def test_global_matching_loss_of_both_directions_and_its_gradient_match_autograd(spread):
    torch.manual_seed(0)
    logits = (torch.randn(2, 12, 15, dtype=torch.float64) * spread).requires_grad_()
    targets0 = torch.randint(-1, 15, (2, 12))
    targets1 = torch.randint(-1, 12, (2, 15))
    expected = _reference_global_loss(logits, targets0, targets1)
    (expected_grad,) = torch.autograd.grad(expected, logits)
    fast = logits.detach().float().requires_grad_()
    loss = global_matching_loss(fast, targets0, targets1)
    (3.0 * loss).backward()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-4)
    torch.testing.assert_close(fast.grad.double(), 3.0 * expected_grad, rtol=1e-3, atol=1e-6)


def test_global_matching_loss_descends_on_logits_of_gamma_0_1_scale():
    # With gamma = 0.1 logits span hundreds: the softmax terms underflow and P reaches 1 - 1e-6.
    torch.manual_seed(0)
    logits = (torch.randn(2, 40, 50) * 150).requires_grad_()
    targets0, targets1 = torch.randint(-1, 50, (2, 40)), torch.randint(-1, 40, (2, 50))
    loss = global_matching_loss(logits, targets0, targets1)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(logits.grad).all()
    with torch.no_grad():
        stepped = global_matching_loss(logits - 0.1 * logits.grad / logits.grad.norm(), targets0, targets1)
    assert stepped < loss


def test_global_matching_loss_of_two_directions_is_the_mean_of_each():
    torch.manual_seed(1)
    logits = torch.randn(1, 6, 4) * 4
    targets0, targets1 = torch.tensor([[0, 1, -1, 3, 2, -1]]), torch.tensor([[5, -1, 0, 1]])
    both = global_matching_loss(logits, targets0, targets1)
    each = (global_matching_loss(logits, targets0) + global_matching_loss(logits.transpose(1, 2), targets1)) / 2
    assert both.item() == pytest.approx(each.item(), rel=1e-5)


def test_global_matching_loss_is_small_for_a_confident_correct_matrix():
    logits = torch.eye(6)[None] * 50
    good = global_matching_loss(logits, torch.arange(6)[None])
    wrong = global_matching_loss(logits, torch.roll(torch.arange(6), 1)[None])
    assert good.item() < 1e-3 and wrong.item() > 10


def test_refinement_loss_is_the_mean_end_point_error_on_the_mask():
    truth = torch.zeros(1, 2, 2, 2)
    warp = truth.clone()
    warp[0, 0, 0] = torch.tensor([3.0, 4.0])  # error 5
    warp[0, 1, 1] = torch.tensor([1.0, 0.0])  # error 1, masked out
    mask = torch.tensor([[[True, True], [True, False]]])
    assert refinement_loss(warp, truth, mask).item() == pytest.approx(5 / 3)
    assert refinement_loss(warp, truth, torch.zeros_like(mask)).item() == 0.0
    # In pixels of a 100x400 support image: x errors count 200x, y errors 50x.
    in_pixels = refinement_loss(warp, truth, mask, pixels_hw=(100, 400)).item()
    assert in_pixels == pytest.approx((600**2 + 200**2) ** 0.5 / 3)


def test_certainty_loss_balances_positives_and_negatives():
    logits = torch.tensor([[0.0, 0.0, 0.0]])
    valid = torch.tensor([[True, False, False]])
    assert certainty_loss(logits, valid).item() == pytest.approx(2 * math.log(2), rel=1e-6)
    confident = torch.tensor([[20.0, -20.0, -20.0]])
    assert certainty_loss(confident, valid).item() < 1e-6


def test_homography_loss_ignores_a_common_offset_on_a_plane_but_not_across_planes():
    truth = torch.rand(1, 4, 4, 2)
    valid = torch.ones(1, 4, 4, dtype=torch.bool)
    one_plane = torch.zeros(1, 4, 4, dtype=torch.int64)
    shifted = truth + 0.3  # the same offset everywhere: correspondence differences are exact
    g = torch.Generator().manual_seed(0)
    assert homography_loss(shifted, truth, valid, one_plane, 50, g).item() == pytest.approx(0.0, abs=1e-6)
    bent = truth.clone()
    bent[0, :, 2:] += 0.5  # the right half moves: differences change by 0.5 in x and y
    two_planes = one_plane.clone()
    two_planes[0, :, 2:] = 1
    assert homography_loss(bent, truth, valid, two_planes, 50, g).item() == pytest.approx(0.0, abs=1e-6)
    assert homography_loss(bent, truth, valid, one_plane, 200, g).item() == pytest.approx(0.5, abs=0.15)


def test_refinement_masks_follow_the_previous_scale_error():
    truth8 = DenseTruth(torch.zeros(1, 1, 1, 2), torch.ones(1, 1, 1, dtype=torch.bool), torch.zeros(1, 1, 1))
    truth4 = DenseTruth(torch.zeros(1, 2, 2, 2), torch.ones(1, 2, 2, dtype=torch.bool), torch.zeros(1, 2, 2))
    warps = {8: torch.full((1, 1, 1, 2), 0.5), 4: torch.zeros(1, 2, 2, 2)}
    masks = refinement_masks(warps, {8: truth8, 4: truth4}, {4: 0.1})
    assert masks[8].all() and not masks[4].any()  # coarse error 0.71 > 0.1
    masks = refinement_masks(warps, {8: truth8, 4: truth4}, {4: 1.0})
    assert masks[4].all()


def test_total_loss_weights():
    ones = {s: torch.tensor(1.0) for s in (8, 4, 2, 1)}
    weights = LossWeights()
    value = total_loss(ones, ones, torch.tensor(2.0), ones, weights)
    expected = (4 * (1 + 0.01)) / 4 + 0.7 * 2 + 0.02 * 4 / 4
    assert value.item() == pytest.approx(expected)
