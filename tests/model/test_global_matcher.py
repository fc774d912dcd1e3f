import pytest
import torch

from pmatch_sfm.model import global_matcher


@pytest.mark.parametrize("dim", [1, 2])
def test_softmax_weighted_sum_in_slices_equals_the_plain_softmax(monkeypatch, dim):
    torch.manual_seed(0)
    logits = torch.randn(2, 37, 53) * 20  # a sharp softmax, as gamma = 0.1 gives
    values = torch.randn(2, 5, logits.shape[dim])
    expected = (torch.einsum("bnm,bem->ben", logits.softmax(2), values) if dim == 2
                else torch.einsum("bnm,ben->bem", logits.softmax(1), values))
    monkeypatch.setattr(global_matcher, "SOFTMAX_SLICE_ELEMENTS", 6 * logits.shape[dim])  # uneven slices of 6
    with torch.no_grad():
        sliced = global_matcher._softmax_weighted_sum(logits, values, dim)
    whole = global_matcher._softmax_weighted_sum(logits.clone().requires_grad_(), values, dim)
    torch.testing.assert_close(sliced, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(sliced, whole.detach(), atol=1e-6, rtol=1e-6)


def test_softmax_weighted_sum_of_a_batch_in_slices_and_of_an_empty_axis(monkeypatch):
    torch.manual_seed(0)
    logits, values = torch.randn(3, 20, 30) * 20, torch.randn(3, 4, 30)
    expected = torch.einsum("bnm,bem->ben", logits.softmax(2), values)
    monkeypatch.setattr(global_matcher, "SOFTMAX_SLICE_ELEMENTS", 3 * 30 * 7)  # 7 rows of every item per slice
    with torch.no_grad():
        torch.testing.assert_close(global_matcher._softmax_weighted_sum(logits, values, 2), expected,
                                   atol=1e-5, rtol=1e-5)
        empty = global_matcher._softmax_weighted_sum(torch.randn(1, 0, 30), torch.randn(1, 4, 30), 2)
    assert empty.shape == (1, 4, 0)
