"""Writing merged matches into a COLMAP database and verifying them with pycolmap.

Cameras, rigs, frames and images come from pycolmap's image reader (EXIF focal lengths set
``has_prior_focal_length``); keypoints are in COLMAP pixels (top-left pixel centre at
(0.5, 0.5)); two-view geometries come from pycolmap's RANSAC verification, never from
placeholders (pycolmap 4.2.1 silently skips geometries written without a configuration).
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from .image_set import CameraConfig, ImageSet
from .tracks import MergedMatches

logger = logging.getLogger(__name__)

_CAMERA_MODES = {"auto": pycolmap.CameraMode.AUTO, "single": pycolmap.CameraMode.SINGLE,
                 "per-folder": pycolmap.CameraMode.PER_FOLDER, "per-image": pycolmap.CameraMode.PER_IMAGE}


def camera_mode(camera: CameraConfig) -> pycolmap.CameraMode:
    """The pycolmap camera mode for ``camera.mode``."""
    return _CAMERA_MODES[camera.mode]


def reader_options(camera: CameraConfig) -> pycolmap.ImageReaderOptions:
    """The pycolmap image reader options for ``camera`` (whose model and parameters it checked when built)."""
    options = pycolmap.ImageReaderOptions()
    options.camera_model = camera.model
    if camera.params:
        options.camera_params = camera.params
    return options


def camera_batches(images: ImageSet, camera: CameraConfig) -> list[tuple[pycolmap.CameraMode, list[str]]]:
    """How to import ``images``: ``(camera mode, names)`` batches, one camera per ``SINGLE`` batch.

    For ``auto``, images that pycolmap's reader initialises identically (same size, same EXIF
    or default focal length) are taken to be one camera and share its intrinsics: COLMAP's own
    ``AUTO`` gives every image its own camera, whose focal length mapping then refines from the
    matches alone, which diverged for PMatch's matches on rendered scenes (model card). Other
    modes are one batch with pycolmap's mode. ``auto`` reads every image once more (into a
    temporary database) to see how the reader initialises it.
    """
    if camera.mode != "auto":
        return [(camera_mode(camera), list(images.names))]
    groups: dict[tuple, list[str]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        probe = Path(scratch) / "probe.db"
        pycolmap.Database.open(str(probe)).close()
        pycolmap.import_images(str(probe), str(images.root), pycolmap.CameraMode.PER_IMAGE, images.names,
                               reader_options(camera))
        with pycolmap.Database.open(str(probe)) as db:
            cameras = {c.camera_id: c for c in db.read_all_cameras()}
            for image in db.read_all_images():
                intrinsics = cameras[image.camera_id]
                key = (intrinsics.width, intrinsics.height, intrinsics.has_prior_focal_length,
                       tuple(np.round(intrinsics.params, 6)))
                groups.setdefault(key, []).append(image.name)
    order = {name: index for index, name in enumerate(images.names)}
    batches = sorted((sorted(names, key=order.__getitem__) for names in groups.values()), key=lambda b: order[b[0]])
    return [(pycolmap.CameraMode.SINGLE, names) for names in batches]


def import_image_set(database: Path, images: ImageSet, camera: CameraConfig) -> dict[str, int]:
    """Create ``database`` with the cameras and images of ``images``; returns name -> image id.

    Raises ``ValueError`` if COLMAP reads an image at another size than OpenCV did (which would
    put every keypoint in the wrong place).
    """
    if database.exists():
        database.unlink()
    database.parent.mkdir(parents=True, exist_ok=True)
    pycolmap.Database.open(str(database)).close()
    for mode, names in camera_batches(images, camera):
        pycolmap.import_images(str(database), str(images.root), mode, names, reader_options(camera))
    with pycolmap.Database.open(str(database)) as db:
        ids, cameras = {}, {c.camera_id: c for c in db.read_all_cameras()}
        for image in db.read_all_images():
            ids[image.name] = image.image_id
            cam = cameras[image.camera_id]
            if (cam.height, cam.width) != images.sizes[image.name]:
                raise ValueError(f"{image.name}: COLMAP reads it as {cam.width}x{cam.height} but it decodes as "
                                 f"{images.sizes[image.name][1]}x{images.sizes[image.name][0]}; re-save the image "
                                 "without EXIF orientation")
    missing = sorted(set(images.names) - set(ids))
    if missing:
        raise ValueError(f"COLMAP could not import {len(missing)} images, e.g. {missing[0]}")
    return ids


def write_matches(database: Path, ids: dict[str, int], merged: MergedMatches) -> None:
    """Write every image's keypoints (empty for images without any) and every pair's matches."""
    with pycolmap.Database.open(str(database)) as db:
        for name, image_id in ids.items():
            points = merged.keypoints.get(name, np.zeros((0, 2), np.float32))
            db.write_keypoints(image_id, np.ascontiguousarray(points, np.float32))
        for (name0, name1), matches in merged.matches.items():
            db.write_matches(ids[name0], ids[name1], np.ascontiguousarray(matches, np.uint32))


def two_view_options(max_error: float, min_inliers: int) -> pycolmap.TwoViewGeometryOptions:
    """The pycolmap verification options: RANSAC inlier threshold (px) and minimum inlier count."""
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_error = max_error
    options.min_num_inliers = min_inliers
    return options


def verify(database: Path, *, max_error: float = 4.0, min_inliers: int = 15, num_threads: int = -1) -> int:
    """Geometric verification (RANSAC on E, F and H) of every matched pair; returns the verified count.

    Args:
        database: the COLMAP database with keypoints and matches.
        max_error: RANSAC inlier threshold in pixels.
        min_inliers: pairs with fewer inliers are not used by mapping.
        num_threads: threads of the verification (-1: all cores).
    """
    geometry = two_view_options(max_error, min_inliers)
    verifier = pycolmap.GeometricVerifierOptions()
    verifier.num_threads = num_threads
    pycolmap.geometric_verification(str(database), verifier_options=verifier, two_view_geometry_options=geometry)
    with pycolmap.Database.open(str(database)) as db:
        return db.num_verified_image_pairs()
