"""Running a module in evaluation mode for a while, whatever mode it was in."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from torch import nn


@contextmanager
def evaluation_mode(module: nn.Module) -> Iterator[nn.Module]:
    """``module`` in eval mode inside the block; its training flag is restored afterwards, also on errors."""
    was_training = module.training
    module.eval()
    try:
        yield module
    finally:
        module.train(was_training)
