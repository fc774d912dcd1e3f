"""An exponential moving average of a model's weights, validated next to the trained weights.

At a constant learning rate and a small batch the weights wander around what they have learned,
and their average over the last few hundred steps can match better than any one step (the model
card compares the two along the shipped run). The average never feeds back into the
optimisation, so switching it on or off leaves a run's trajectory unchanged.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn


class WeightAverage:
    """``average <- decay * average + (1 - decay) * weights`` after every step.

    Every floating-point parameter and buffer is averaged (BatchNorm statistics included);
    integer buffers (BatchNorm's batch counter) are copied.

    Args:
        model: the trained model; the average starts as a copy of it.
        decay: in ``(0, 1)``; the average's mean age is ``decay / (1 - decay)`` steps.
        state: a :meth:`state_dict` to resume from instead of ``model``'s weights.
    """

    def __init__(self, model: nn.Module, decay: float, state: dict[str, Any] | None = None) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"the weight average's decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        if state is not None:
            self.model.load_state_dict(state)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards ``model``'s current weights (same architecture)."""
        current = model.state_dict()
        for name, tensor in self.model.state_dict().items():
            if tensor.is_floating_point():
                tensor.lerp_(current[name], 1.0 - self.decay)
            else:
                tensor.copy_(current[name])

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The averaged weights, keyed like ``model.state_dict()``."""
        return self.model.state_dict()
