"""Camera pose errors of a reconstruction against ground truth.

Two views of accuracy:

* absolute: per image the rotation error (degrees) after the one rotation that best aligns all
  camera orientations (the chordal mean), and the centre error (ground-truth units) after a
  similarity transform estimated robustly from the camera centres;
* relative (alignment-free, the protocol of SfM benchmarks): for every pair of ground-truth images,
  the larger of the relative-rotation error and the angle between the translation directions;
  pairs with an unregistered image count as failed (infinite error). Its AUC at 5/10/20 degrees
  is the pose AUC.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from ..metrics import angle_deg, auc, camera_centre, relative_pose, rotation_angle_deg

AUC_THRESHOLDS_DEG = (5.0, 10.0, 20.0)


def pose_auc(errors: np.ndarray, thresholds: tuple[float, ...] = AUC_THRESHOLDS_DEG) -> dict[str, float]:
    """Pose AUC in percent at 5/10/20 degrees (see :func:`pmatch_sfm.metrics.auc`)."""
    return auc(errors, thresholds)


@dataclass(frozen=True)
class PoseErrors:
    """Errors of a model against ground truth.

    Attributes:
        registered: ground-truth images the model registered / their number.
        rotation_deg: per registered image, after the best global rotation (``None`` if none is
            registered).
        centre: per registered image, after alignment (``None`` if the alignment failed, e.g.
            fewer than 3 registered images).
        relative_deg: per ground-truth image pair, ``max(rotation, translation angle)`` error.
    """

    registered: int
    total: int
    rotation_deg: dict[str, float] | None
    centre: dict[str, float] | None
    relative_deg: dict[tuple[str, str], float]

    def summary(self) -> dict[str, float | int | None]:
        """Registered count, medians and pose AUC, for a summary.json."""
        def median(values: dict | None) -> float | None:
            return float(np.median(list(values.values()))) if values else None
        return {"registered": self.registered, "total": self.total,
                "median_rotation_error_deg": median(self.rotation_deg),
                "median_centre_error": median(self.centre),
                "median_relative_error_deg": median(self.relative_deg),
                **pose_auc(np.array(list(self.relative_deg.values())))}


def model_poses(model: pycolmap.Reconstruction) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Name -> world-to-camera ``(R (3, 3), t (3,))`` of the registered images of ``model``."""
    out = {}
    for image in model.images.values():
        if image.has_pose:
            pose = image.cam_from_world()
            out[image.name] = (pose.rotation.matrix(), np.asarray(pose.translation))
    return out


def pose_errors(model: pycolmap.Reconstruction, truth: pycolmap.Reconstruction,
                max_centre_error: float | None = None) -> PoseErrors:
    """Compare ``model`` with ``truth`` (images matched by name).

    Args:
        model: the reconstruction to score.
        truth: the true cameras.
        max_centre_error: inlier threshold of the robust alignment in ground-truth units
            (default: 5% of the spread of the true camera centres).
    """
    est, gt = model_poses(model), model_poses(truth)
    common = sorted(set(est) & set(gt))
    relative = {}
    for a, b in itertools.combinations(sorted(gt), 2):
        if a in est and b in est:
            rel_est, t_est = relative_pose(*est[a], *est[b])
            rel_gt, t_gt = relative_pose(*gt[a], *gt[b])
            relative[(a, b)] = max(rotation_angle_deg(rel_est @ rel_gt.T), angle_deg(t_est, t_gt))
        else:
            relative[(a, b)] = float("inf")
    rotation = centre = None
    if common:
        # est = gt . A^T for a world rotation A: A^T is the chordal mean of gt_i^T est_i.
        u, _, vt = np.linalg.svd(sum(gt[n][0].T @ est[n][0] for n in common))
        world = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        rotation = {n: rotation_angle_deg(est[n][0] @ world.T @ gt[n][0].T) for n in common}
    if len(common) >= 3:
        centres = np.stack([camera_centre(*g) for g in gt.values()])
        spread = float(np.linalg.norm(centres - centres.mean(0), axis=1).mean())
        threshold = max_centre_error if max_centre_error is not None else 0.05 * max(spread, 1e-9)
        aligned = pycolmap.Reconstruction(model)
        sim3 = pycolmap.align_reconstructions_via_proj_centers(aligned, truth, threshold)
        if sim3 is not None:
            aligned.transform(sim3)
            est_aligned = model_poses(aligned)
            centre = {}
            for name in common:
                centre[name] = float(np.linalg.norm(camera_centre(*est_aligned[name]) - camera_centre(*gt[name])))
    return PoseErrors(len(common), len(gt), rotation, centre, relative)
