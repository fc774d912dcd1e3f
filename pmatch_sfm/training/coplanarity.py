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

The homography loss takes co-planarity as per-pixel plane ids (pixels sharing an id >= 0 are
co-planar), the form rendered scenes give exactly. :func:`plane_segments` turns the pairwise rule
into such ids for depth data: seeds drawn from the pixels not yet assigned each claim every
unassigned pixel that is co-planar with them by the rule above.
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
        pixels_p: ``(P, 2)`` view-0 pixels of the anchors.
        points_p: ``(P, 3)`` the anchors' view-0 camera coordinates.
        normals_p: ``(P, 3)`` the anchors' unit normals.
        pixels_q: ``(Q, 2)`` view-0 pixels of the candidates.
        points_q: ``(Q, 3)`` the candidates' view-0 camera coordinates.
        normals_q: ``(Q, 3)`` the candidates' unit normals.
        targets_q: ``(Q, 2)`` ground-truth view-1 pixels of the candidates.
        K0: ``(3, 3)`` intrinsics of view 0.
        K1: ``(3, 3)`` intrinsics of view 1.
        R: ``(3, 3)`` rotation of the relative pose view 0 -> view 1.
        t: ``(3,)`` translation of that pose.
        k1: criterion 1, the largest cosine distance of the normals.
        k2: criterion 2, the largest distance to the anchor's plane, relative to its depth.
        k3: criterion 3, the largest transfer error in view-1 pixels.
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


def _smooth_normals(normals: np.ndarray, k1: float) -> np.ndarray:
    """``(H, W)`` bool: the normal agrees within ``k1`` (cosine distance) with all 8 neighbours'."""
    h, w = normals.shape[:2]
    padded = np.pad(normals, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    smooth = np.isfinite(normals).all(-1)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            neighbour = padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            with np.errstate(invalid="ignore"):
                smooth &= 1.0 - np.abs((normals * neighbour).sum(-1)) < k1  # NaN compares False
    return smooth


def plane_segments(points: np.ndarray, targets: np.ndarray, valid: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                   R: np.ndarray, t: np.ndarray, attempts: int = 48, min_pixels: int = 64, seed: int = 0,
                   k1: float = 0.002, k2: float = 0.02, k3: float = 1.0) -> np.ndarray:
    """Planar segments of view 0 from its depth, as plane ids ``(H, W)`` int64 (-1: on no segment).

    Up to ``attempts`` times, a seed pixel is drawn among the valid, still unassigned pixels whose
    normal agrees (criterion 1) with those of all 8 neighbours (so never at a crease or a depth
    edge, where finite-difference normals mix two surfaces); the unassigned pixels co-planar with
    it (:func:`coplanar_matrix`) form a new segment if they are at least ``min_pixels``.
    Deterministic for a given ``seed``.

    Args:
        points: ``(H, W, 3)`` view-0 camera coordinates of the pixel centres (NaN where unknown).
        targets: ``(H, W, 2)`` ground-truth view-1 pixels of view 0's pixel centres.
        valid: ``(H, W)`` bool, pixels whose ``targets`` are known (co-visible).
        K0: ``(3, 3)`` intrinsics of view 0.
        K1: ``(3, 3)`` intrinsics of view 1.
        R: ``(3, 3)`` rotation of the relative pose view 0 -> view 1 (``x1 = R x0 + t``).
        t: ``(3,)`` translation of that pose.
        attempts: how many seed pixels are drawn at most.
        min_pixels: the smallest segment kept.
        seed: seed of the draws.
        k1: criterion 1 of :func:`coplanar_matrix`.
        k2: criterion 2 of :func:`coplanar_matrix`.
        k3: criterion 3 of :func:`coplanar_matrix`.
    """
    h, w = valid.shape
    normals = normals_from_points(points)
    rows, cols = np.nonzero(valid & np.isfinite(normals).all(-1) & np.isfinite(points).all(-1))
    pixels = np.stack([cols + 0.5, rows + 0.5], 1)
    flat_points, flat_normals, flat_targets = points[rows, cols], normals[rows, cols], targets[rows, cols]
    labels = np.full(len(rows), -1, np.int64)
    untried = _smooth_normals(normals, k1)[rows, cols]
    rng = np.random.default_rng(seed)
    segments = 0
    for _ in range(attempts):
        pool = np.nonzero((labels < 0) & untried)[0]
        if len(pool) < min_pixels:
            break
        anchor = pool[rng.integers(len(pool))]
        untried[anchor] = False
        free = np.nonzero(labels < 0)[0]
        member = coplanar_matrix(pixels[anchor:anchor + 1], flat_points[anchor:anchor + 1],
                                 flat_normals[anchor:anchor + 1], pixels[free], flat_points[free], flat_normals[free],
                                 flat_targets[free], K0, K1, R, t, k1, k2, k3)[0]
        if member.sum() >= min_pixels:
            labels[free[member]] = segments
            segments += 1
    ids = np.full((h, w), -1, np.int64)
    ids[rows, cols] = labels
    return ids
