"""A module's training flag survives a block run in evaluation mode, errors included."""

import pytest
from torch import nn

from pmatch_sfm.model.modes import evaluation_mode


@pytest.mark.parametrize("training", [True, False])
def test_the_training_flag_is_restored_after_the_block_and_after_an_error(training):
    module = nn.Sequential(nn.Linear(2, 2), nn.Dropout()).train(training)
    with evaluation_mode(module):
        assert not module.training and not module[1].training
    assert module.training is training and module[1].training is training
    with pytest.raises(RuntimeError), evaluation_mode(module):
        raise RuntimeError("inside")
    assert module.training is training
