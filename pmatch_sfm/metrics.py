"""Accuracy metrics of matches against ground truth (pixel coordinates, COLMAP convention)."""

from __future__ import annotations

import numpy as np


def apply_homography(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map ``(N, 2)`` points through a ``3 x 3`` homography."""
    ph = np.concatenate([points, np.ones_like(points[:, :1])], axis=1) @ np.asarray(homography).T
    return ph[:, :2] / ph[:, 2:]


def homography_errors(homography: np.ndarray, keypoints0: np.ndarray, keypoints1: np.ndarray) -> np.ndarray:
    """End-point error ``(N,)`` in image-1 pixels of matches under a ground-truth homography."""
    return np.linalg.norm(apply_homography(homography, keypoints0) - keypoints1, axis=1)


def precision_at(errors: np.ndarray, thresholds: tuple[float, ...] = (1.0, 3.0, 5.0)) -> dict[str, float]:
    """Percentage of errors at or below each threshold, keyed ``"@1px"`` etc. (0 when empty)."""
    if errors.size == 0:
        return {f"@{t:g}px": 0.0 for t in thresholds}
    return {f"@{t:g}px": float(100.0 * np.mean(errors <= t)) for t in thresholds}
