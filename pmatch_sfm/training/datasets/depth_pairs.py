"""Training pairs from depth maps: dense warps, validity and plane ids at every model stride.

The readers of this package build their samples here. A pixel is valid when its depth, moved
into the other view, agrees with the depth there within 5%; images are scaled to cover the
training size and centre-cropped (never stretched), and the intrinsics follow. Plane ids come
from the depth-based co-planarity rule of the supplement (:func:`..coplanarity.plane_segments`).

Conventions: ``T_0to1`` maps view-0 camera coordinates to view-1's (4x4); pixel coordinates have
the top-left pixel centre at (0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ...coordinates import pixels_to_normalized
from ...images import rgb_to_tensor
from ..coplanarity import plane_segments
from ..supervision import SCALES


def camera_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera coordinates ``(H, W, 3)`` of the pixel centres of a depth map ``(H, W)``.

    NaN where the depth is missing (0 or not finite).
    """
    h, w = depth.shape
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T
    with np.errstate(invalid="ignore"):
        known = np.isfinite(depth) & (depth > 0)
    return np.where(known[..., None], rays * np.where(known, depth, 0.0)[..., None], np.nan)


def warp_from_depth(depth0: np.ndarray, depth1: np.ndarray, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray,
                    tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """View-1 pixels ``(H0, W0, 2)`` of view 0's pixel centres and their validity ``(H0, W0)``.

    Depth 0 (or non-finite) marks missing depth. Valid: depth in both views, in front of view 1,
    inside it, and ``|depth1(x1) - z1| < tolerance * z1`` (nearest sample).
    """
    h1, w1 = depth1.shape
    cam1 = camera_points(depth0, K0) @ T_0to1[:3, :3].T + T_0to1[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = (cam1 @ K1.T)[..., :2] / cam1[..., 2:3]
    z1 = cam1[..., 2]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(pixels).all(-1) & (z1 > 0)
    ok &= (pixels[..., 0] >= 0) & (pixels[..., 0] < w1) & (pixels[..., 1] >= 0) & (pixels[..., 1] < h1)
    col = np.clip(np.nan_to_num(pixels[..., 0]).astype(np.int64), 0, w1 - 1)
    row = np.clip(np.nan_to_num(pixels[..., 1]).astype(np.int64), 0, h1 - 1)
    sampled = depth1[row, col]
    with np.errstate(invalid="ignore"):
        ok &= (sampled > 0) & (np.abs(sampled - z1) < tolerance * z1)
    return np.nan_to_num(pixels), ok


@dataclass(frozen=True)
class View:
    """One image with depth and camera, already at the training size.

    ``to_view`` (3x3) maps homogeneous pixels of the original image to this view's pixels.
    """

    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float, 0 = missing
    K: np.ndarray  # 3x3
    to_view: np.ndarray
    file_size: tuple[int, int]  # (H, W) of the original image


def cover_and_crop(image: np.ndarray, depth: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> View:
    """Scale ``image`` (and ``depth``, nearest) to cover ``size``, centre-crop, adjust ``K``."""
    h, w = size
    old_h, old_w = image.shape[:2]
    scale = max(w / old_w, h / old_h)
    new_w, new_h = max(w, round(old_w * scale)), max(h, round(old_h * scale))
    image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    depth = cv2.resize(depth.astype(np.float32), (new_w, new_h), interpolation=cv2.INTER_NEAREST)
    x0, y0 = (new_w - w) // 2, (new_h - h) // 2
    # Pixel coordinates (edge-based, COLMAP convention) scale exactly by new/old size per axis.
    to_view = np.array([[new_w / old_w, 0, -x0], [0, new_h / old_h, -y0], [0, 0, 1.0]])
    return View(image[y0:y0 + h, x0:x0 + w], depth[y0:y0 + h, x0:x0 + w], to_view @ K, to_view, (old_h, old_w))


def depth_at_cell_centres(depth: np.ndarray, stride: int, tolerance: float = 0.05) -> np.ndarray:
    """Depth ``(H // s, W // s)`` at the centres of the cells of an even ``stride`` s.

    A cell centre is the corner shared by four pixels; its depth interpolates theirs in inverse
    depth (exact on a plane) when all four are known and agree within ``tolerance``, else it is 0
    (missing): a centre on a depth edge belongs to neither surface.
    """
    hs, ws = depth.shape[0] // stride, depth.shape[1] // stride
    half = stride // 2
    corners = np.stack([depth[half - 1 + dy::stride, half - 1 + dx::stride][:hs, :ws]
                        for dy in (0, 1) for dx in (0, 1)])
    with np.errstate(invalid="ignore", divide="ignore"):
        known = (np.isfinite(corners) & (corners > 0)).all(0)
        low, high = corners.min(0), corners.max(0)
        known &= high < (1 + tolerance) * low
        centre = 1.0 / (1.0 / corners).mean(0)
    return np.where(known, centre, 0.0).astype(np.float32)


def pair_sample(view0: View, view1: View, T_0to1: np.ndarray) -> dict[str, torch.Tensor]:
    """The training dict of two views with known relative pose, with truth at every stride.

    At stride ``s`` the truth of cell ``(i, j)`` comes from the depth at its centre
    (:func:`depth_at_cell_centres`) and takes the plane id of the full-resolution pixel
    ``(s i + s // 2, s j + s // 2)``, one of the four that meet there; targets are checked
    against the other view's full-resolution depth map.
    """
    size = view0.image.shape[:2]
    sample = {"image0": rgb_to_tensor(view0.image), "image1": rgb_to_tensor(view1.image)}
    for side, (source, target, T) in enumerate(((view0, view1, T_0to1), (view1, view0, np.linalg.inv(T_0to1)))):
        direction = "0to1" if side == 0 else "1to0"
        full_pixels, full_valid = warp_from_depth(source.depth, target.depth, source.K, target.K, T)
        planes = plane_segments(camera_points(source.depth, source.K), full_pixels, full_valid, source.K, target.K,
                                T[:3, :3], T[:3, 3])
        for stride in SCALES:
            if stride == 1:
                pixels, valid, suffix = full_pixels, full_valid, ""
            else:
                K = np.diag([1.0 / stride, 1.0 / stride, 1.0]) @ source.K
                pixels, valid = warp_from_depth(depth_at_cell_centres(source.depth, stride), target.depth, K,
                                                target.K, T)
                suffix = f"@{stride}"
            centres = planes[stride // 2::stride, stride // 2::stride][:size[0] // stride, :size[1] // stride]
            sample[f"warp{direction}{suffix}"] = pixels_to_normalized(torch.from_numpy(pixels), size).float()
            sample[f"valid{side}{suffix}"] = torch.from_numpy(valid)
            sample[f"plane{side}{suffix}"] = torch.from_numpy(np.ascontiguousarray(centres))
    return sample


