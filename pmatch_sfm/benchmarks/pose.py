"""The ``pose`` suite: relative pose from matches, on rendered pairs and on real data sets when given.

The essential matrix comes from OpenCV RANSAC for every method; the error is the larger of the
rotation and translation-direction errors, scored as AUC at 5/10/20 degrees (the
MegaDepth-1500 protocol), with the precision of the matches against the true epipolar geometry.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..images import load_image
from ..metrics import auc, epipolar_errors, relative_pose, relative_pose_error
from .config import BenchmarkConfig
from .data import benchmark_photos
from .methods import Method, timed_match
from .report import rounded_mean

PosePair = tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(image0, image1, K0, K1, R, t)``: two images (arrays, or paths read by a loader), their
intrinsics and the true relative pose from camera 0 to camera 1."""
QUICK_PAIRS, QUICK_DATASET_PAIRS = 6, 20


def pose_rows(methods: dict[str, Method], pairs: Sequence[PosePair],
              load: Callable[[Any], np.ndarray] = lambda image: image) -> list[dict]:
    """Pose AUC@5/10/20 of every method over ``pairs``, and the precision of its matches.

    The precision is against the true epipolar geometry (Sampson distance,
    :func:`pmatch_sfm.metrics.epipolar_errors`): the mean over pairs of the share within 1 px (a
    pair without matches counts 0) and the median over pairs with matches of their median distance.
    ``load`` turns a pair's image entry into an RGB array (identity for arrays, a reader for paths).
    """
    rows = []
    for name, method in methods.items():
        errors, seconds, within_1px, medians = [], [], [], []
        for image0, image1, k0, k1, rotation, translation in pairs:
            out = timed_match(method, load(image0), load(image1))
            if out is None or not len(out.keypoints0):
                errors.append(np.inf)
                within_1px.append(0.0)
                continue
            errors.append(relative_pose_error(out.keypoints0, out.keypoints1, k0, k1, rotation, translation))
            seconds.append(out.seconds)
            distances = epipolar_errors(out.keypoints0, out.keypoints1, k0, k1, rotation, translation)
            within_1px.append(100 * float(np.mean(distances <= 1.0)))
            medians.append(float(np.median(distances)))
        rows.append({"method": name, "pairs": len(pairs), **auc(np.array(errors), (5.0, 10.0, 20.0)),
                     "failures": int(np.isinf(errors).sum()), "sampson_@1px": rounded_mean(within_1px),
                     "sampson_median_px": round(float(np.median(medians)), 3) if medians else None,
                     "seconds_per_pair": rounded_mean(seconds)})
    return rows


def rendered_pose_pairs(count: int) -> list[PosePair]:
    """``count`` fixed rendered-scene pairs, 480x640, at least 20% co-visible.

    The scenes are textured with the benchmark photos; the first pairs of any count are the same.
    """
    from ..synthetic.rendering import correspondence, render, sample_cameras, sample_scene

    photos = benchmark_photos()
    pairs = []
    rng = np.random.default_rng(2024)
    while len(pairs) < count:
        scene = sample_scene(photos, rng)
        cam0, cam1 = sample_cameras(rng, scene, (480, 640), max_angle_deg=40)
        view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
        if correspondence(view0, view1)[1].mean() >= 0.2:
            pairs.append((view0.image, view1.image, cam0.K, cam1.K, *relative_pose(cam0.R, cam0.t, cam1.R, cam1.t)))
    return pairs


def suite_pose(methods: dict[str, Method], quick: bool, pairs: int = 40) -> list[dict]:
    """Relative pose AUC on ``pairs`` rendered-scene pairs with true cameras (:data:`QUICK_PAIRS` if ``quick``)."""
    return pose_rows(methods, rendered_pose_pairs(QUICK_PAIRS if quick else pairs))


def dataset_pose_pairs(config: BenchmarkConfig) -> dict[str, list[PosePair]]:
    """The pairs of the real data sets ``config`` names (``megadepth``, ``scannet``), images as paths."""
    from ..training.datasets import megadepth_pose_pairs, scannet_pose_pairs

    datasets = {}
    if config.megadepth:
        root, *infos = config.megadepth
        datasets["megadepth"] = megadepth_pose_pairs(Path(root), [Path(info) for info in infos])
    if config.scannet:
        datasets["scannet"] = scannet_pose_pairs(*(Path(part) for part in config.scannet))
    return datasets


def suite_dataset_pose(methods: dict[str, Method], pairs: list[PosePair], quick: bool) -> list[dict]:
    """Pose AUC on a real data set's pairs (MegaDepth-1500 / ScanNet-1500 protocol), images read from disk.

    Only the first :data:`QUICK_DATASET_PAIRS` if ``quick``.
    """
    return pose_rows(methods, pairs[:QUICK_DATASET_PAIRS] if quick else pairs, load_image)
