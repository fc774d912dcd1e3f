"""Shared fixtures: small deterministic models and synthetic images."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pmatch_sfm import PMatch


@pytest.fixture(scope="session")
def small_model() -> PMatch:
    """A randomly initialised ``small`` PMatch in eval mode (seeded)."""
    torch.manual_seed(0)
    return PMatch.from_preset("small").eval()


def textured_image(height: int, width: int, seed: int = 0) -> np.ndarray:
    """Smooth random RGB texture ``(H, W, 3)`` uint8."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((height // 8 + 2, width // 8 + 2, 3))
    up = np.kron(coarse, np.ones((8, 8, 1)))[:height, :width]
    return (up * 255).astype(np.uint8)


@pytest.fixture
def image_pair() -> tuple[np.ndarray, np.ndarray]:
    return textured_image(96, 128, seed=1), textured_image(80, 120, seed=2)


def write_rig_model(folder: Path, *, text: bool = False) -> Path:
    """Write a small COLMAP model into ``folder``: every kind of record the model files hold.

    A rig of a PINHOLE and an OPENCV camera (the second with a pose in the rig), two frames of
    both cameras, four images (the last without 2-D points) and 30 points seen in three images.
    """
    import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
    import pycolmap

    rng = np.random.default_rng(0)
    model = pycolmap.Reconstruction()
    cameras = [pycolmap.Camera(camera_id=1, model="PINHOLE", width=64, height=48, params=[50, 50, 32, 24]),
               pycolmap.Camera(camera_id=2, model="OPENCV", width=64, height=48,
                               params=[50, 50, 32, 24, 0.01, 0, 0, 0])]
    for camera in cameras:
        model.add_camera(camera)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(cameras[0].sensor_id)
    rig.add_sensor(cameras[1].sensor_id, pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([0.1, 0, 0])))
    model.add_rig(rig)
    for frame_id in (1, 2):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([0.2 * frame_id, 0, 0]))
        frame = pycolmap.Frame(frame_id=frame_id, rig_id=1, rig_from_world=pose)
        image_ids = {camera.camera_id: 2 * (frame_id - 1) + camera.camera_id for camera in cameras}
        for camera_id, image_id in image_ids.items():
            frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id), image_id))
        model.add_frame(frame)
        for camera_id, image_id in image_ids.items():
            image = pycolmap.Image(name=f"image{image_id}.jpg", camera_id=camera_id, image_id=image_id,
                                   frame_id=frame_id)
            count = 0 if image_id == 4 else 30
            image.points2D = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in rng.uniform(0, 40, (count, 2))])
            model.add_image(image)
    for index in range(30):
        track = pycolmap.Track()
        for image_id in (1, 2, 3):
            track.add_element(image_id, index)
        model.add_point3D(rng.normal(size=3) + [0, 0, 5], track, np.array([1, 2, 3], np.uint8))
    folder.mkdir(parents=True, exist_ok=True)
    (model.write_text if text else model.write)(str(folder))
    return folder
