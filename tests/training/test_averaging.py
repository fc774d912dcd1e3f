import pytest
import torch
from torch import nn

from pmatch_sfm.training.averaging import WeightAverage


def test_average_follows_the_closed_form_and_copies_integer_buffers():
    model = nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))
    start = {k: v.clone() for k, v in model.state_dict().items()}
    average = WeightAverage(model, decay=0.9)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
        model[1].running_mean.fill_(2.0)
        model[1].num_batches_tracked.fill_(7)
    for _ in range(5):
        average.update(model)
    now = model.state_dict()
    for name, value in average.state_dict().items():
        if value.is_floating_point():  # a_n = w + 0.9^n (a_0 - w)
            torch.testing.assert_close(value, now[name] + 0.9**5 * (start[name] - now[name]))
    assert average.state_dict()["1.num_batches_tracked"].item() == 7
    assert not any(p.requires_grad for p in average.model.parameters())
    assert all(p.requires_grad for p in model.parameters())  # the trained model is untouched


def test_average_resumes_from_its_state_and_refuses_a_bad_decay():
    model = nn.Linear(2, 2)
    state = {k: torch.full_like(v, 3.0) for k, v in model.state_dict().items()}
    assert all((v == 3.0).all() for v in WeightAverage(model, 0.99, state).state_dict().values())
    for decay in (0.0, 1.0, -0.5):
        with pytest.raises(ValueError, match="decay"):
            WeightAverage(model, decay)
