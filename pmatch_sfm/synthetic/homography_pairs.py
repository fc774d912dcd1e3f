"""Synthetic homography pairs from photos, with exact ground truth.

Each view is the photo seen through its own homography: a quadrilateral of the photo (centre,
scale, in-plane rotation and perspective jitter drawn at random) mapped onto the output image.
The ground-truth warp between the views is ``H1^-1 H0``, evaluated at every pixel centre.
Everything lives in COLMAP pixel coordinates (top-left pixel centre at (0.5, 0.5)); warps are
stored normalised (see :mod:`pmatch_sfm.coordinates`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..coordinates import normalized_grid, normalized_to_pixels, pixels_to_normalized
from ..images import rgb_to_tensor
from .photometric import PhotometricConfig, augment_pair

_HALF_PIXEL = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class HomographyConfig:
    """Distribution of the random views.

    Attributes:
        image_size: ``(H, W)`` of both views.
        max_scale_ratio: the two views' scales differ by up to this factor (log-uniform).
        max_rotation_deg: in-plane rotation of each view, uniform in +-this.
        perspective: corner jitter as a fraction of the view size (uniform in +-this).
        max_shift: offset between the two views' centres, as a fraction of the view size.
        coverage: view size relative to the photo's short side at scale ratio 1.
    """

    image_size: tuple[int, int] = (256, 320)
    max_scale_ratio: float = 3.0
    max_rotation_deg: float = 30.0
    perspective: float = 0.15
    max_shift: float = 0.2
    coverage: tuple[float, float] = (0.25, 0.55)


def _view_homography(rng: np.random.Generator, out_hw: tuple[int, int], centre: np.ndarray,
                     scale: float, config: HomographyConfig) -> np.ndarray:
    """Homography from output pixels to photo pixels (both COLMAP convention)."""
    h, w = out_hw
    rect = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)
    corners = rect - [w / 2, h / 2]
    corners = corners + rng.uniform(-config.perspective, config.perspective, (4, 2)) * [w, h]
    angle = np.deg2rad(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    quad = corners @ rotation.T * scale + centre
    return cv2.getPerspectiveTransform(rect.astype(np.float32), quad.astype(np.float32)).astype(np.float64)


def _render(photo: np.ndarray, homography: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """The view ``output(p) = photo(H p)``, resampled from a pyramid level near the view's scale."""
    scale = np.sqrt(abs(np.linalg.det(homography[:2, :2])))
    level = 0
    while scale >= 2.0 and min(photo.shape[:2]) > 64:
        photo, scale, level = cv2.pyrDown(photo), scale / 2, level + 1
    # cv2.pyrDown centres output pixel j on input pixel 2j: in COLMAP coordinates c' = c / 2 + 1/4.
    down = np.array([[0.5, 0.0, 0.25], [0.0, 0.5, 0.25], [0.0, 0.0, 1.0]])
    to_level = np.linalg.matrix_power(down, level) @ homography
    opencv = np.linalg.inv(_HALF_PIXEL) @ to_level @ _HALF_PIXEL
    return cv2.warpPerspective(photo, opencv, (out_hw[1], out_hw[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT)


def _warp_and_validity(h_src: np.ndarray, h_dst: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int],
                       photo_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised warp ``(H, W, 2)`` from the source view to the destination view, and validity."""
    pixels = normalized_to_pixels(normalized_grid(*src_hw, dtype=torch.float64), src_hw).reshape(-1, 2).numpy()
    photo_pts = cv2.perspectiveTransform(pixels[None], h_src)[0]
    dst_pts = cv2.perspectiveTransform(photo_pts[None], np.linalg.inv(h_dst))[0]
    warp = pixels_to_normalized(torch.from_numpy(dst_pts), dst_hw).reshape(*src_hw, 2)
    in_photo = ((photo_pts >= 0) & (photo_pts <= [photo_hw[1], photo_hw[0]])).all(1)
    valid = torch.from_numpy(in_photo).reshape(src_hw) & (warp.abs() <= 1).all(-1)
    return warp.float(), valid


def sample_pair(photo: np.ndarray, rng: np.random.Generator, config: HomographyConfig,
                photometric: PhotometricConfig | None = None) -> dict[str, torch.Tensor]:
    """One training pair from a photo (see :func:`sample_pair_and_homography`)."""
    return sample_pair_and_homography(photo, rng, config, photometric)[0]


def sample_pair_and_homography(photo: np.ndarray, rng: np.random.Generator, config: HomographyConfig,
                               photometric: PhotometricConfig | None = None
                               ) -> tuple[dict[str, torch.Tensor], np.ndarray]:
    """One training pair from a photo, and its homography.

    Returns a dict of tensors: ``image0``, ``image1`` ``(3, H, W)`` float in [0, 1];
    ``warp0to1``/``warp1to0`` ``(H, W, 2)`` normalised; ``valid0``/``valid1`` ``(H, W)`` bool;
    ``plane0``/``plane1`` ``(H, W)`` int64 plane ids (a single plane, 0, for a homography);
    and the ``(3, 3)`` homography from view-0 to view-1 pixels (COLMAP convention).
    """
    out_hw = config.image_size
    photo_hw = photo.shape[:2]
    base = min(photo_hw) * rng.uniform(*config.coverage) / min(out_hw)
    log_ratio = rng.uniform(-np.log(config.max_scale_ratio), np.log(config.max_scale_ratio))
    scales = (base * np.exp(min(log_ratio, 0.0) / 2), base * np.exp(max(log_ratio, 0.0) / 2))
    if rng.random() < 0.5:
        scales = scales[::-1]
    margin = np.array([photo_hw[1], photo_hw[0]]) * 0.25
    centre = rng.uniform(margin, np.array([photo_hw[1], photo_hw[0]]) - margin)
    shift = rng.uniform(-config.max_shift, config.max_shift, 2) * [out_hw[1], out_hw[0]] * min(scales)
    h0 = _view_homography(rng, out_hw, centre, scales[0], config)
    h1 = _view_homography(rng, out_hw, centre + shift, scales[1], config)
    views = [_render(photo, h, out_hw) for h in (h0, h1)]
    if photometric is not None:
        views = augment_pair(views, rng, photometric)
    warp0to1, valid0 = _warp_and_validity(h0, h1, out_hw, out_hw, photo_hw)
    warp1to0, valid1 = _warp_and_validity(h1, h0, out_hw, out_hw, photo_hw)
    images = [rgb_to_tensor(v) for v in views]
    zeros = torch.zeros(out_hw, dtype=torch.int64)
    return {"image0": images[0], "image1": images[1], "warp0to1": warp0to1, "warp1to0": warp1to0,
            "valid0": valid0, "valid1": valid1, "plane0": zeros, "plane1": zeros.clone()}, np.linalg.inv(h1) @ h0
