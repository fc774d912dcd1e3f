"""Photometric changes between the views of a training pair (numpy, uint8 RGB in and out)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PhotometricConfig:
    """Ranges of the random photometric change applied to each view independently.

    Attributes:
        brightness: additive offset, uniform in +-this (fraction of 255).
        contrast: multiplicative gain, log-uniform in [1/c, c].
        gamma: exponent, log-uniform in [1/g, g].
        colour: per-channel gain, log-uniform in [1/k, k].
        noise: standard deviation of Gaussian noise, uniform in [0, this] (fraction of 255).
        blur_probability: chance of a Gaussian blur with sigma uniform in [0.3, 1.5].
        grayscale_probability: chance of turning the view grey (each view on its own, so both
            views of a pair are grey in only its square of the pairs).
        pair_grayscale_probability: chance of turning both views of a pair grey, as grey
            photo collections are (see :func:`augment_pair`).
        shadow_probability: chance of a shadow-like shading: the view is darkened by up to
            ``shadow_strength`` on one side of a random soft edge.
        shadow_strength: the most a shadow darkens, as a fraction of the intensity.
    """

    brightness: float = 0.15
    contrast: float = 1.4
    gamma: float = 1.4
    colour: float = 1.15
    noise: float = 0.03
    blur_probability: float = 0.2
    grayscale_probability: float = 0.1
    pair_grayscale_probability: float = 0.0
    shadow_probability: float = 0.0
    shadow_strength: float = 0.6


def _log_uniform(rng: np.random.Generator, bound: float, size: int | None = None) -> np.ndarray | float:
    return np.exp(rng.uniform(-np.log(bound), np.log(bound), size))


def shadow(shape: tuple[int, int], rng: np.random.Generator, strength: float) -> np.ndarray:
    """An ``(H, W, 1)`` float32 shading in ``[1 - strength, 1]``: dark on one side of a soft edge.

    The edge is a random line through the image; its softness is 2-30% of the image diagonal.
    """
    h, w = shape
    angle = rng.uniform(0, 2 * np.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    diagonal = float(np.hypot(h, w))
    distance = (xs - rng.uniform(0, w)) * np.cos(angle) + (ys - rng.uniform(0, h)) * np.sin(angle)
    softness = rng.uniform(0.02, 0.3) * diagonal
    dark = 1.0 / (1.0 + np.exp(-distance / softness))
    return (1.0 - rng.uniform(0.3, 1.0) * strength * dark)[..., None].astype(np.float32)


def _grey(x: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` with every channel the mean of the three."""
    return np.repeat(x.mean(axis=2, keepdims=True), 3, axis=2)


def augment(image: np.ndarray, rng: np.random.Generator, config: PhotometricConfig) -> np.ndarray:
    """Apply one random photometric change to an ``(H, W, 3)`` uint8 RGB image."""
    x = image.astype(np.float32) / 255.0
    if rng.random() < config.blur_probability:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.5))
    x = x * _log_uniform(rng, config.colour, 3).astype(np.float32)
    mean = x.mean()
    x = (x - mean) * _log_uniform(rng, config.contrast) + mean + rng.uniform(-config.brightness, config.brightness)
    x = np.clip(x, 0.0, 1.0) ** _log_uniform(rng, config.gamma)
    if config.shadow_probability > 0 and rng.random() < config.shadow_probability:
        x = x * shadow(x.shape[:2], rng, config.shadow_strength)
    if rng.random() < config.grayscale_probability:
        x = _grey(x)
    x = x + rng.normal(0.0, rng.uniform(0.0, config.noise), x.shape).astype(np.float32)
    return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def augment_pair(views: list[np.ndarray], rng: np.random.Generator, config: PhotometricConfig) -> list[np.ndarray]:
    """The views of one pair, each through :func:`augment`, then all grey by chance.

    Both views turn grey with ``config.pair_grayscale_probability``; when it is 0 no random
    number is drawn, so the pairs of configs without it stay as they were.
    """
    views = [augment(view, rng, config) for view in views]
    if config.pair_grayscale_probability > 0 and rng.random() < config.pair_grayscale_probability:
        views = [(_grey(view.astype(np.float32)) + 0.5).astype(np.uint8) for view in views]
    return views
