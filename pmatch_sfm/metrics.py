"""Accuracy metrics of matches against ground truth (pixel coordinates, COLMAP convention)."""

from __future__ import annotations

from collections.abc import Callable

import cv2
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


def auc(errors: np.ndarray, thresholds: tuple[float, ...]) -> dict[str, float]:
    """Area under the recall-versus-error curve up to each threshold, in percent, keyed ``"auc@T"``.

    The curve starts at (0, 0) and is integrated with the trapezoid rule, as LoFTR / DKM compute
    the homography and relative-pose AUC. Infinite or NaN errors are failures. A perfect method
    scores 100, one that always fails 0.
    """
    errors = np.sort(np.nan_to_num(np.asarray(errors, float), nan=np.inf))
    out = {}
    for threshold in thresholds:
        if len(errors) == 0:
            out[f"auc@{threshold:g}"] = 0.0
            continue
        x = np.concatenate([[0.0], errors])
        recall = np.arange(len(x)) / len(errors)
        last = int(np.searchsorted(x, threshold))
        xs = np.concatenate([x[:last], [threshold]])
        ys = np.concatenate([recall[:last], [recall[last - 1]]])
        area = np.sum((xs[1:] - xs[:-1]) * (ys[1:] + ys[:-1]) / 2)
        out[f"auc@{threshold:g}"] = float(100 * area / threshold)
    return out


def corner_error(true_homography: np.ndarray, estimate: np.ndarray | None, size_hw: tuple[int, int]) -> float:
    """Mean distance in image-1 pixels between image 0's corners mapped by both homographies.

    ``inf`` when there is no estimate (a failure).
    """
    if estimate is None:
        return float("inf")
    h, w = size_hw
    corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    return float(np.linalg.norm(apply_homography(true_homography, corners) - apply_homography(estimate, corners),
                                axis=1).mean())


def estimate_homography(keypoints0: np.ndarray, keypoints1: np.ndarray, threshold: float = 3.0) -> np.ndarray | None:
    """OpenCV RANSAC homography from matches (``None`` with fewer than 4 matches or on failure).

    The homography maps COLMAP pixels to COLMAP pixels (a shift of both by 0.5 changes nothing
    for RANSAC, so OpenCV's convention needs no correction here).
    """
    import cv2

    if len(keypoints0) < 4:
        return None
    homography, _ = cv2.findHomography(keypoints0.astype(np.float64), keypoints1.astype(np.float64), cv2.RANSAC,
                                       threshold, maxIters=10000, confidence=0.99999)
    return homography


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors in degrees (``inf`` if either is zero)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return float("inf")
    return float(np.rad2deg(np.arccos(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0))))


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle of a rotation matrix in degrees."""
    return float(np.rad2deg(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1.0, 1.0))))


def relative_pose_error(keypoints0: np.ndarray, keypoints1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                        R: np.ndarray, t: np.ndarray, threshold_px: float = 0.5) -> float:
    """``max(rotation error, translation-direction error)`` in degrees of the pose from matches.

    The essential matrix is estimated with OpenCV's RANSAC on calibrated coordinates (threshold
    ``threshold_px`` divided by the mean focal length, confidence 0.99999) and decomposed with the
    cheirality check; ``R, t`` is the true pose of camera 1 relative to camera 0
    (``x1 = R x0 + t``). The sign of ``t`` is not observable: the smaller angle to ``+-t`` counts.
    ``inf`` with fewer than 5 matches or when estimation fails.
    """
    import cv2

    if len(keypoints0) < 5:
        return float("inf")

    def calibrated(points: np.ndarray, k: np.ndarray) -> np.ndarray:
        # COLMAP pixels -> normalised camera coordinates (the principal point is in COLMAP pixels too).
        return (points - k[[0, 1], [2, 2]]) / k[[0, 1], [0, 1]]
    p0, p1 = calibrated(keypoints0.astype(np.float64), K0), calibrated(keypoints1.astype(np.float64), K1)
    focal = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    essential, mask = cv2.findEssentialMat(p0, p1, np.eye(3), cv2.RANSAC, 0.99999, threshold_px / focal)
    if essential is None:
        return float("inf")
    best_inliers, error = -1, float("inf")
    for candidate in essential.reshape(-1, 3, 3)[:10]:  # OpenCV may return several solutions
        # Keep the solution with the most points in front of both cameras (never look at the truth).
        inliers, rotation, translation, _ = cv2.recoverPose(candidate, p0, p1, np.eye(3), 1e9, mask=mask.copy())[:4]
        if inliers > best_inliers:
            t_error = angle_deg(translation.ravel(), t)
            best_inliers = inliers
            error = max(rotation_angle_deg(rotation @ R.T), min(t_error, 180.0 - t_error))
    return error


def epipolar_errors(keypoints0: np.ndarray, keypoints1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                    R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Sampson distance ``(N,)`` in pixels of matches to the true epipolar geometry.

    ``R, t`` is the true pose of camera 1 relative to camera 0 (``x1 = R x0 + t``); keypoints and
    the principal points of ``K0, K1`` are in COLMAP pixels. The Sampson distance is the first-order
    length of the smallest joint move of both keypoints that satisfies the epipolar constraint: a
    match moved ``d`` pixels off its epipolar line in one image, with equally scaled lines in both,
    measures ``d / sqrt(2)``. It sees no error along the epipolar lines.

    Raises:
        ValueError: ``t`` is zero (no baseline: no epipolar geometry).
    """
    if not np.any(np.ravel(t)):
        raise ValueError("the true translation is zero: without a baseline there are no epipolar lines")
    tx, ty, tz = np.ravel(t)
    cross = np.array([[0.0, -tz, ty], [tz, 0.0, -tx], [-ty, tx, 0.0]])
    fundamental = np.linalg.inv(K1).T @ cross @ R @ np.linalg.inv(K0)
    x0 = np.concatenate([keypoints0, np.ones_like(keypoints0[:, :1])], axis=1)
    x1 = np.concatenate([keypoints1, np.ones_like(keypoints1[:, :1])], axis=1)
    lines1, lines0 = x0 @ fundamental.T, x1 @ fundamental  # epipolar lines in image 1 and image 0
    residual = np.abs(np.sum(x1 * lines1, axis=1))
    norm = np.sqrt(np.sum(lines1[:, :2] ** 2, axis=1) + np.sum(lines0[:, :2] ** 2, axis=1))
    # Both lines vanish only for a match of the two epipoles, which fits any motion along t.
    return np.divide(residual, norm, out=np.zeros_like(residual), where=norm > 0)


def relative_pose(R0: np.ndarray, t0: np.ndarray, R1: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 1 relative to camera 0 (``x1 = R x0 + t``) from world-to-camera poses."""
    rotation = R1 @ R0.T
    return rotation, t1 - rotation @ t0


def camera_centre(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World position of a camera with world-to-camera pose ``(R, t)``."""
    return -R.T @ t


def values_at_pixels(values: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
    """``(N,)`` float64 entries of an ``(H, W)`` map at the pixels containing ``(N, 2)`` COLMAP keypoints.

    Pixel ``(r, c)`` spans ``[c, c + 1) x [r, r + 1)``; ``nan`` outside the map.
    """
    h, w = values.shape
    cols = np.floor(keypoints[:, 0]).astype(int)
    rows = np.floor(keypoints[:, 1]).astype(int)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    out = np.full(len(keypoints), np.nan)
    out[inside] = values[rows[inside], cols[inside]]
    return out


def disparity_errors(disparity: np.ndarray, keypoints0: np.ndarray,
                     keypoints1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-point errors of matches in a rectified stereo pair with left-image disparity.

    The true match of a left point ``(x, y)`` is ``(x - d, y)`` with ``d`` the disparity of the
    left pixel containing it (nearest pixel; non-finite disparities are invalid).

    Returns:
        ``errors (N,)`` in pixels and ``valid (N,)`` (points with a finite disparity inside the
        image); errors of invalid points are ``nan``.
    """
    d = values_at_pixels(disparity, keypoints0)
    valid = np.isfinite(d)
    target = np.stack([keypoints0[:, 0] - d, keypoints0[:, 1]], axis=1)
    errors = np.where(valid, np.linalg.norm(target - keypoints1, axis=1), np.nan)
    return errors, valid


def distance_to_edges(edge: np.ndarray, differs: Callable[[tuple, tuple], np.ndarray]) -> np.ndarray:
    """``(H, W)`` float32 distance in pixels from each pixel to the nearest edge.

    Edge pixels are those already set in the ``(H, W)`` bool ``edge``, and both pixels of every
    pair of 4-neighbours for which ``differs(ahead, behind)`` is true; ``ahead`` and ``behind``
    are index tuples selecting the two shifted views of an ``(H, W)`` map. A map without any
    edge gets distances larger than its diagonal.
    """
    edge = edge.copy()
    for axis in (0, 1):
        ahead = [slice(None)] * 2
        behind = [slice(None)] * 2
        ahead[axis], behind[axis] = slice(1, None), slice(None, -1)
        step = differs(tuple(ahead), tuple(behind))
        edge[tuple(ahead)] |= step
        edge[tuple(behind)] |= step
    if not edge.any():
        return np.full(edge.shape, float(np.hypot(*edge.shape) + 1), np.float32)
    return cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def distance_to_depth_edges(disparity: np.ndarray, jump: float = 2.0) -> np.ndarray:
    """``(H, W)`` float32 distance in pixels from each pixel to the nearest depth edge.

    A pixel is on a depth edge when its disparity and a 4-neighbour's differ by more than
    ``jump`` pixels, or when either has no finite disparity (occluded or unknown). A map without
    any edge gets distances larger than its diagonal.
    """
    if disparity.ndim != 2:
        raise ValueError(f"expected an (H, W) disparity map, got shape {disparity.shape}")

    def differs(ahead: tuple, behind: tuple) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return ~(np.abs(disparity[ahead] - disparity[behind]) <= jump)  # nan: an edge
    return distance_to_edges(~np.isfinite(disparity), differs)
