"""Co-planarity of point pairs from depth (supplement, Sec. "Production of the indicator matrix").

For data without plane labels (MegaDepth, ScanNet, COLMAP depth maps) the homography loss needs
to know which anchor/candidate pairs lie on one plane. A pair (p, q) is co-planar when

1. the normals agree: ``1 - n_p . n_q < k1`` (the supplement prints ``1 - arccos(n_p . n_q)``,
   which cannot be meant: it would select normals 57 degrees apart; we read it as the cosine
   distance);
2. q's 3-D point is near p's plane: ``|n_p . (X_q - X_p)| < k2 * depth_p`` (the distance is
   taken relative to the anchor's depth so that the rule does not depend on the scene's scale);
3. the homography that p's plane induces between the views maps q to q's ground-truth match
   within ``k3`` pixels.

With k1 = 0.002, k2 = 0.02, k3 = 1 px as in the paper. Rendered scenes carry plane ids, which
give an exact check of this rule (see the tests).
"""

from __future__ import annotations

import numpy as np


def normals_from_points(points: np.ndarray) -> np.ndarray:
    """Unit normals ``(H, W, 3)`` of a point map ``(H, W, 3)`` from central differences.

    Normals point towards the camera (negative camera-z in the frame of ``points`` when those are
    camera coordinates); pixels without finite neighbours get NaN.
    """
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    normal = np.cross(dx, dy)
    length = np.linalg.norm(normal, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = normal / length
    normal[length[..., 0] == 0] = np.nan
    return normal


def coplanar_matrix(pixels_p: np.ndarray, points_p: np.ndarray, normals_p: np.ndarray, pixels_q: np.ndarray,
                    points_q: np.ndarray, normals_q: np.ndarray, targets_q: np.ndarray, K0: np.ndarray,
                    K1: np.ndarray, R: np.ndarray, t: np.ndarray, k1: float = 0.002, k2: float = 0.02,
                    k3: float = 1.0) -> np.ndarray:
    """``(P, Q)`` bool matrix of co-planar anchor/candidate pairs.

    Args:
        pixels_p ``(P, 2)``, points_p ``(P, 3)``, normals_p ``(P, 3)``: anchors in view 0 (pixels
            and view-0 camera coordinates).
        pixels_q ``(Q, 2)``, points_q ``(Q, 3)``, normals_q ``(Q, 3)``: candidates likewise.
        targets_q: ``(Q, 2)`` ground-truth view-1 pixels of the candidates.
        K0, K1, R, t: intrinsics and the relative pose view 0 -> view 1.
    """
    same_normal = 1.0 - np.abs(normals_p @ normals_q.T) < k1
    offsets = points_q[None] - points_p[:, None]  # (P, Q, 3)
    distance = np.abs(np.einsum("pqc,pc->pq", offsets, normals_p))
    near_plane = distance < k2 * points_p[:, 2:3]
    q_h = np.concatenate([pixels_q, np.ones((len(pixels_q), 1))], axis=1)
    # H_p for every anchor at once: K1 (R + t n^T / d) K0^-1 with d = n . X_p.
    d = np.einsum("pc,pc->p", normals_p, points_p)
    homographies = K1 @ (R[None] + t[None, :, None] * normals_p[:, None, :] / d[:, None, None]) @ np.linalg.inv(K0)
    mapped = np.einsum("pij,qj->pqi", homographies, q_h)
    with np.errstate(invalid="ignore", divide="ignore"):
        mapped = mapped[..., :2] / mapped[..., 2:]
    consistent = np.linalg.norm(mapped - targets_q[None], axis=-1) < k3
    return same_normal & near_plane & consistent
