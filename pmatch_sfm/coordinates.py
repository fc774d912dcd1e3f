"""The one place where coordinate conventions are converted.

Two conventions exist in pmatch-sfm:

* **normalised**: inside the model, ``x, y`` in ``[-1, 1]`` with the pixel-centre convention of
  ``grid_sample(align_corners=False)``: ``-1`` is the left/top *edge* of the image, ``+1`` the
  right/bottom edge, and the centre of pixel column ``j`` of a ``W``-wide image is
  ``(2j + 1) / W - 1``. Normalised coordinates do not depend on the resolution.
* **pixels**: at every public boundary, pixel coordinates of the ORIGINAL image in COLMAP's
  convention: the centre of the top-left pixel is ``(0.5, 0.5)``, so ``x`` runs over ``[0, W]``.

With these two conventions the conversion is a pure affine map, ``p = (x + 1) / 2 * W``.
"""

from __future__ import annotations

import torch


def normalized_grid(height: int, width: int, *, device: torch.device | None = None,
                    dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Normalised ``(x, y)`` of every pixel centre of an ``height x width`` image, ``(H, W, 2)``."""
    ys = (torch.arange(height, device=device, dtype=dtype) * 2 + 1) / height - 1
    xs = (torch.arange(width, device=device, dtype=dtype) * 2 + 1) / width - 1
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([grid_x, grid_y], dim=-1)


def size_wh(size_hw: tuple[int, int], like: torch.Tensor) -> torch.Tensor:
    """``(2,)`` tensor ``(W, H)`` of an image of ``size_hw``, with the device and dtype of ``like``."""
    return torch.tensor([size_hw[1], size_hw[0]], device=like.device, dtype=like.dtype)


def normalized_to_pixels(points: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    """Normalised ``(..., 2)`` points to COLMAP pixel coordinates of an image of ``(H, W)``."""
    return (points + 1) * 0.5 * size_wh(size_hw, points)


def pixels_to_normalized(points: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    """COLMAP pixel coordinates ``(..., 2)`` of an image of ``(H, W)`` to normalised ones."""
    return points / size_wh(size_hw, points) * 2 - 1


def inside_image(points: torch.Tensor) -> torch.Tensor:
    """Boolean mask ``(...)`` of normalised points ``(..., 2)`` that lie inside the image."""
    return (points.abs() <= 1).all(dim=-1)
