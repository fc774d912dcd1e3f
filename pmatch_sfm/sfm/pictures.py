"""Pictures of a reconstruction: keypoints coloured by track length, and a view from above."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pycolmap

from ..images import load_image
from ..visualize import colormap

MAX_TRACK_COLOUR = 8
"""Track length shown in the warmest colour (longer tracks saturate)."""


def track_length_picture(model: pycolmap.Reconstruction, image_root: Path, image_id: int) -> np.ndarray:
    """The image with its triangulated keypoints coloured by the length of their tracks.

    Colours run from blue (2 views) to red (``MAX_TRACK_COLOUR`` views or more).
    """
    image = model.image(image_id)
    canvas = load_image(image_root / image.name, max_pixels=None).copy()  # its size was checked when it was read
    if canvas.dtype != np.uint8:
        canvas = (canvas / 257).astype(np.uint8)
    for point in image.points2D:
        if point.has_point3D():
            length = model.point3D(point.point3D_id).track.length()
            colour = colormap(np.array([(length - 2) / (MAX_TRACK_COLOUR - 2)]))[0]
            centre = tuple(int(round(v)) for v in np.asarray(point.xy) - 0.5)
            cv2.circle(canvas, centre, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
    return canvas


def top_view_picture(model: pycolmap.Reconstruction, size: int = 800) -> np.ndarray:
    """Points and camera centres seen from above, as an RGB picture ``size`` pixels wide.

    "Above" is the direction in which the camera centres vary least (for cameras moving over or
    around a scene, the vertical); points are coloured by their RGB, cameras drawn in red.
    """
    points = np.array([p.xyz for p in model.points3D.values()]).reshape(-1, 3)
    colours = np.array([p.color for p in model.points3D.values()], np.uint8).reshape(-1, 3)
    centres = np.array([model.image(i).projection_center() for i in model.reg_image_ids()]).reshape(-1, 3)
    canvas = np.full((size, size, 3), 255, np.uint8)
    if len(centres) == 0:
        return canvas
    origin = centres.mean(0)
    basis = np.linalg.svd(centres - origin)[2] if len(centres) >= 3 else np.eye(3)
    plane = basis[:2]  # the two directions of largest spread of the centres
    flat_points, flat_centres = (points - origin) @ plane.T, (centres - origin) @ plane.T
    everything = np.concatenate([flat_centres, flat_points]) if len(points) else flat_centres
    low, high = np.percentile(everything, 1, axis=0), np.percentile(everything, 99, axis=0)
    scale = 0.9 * size / max(float((high - low).max()), 1e-9)

    def to_pixels(xy: np.ndarray) -> np.ndarray:
        return ((xy - (low + high) / 2) * scale + size / 2).round().astype(int)
    for (x, y), colour in zip(to_pixels(flat_points), colours, strict=True):
        if 0 <= x < size and 0 <= y < size:
            canvas[y, x] = colour
    for x, y in to_pixels(flat_centres):
        cv2.circle(canvas, (int(x), int(y)), 5, (220, 30, 30), -1, cv2.LINE_AA)
    return canvas
