"""A synthetic two-view scene shared by the pose and epipolar tests."""

import numpy as np

K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])


def y_rotation(angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` about the camera's y axis."""
    a = np.deg2rad(angle_deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def project(points: np.ndarray, k: np.ndarray = K) -> np.ndarray:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
    p = points @ k.T
    return p[:, :2] / p[:, 2:]


def random_points(rng: np.random.Generator, count: int = 300) -> np.ndarray:
    """``count`` points 4-8 units in front of camera 0."""
    return rng.uniform([-2, -2, 4], [2, 2, 8], (count, 3))
