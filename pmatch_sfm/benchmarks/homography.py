"""The ``homography`` suite: HPatches-like pairs generated from photos with fixed seeds.

Strong perspective, up to 2.5x scale change, illumination change and blur in every pair; the
corner error of an OpenCV RANSAC homography, as AUC at 3/5/10 px (the LoFTR/DKM protocol).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..metrics import auc, corner_error, estimate_homography
from ..synthetic.homography_pairs import HomographyConfig, sample_pair_and_homography
from ..synthetic.photometric import PhotometricConfig
from .data import benchmark_photos, folder_photos
from .methods import Method, timed_match
from .report import rounded_mean

PAIRS, QUICK_PAIRS = 30, 6


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    """A ``(3, H, W)`` float image in [0, 1] as ``(H, W, 3)`` uint8."""
    return (image.permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)


def suite_homography(methods: dict[str, Method], quick: bool, photo_dir: Path | None = None) -> list[dict]:
    """Corner-error AUC of every method on :data:`PAIRS` generated pairs (:data:`QUICK_PAIRS` if ``quick``).

    The pairs come from the photos of ``photo_dir``, else from the benchmark photos.
    """
    photos = folder_photos(photo_dir) if photo_dir else benchmark_photos()
    # Strong perspective and scale change, illumination change and blur in every pair.
    config = HomographyConfig(image_size=(480, 640), perspective=0.2, max_scale_ratio=2.5)
    photometric = PhotometricConfig(brightness=0.25, contrast=1.6, gamma=1.6, blur_probability=0.5)
    count = QUICK_PAIRS if quick else PAIRS
    pairs = [sample_pair_and_homography(photos[i % len(photos)], np.random.default_rng(1000 + i), config, photometric)
             for i in range(count)]
    rows = []
    for name, method in methods.items():
        errors, seconds = [], []
        for sample, homography in pairs:
            image0, image1 = (_to_uint8(sample[k]) for k in ("image0", "image1"))
            out = timed_match(method, image0, image1)
            if out is None:
                errors.append(np.inf)
                continue
            errors.append(corner_error(homography, estimate_homography(out.keypoints0, out.keypoints1),
                                       image0.shape[:2]))
            seconds.append(out.seconds)
        rows.append({"method": name, "pairs": count, **auc(np.array(errors), (3.0, 5.0, 10.0)),
                     "failures": int(np.isinf(errors).sum()), "seconds_per_pair": rounded_mean(seconds)})
    return rows
