"""Synthetic SfM scenes with exact ground truth, rendered like the training scenes.

A scene is a set of textured surfaces (:mod:`pmatch_sfm.synthetic.rendering`) seen by
cameras on an arc around it. Written to disk it is a folder of images plus the ground-truth
cameras as a COLMAP model (``PINHOLE`` cameras, world-to-camera poses, no points), which is what
:func:`pmatch_sfm.sfm.evaluate.pose_errors` compares a reconstruction with.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from .rendering import Camera, Scene, View, correspondence, look_at, project, render


def orbit_cameras(count: int, size: tuple[int, int], *, target: tuple[float, float, float] = (0.0, 0.0, 1.0),
                  distance: float = 7.0, elevation_deg: float = 25.0, elevation_wobble_deg: float = 0.0,
                  arc_deg: float = 60.0, focal_factor: float = 1.0) -> list[Camera]:
    """``count`` cameras evenly spread over a horizontal arc of ``arc_deg`` around ``target``.

    The arc is centred on the -z side of the target (where :func:`sample_scene`'s ``boxes`` scene
    is open), at ``elevation_deg`` above the horizon, plus and minus ``elevation_wobble_deg`` in
    turn (cameras all at one height are close to a critical configuration for self-calibration);
    all look at ``target``; the focal length is ``focal_factor`` times the image width.
    """
    if count < 2:
        raise ValueError(f"an SfM scene needs at least 2 cameras, got {count}")
    h, w = size
    k = np.array([[focal_factor * w, 0, w / 2], [0, focal_factor * w, h / 2], [0, 0, 1.0]])
    centre_target = np.asarray(target, float)
    cameras = []
    for index, azimuth in enumerate(np.deg2rad(np.linspace(-arc_deg / 2, arc_deg / 2, count))):
        elevation = np.deg2rad(elevation_deg + elevation_wobble_deg * (-1) ** index)
        direction = np.array([np.sin(azimuth) * np.cos(elevation), np.sin(elevation),
                              -np.cos(azimuth) * np.cos(elevation)])
        rot, t = look_at(centre_target + distance * direction, centre_target)
        cameras.append(Camera(k, rot, t, size))
    return cameras


def render_views(scene: Scene, cameras: list[Camera]) -> list[View]:
    """Render every camera (image, depth, plane ids and world points per pixel)."""
    return [render(scene.surfaces, camera) for camera in cameras]


def ground_truth_model(cameras: list[Camera], names: list[str],
                       points2d: list[list[np.ndarray]] | None = None) -> pycolmap.Reconstruction:
    """A COLMAP model of the true cameras: one ``PINHOLE`` camera and one posed image per view.

    Image ``i`` gets the keypoints ``points2d[i]`` when given (no 3-D points).
    """
    if len(cameras) != len(names):
        raise ValueError(f"{len(cameras)} cameras but {len(names)} names")
    model = pycolmap.Reconstruction()
    for index, (camera, name) in enumerate(zip(cameras, names, strict=True), start=1):
        h, w = camera.size
        k = camera.K
        model.add_camera_with_trivial_rig(pycolmap.Camera(
            camera_id=index, model="PINHOLE", width=w, height=h, params=[k[0, 0], k[1, 1], k[0, 2], k[1, 2]]))
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(camera.R), camera.t)
        image = pycolmap.Image(name=name, camera_id=index, image_id=index)
        if points2d is not None:
            keypoints = [pycolmap.Point2D(np.asarray(xy, float)) for xy in points2d[index - 1]]
            image.points2D = pycolmap.Point2DList(keypoints)
        model.add_image_with_trivial_frame(image, pose)
    return model


def with_exif(jpeg: bytes, *, focal_35mm: int | None = None, orientation: int | None = None) -> bytes:
    """A JPEG file's bytes with an EXIF segment holding ``FocalLengthIn35mmFilm`` and/or ``Orientation``.

    COLMAP turns the 35 mm focal length into pixels as ``f35 / 43.27 * image diagonal`` (43.27 mm
    is the diagonal of a 36 x 24 mm frame).
    """
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG file (no start-of-image marker)")

    def ifd(entries: list[tuple[int, int, int]]) -> bytes:  # (tag, TIFF type 3=SHORT/4=LONG, value)
        out = struct.pack(">H", len(entries))
        for tag, kind, value in sorted(entries):
            packed = struct.pack(">HH", value, 0) if kind == 3 else struct.pack(">I", value)
            out += struct.pack(">HHI", tag, kind, 1) + packed
        return out + struct.pack(">I", 0)
    first = [(0x0112, 3, orientation)] if orientation is not None else []
    exif = [(0xA405, 3, focal_35mm)] if focal_35mm is not None else []
    exif_offset = 8 + 2 + 12 * (len(first) + 1) + 4  # TIFF header, then IFD0 with the Exif pointer
    tiff = b"MM\x00\x2a" + struct.pack(">I", 8) + ifd(first + [(0x8769, 4, exif_offset)]) + ifd(exif)
    payload = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


def focal_35mm(camera: Camera) -> int:
    """The camera's focal length as EXIF ``FocalLengthIn35mmFilm`` (rounded to whole millimetres)."""
    h, w = camera.size
    return max(1, round(camera.K[0, 0] / np.hypot(w, h) * np.hypot(36.0, 24.0)))


def model_with_points(views: list[View], names: list[str], per_view: int, rng: np.random.Generator,
                      depth_tolerance: float = 0.01) -> pycolmap.Reconstruction:
    """The ground-truth model of ``views`` with exact 3-D points and their observations.

    ``per_view`` random surface points are taken from each view's pixel centres; each is observed
    in every view where it projects inside the image onto the same depth (within
    ``depth_tolerance``, relative) and kept when seen at least twice. Observations are the exact
    projections, so the model has zero reprojection error.
    """
    xyz, tracks = [], []
    points2d: list[list[np.ndarray]] = [[] for _ in views]
    for view in views:
        rows, cols = np.nonzero(np.isfinite(view.depth))
        pick = rng.choice(rows.size, size=min(per_view, rows.size), replace=False)
        for point in view.points[rows[pick], cols[pick]]:
            seen = []
            for index, other in enumerate(views):
                pixel, z = project(other.camera, point)
                h, w = other.camera.size
                if not (z > 0 and 0 <= pixel[0] < w and 0 <= pixel[1] < h):
                    continue
                if abs(other.depth[int(pixel[1]), int(pixel[0])] - z) < depth_tolerance * z:
                    seen.append((index, pixel))
            if len(seen) >= 2:
                xyz.append(point)
                tracks.append([(index, len(points2d[index])) for index, _ in seen])
                for index, pixel in seen:
                    points2d[index].append(pixel)
    model = ground_truth_model([v.camera for v in views], names, points2d)
    for point, track in zip(xyz, tracks, strict=True):
        elements = pycolmap.Track()
        for image_index, point2d_index in track:
            elements.add_element(image_index + 1, point2d_index)
        model.add_point3D(point, elements, np.array([128, 128, 128], np.uint8))
    return model


def write_scene(views: list[View], output: Path, *, prefix: str = "view") -> tuple[Path, Path]:
    """Write ``output/images/<prefix>_NN.jpg`` and the ground-truth model ``output/ground_truth``.

    The JPEGs carry the focal length in EXIF, as a camera's photos would, so COLMAP starts from
    a prior focal length (rounded: a few percent off, like real EXIF).

    Returns:
        ``(image_dir, ground_truth_dir)``.
    """
    image_dir, truth_dir = output / "images", output / "ground_truth"
    image_dir.mkdir(parents=True, exist_ok=True)
    truth_dir.mkdir(parents=True, exist_ok=True)
    names = [f"{prefix}_{index:02d}.jpg" for index in range(len(views))]
    for name, view in zip(names, views, strict=True):
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(view.image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not ok:
            raise OSError(f"could not encode {name}")
        (image_dir / name).write_bytes(with_exif(jpeg.tobytes(), focal_35mm=focal_35mm(view.camera)))
    ground_truth_model([view.camera for view in views], names).write_text(str(truth_dir))
    return image_dir, truth_dir


def oracle_matches(source: View, target: View, num: int, rng: np.random.Generator, *, noise_px: float = 0.3,
                   outlier_fraction: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a perfect dense matcher would sample: co-visible pixels and their true matches.

    ``num`` random co-visible pixel centres of ``source``, their exact positions in ``target``
    (through the per-pixel planes), independent Gaussian noise of ``noise_px`` on both sides (so
    the positions are continuous, as a dense matcher's), and a fraction of the matches replaced
    by uniform random outliers.

    Returns:
        ``keypoints0 (N, 2)``, ``keypoints1 (N, 2)`` float32 in COLMAP pixels, ``scores (N,)``
        (1 for inliers, 0.5 for outliers), with ``N <= num``, and ``affine (N, 2, 2)`` float32:
        the true warp's local affine map at each source pixel (as :class:`.PairMatches` holds).
    """
    pixels, covisible = correspondence(source, target)
    rows, cols = np.nonzero(covisible)
    if rows.size == 0:
        empty = np.zeros((0, 2), np.float32)
        return empty, empty, np.zeros(0, np.float32), np.zeros((0, 2, 2), np.float32)
    pick = rng.choice(rows.size, size=min(num, rows.size), replace=False)
    rows, cols = rows[pick], cols[pick]
    kpts0 = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)
    kpts1 = pixels[rows, cols].astype(np.float64)
    affine = _warp_jacobian(pixels, source.surface, rows, cols)
    kpts0 += rng.normal(0, noise_px, kpts0.shape)
    kpts1 += rng.normal(0, noise_px, kpts1.shape)
    scores = np.ones(len(kpts0), np.float32)
    outliers = rng.random(len(kpts0)) < outlier_fraction
    h, w = target.camera.size
    kpts1[outliers] = rng.uniform([0, 0], [w, h], (int(outliers.sum()), 2))
    scores[outliers] = 0.5
    return kpts0.astype(np.float32), kpts1.astype(np.float32), scores, affine.astype(np.float32)


def _warp_jacobian(pixels: np.ndarray, plane: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``(N, 2, 2)`` derivatives of the per-pixel warp ``pixels (H, W, 2)`` at ``(rows, cols)``.

    One-pixel differences: forward where that neighbour is on the same plane, else backward, so
    that no difference spans a depth edge unless the pixel is a one-pixel sliver of its plane.
    """
    h, w = plane.shape
    jacobian = np.zeros((len(rows), 2, 2))
    for axis, (d_row, d_col) in enumerate(((0, 1), (1, 0))):  # x step, then y step
        ahead_r, ahead_c = np.minimum(rows + d_row, h - 1), np.minimum(cols + d_col, w - 1)
        behind_r, behind_c = np.maximum(rows - d_row, 0), np.maximum(cols - d_col, 0)
        forward = (plane[ahead_r, ahead_c] == plane[rows, cols]) & ((ahead_r != rows) | (ahead_c != cols))
        near_r, near_c = np.where(forward, ahead_r, rows), np.where(forward, ahead_c, cols)
        far_r, far_c = np.where(forward, rows, behind_r), np.where(forward, cols, behind_c)
        jacobian[:, :, axis] = pixels[near_r, near_c] - pixels[far_r, far_c]
    return jacobian
