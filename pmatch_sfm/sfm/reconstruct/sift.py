"""COLMAP's SIFT through the same stages: the baseline ``--matcher sift`` runs."""

from __future__ import annotations

from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import pycolmap

from ..database import camera_batches, reader_options, two_view_options
from ..image_set import CameraConfig, ImageSet
from .config import ReconstructConfig


def sift_database(database: Path, images: ImageSet, camera: CameraConfig, pairs_path: Path,
                   config: ReconstructConfig) -> None:
    """COLMAP SIFT extraction and matching of the same pairs, verified with the same RANSAC."""
    if database.exists():
        database.unlink()
    for mode, names in camera_batches(images, camera):
        pycolmap.extract_features(str(database), str(images.root), names, mode, reader_options(camera),
                                  device=pycolmap.Device.cpu)
    pairing_options = pycolmap.ImportedPairingOptions()
    pairing_options.match_list_path = pairs_path
    geometry = two_view_options(config.ransac_max_error, config.min_inliers)
    pycolmap.match_image_pairs(str(database), pairing_options=pairing_options, verification_options=geometry,
                               device=pycolmap.Device.cpu)
