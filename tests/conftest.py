"""Shared fixtures: small deterministic models and synthetic images."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pmatch_sfm import PMatch


@pytest.fixture(scope="session")
def small_model() -> PMatch:
    """A randomly initialised ``small`` PMatch in eval mode (seeded)."""
    torch.manual_seed(0)
    return PMatch.from_preset("small").eval()


def textured_image(height: int, width: int, seed: int = 0) -> np.ndarray:
    """Smooth random RGB texture ``(H, W, 3)`` uint8."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((height // 8 + 2, width // 8 + 2, 3))
    up = np.kron(coarse, np.ones((8, 8, 1)))[:height, :width]
    return (up * 255).astype(np.uint8)


@pytest.fixture
def image_pair() -> tuple[np.ndarray, np.ndarray]:
    return textured_image(96, 128, seed=1), textured_image(80, 120, seed=2)
