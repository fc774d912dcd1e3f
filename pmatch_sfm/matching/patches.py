"""Grey-level patches sampled at sub-pixel positions, and their normalised correlation.

Shared by the photometric steps that run on sampled matches (:mod:`.propagation`,
:mod:`.subpixel`). Points are COLMAP pixels: the top-left pixel's centre is ``(0.5, 0.5)``.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..coordinates import pixels_to_normalized, size_wh
from ..model.result import MatchResult


def check_matched_images(image0: np.ndarray, image1: np.ndarray, result: MatchResult) -> None:
    """Raise ``ValueError`` unless the images are the ``result.size0`` and ``result.size1`` matched."""
    for image, size, which in ((image0, result.size0, 0), (image1, result.size1, 1)):
        if tuple(image.shape[:2]) != tuple(size):
            raise ValueError(f"image{which} is {image.shape[:2]} but the result was matched at {size}")


def smoothed_grey(image: np.ndarray, sigma: float) -> np.ndarray:
    """``(H, W)`` float32 grey level in ``[0, 1]``, smoothed by ``sigma``.

    The image is an ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8 or uint16 array.
    """
    if not isinstance(image, np.ndarray) or image.dtype not in (np.uint8, np.uint16) or image.ndim not in (2, 3):
        raise ValueError("expected an (H, W, 3) RGB or (H, W) grey uint8/uint16 array, got "
                         f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise ValueError(f"expected 3 colour channels, got {image.shape[2]}")
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    grey = image.astype(np.float32) / np.iinfo(image.dtype).max
    if sigma > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), sigma)
    return grey


def sample_at_pixels(channels: torch.Tensor, points: torch.Tensor,
                     size_hw: tuple[int, int] | None = None) -> torch.Tensor:
    """Bilinear samples ``(C, N, P)`` of ``(C, h, w)`` ``channels`` at ``(N, P, 2)`` COLMAP pixels.

    The pixels are those of an image of ``size_hw`` (default ``(h, w)``) that ``channels`` covers;
    points outside take the border's values.
    """
    return sample_normalized(channels, pixels_to_normalized(points, size_hw or tuple(channels.shape[-2:])))


def sample_normalized(channels: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(C, N, P)`` of ``(C, h, w)`` ``channels`` at ``(N, P, 2)`` normalised points.

    The points follow ``grid_sample``'s convention (``align_corners=False``); points outside take
    the border's values.
    """
    # grid_sample spreads its work over the batch only: split the points into one batch item per
    # thread (the image is shared, not copied); each sample is computed as it would be unsplit.
    count = len(grid)
    parts = max(1, min(torch.get_num_threads(), count))
    rows = -(-count // parts)
    if rows * parts != count:
        grid = F.pad(grid, (0, 0, 0, 0, 0, rows * parts - count))
    samples = F.grid_sample(channels[None].expand(parts, -1, -1, -1), grid.reshape(parts, rows, *grid.shape[1:]),
                            mode="bilinear", padding_mode="border", align_corners=False)  # (parts, C, rows, P)
    return samples.transpose(0, 1).reshape(len(channels), rows * parts, grid.shape[1])[:, :count]


CHUNK_ROWS = 4096
"""Patches handled at once by the photometric steps (:func:`patch_correlation`, the sub-pixel
alignment): 4,096 patches of 121 float32 samples are 2 MB, which keeps the elementwise work on
them in the CPU's cache."""


def row_chunks(count: int, size: int = CHUNK_ROWS) -> Iterator[slice]:
    """Consecutive slices of at most ``size`` rows that cover ``range(count)``."""
    return (slice(start, min(start + size, count)) for start in range(0, count, size))


def square_offsets(radius: int, step: int = 1) -> torch.Tensor:
    """``(P, 2)`` float32 ``(x, y)`` offsets of a square patch of ``2 * radius + 1`` pixels a side.

    With ``step > 1``, points ``step`` pixels apart in each row and column, placed symmetrically
    about the centre (``step`` 2 and radius 5: the 36 points at odd offsets from -5 to 5).
    """
    count = 2 * radius // step + 1
    steps = (torch.arange(count, dtype=torch.float32) - (count - 1) / 2) * step
    return torch.stack(torch.meshgrid(steps, steps, indexing="xy"), dim=-1).reshape(-1, 2)


def sample_patches(channels: torch.Tensor, centres: torch.Tensor, affine: torch.Tensor, offsets: torch.Tensor,
                   size_hw: tuple[int, int] | None = None) -> torch.Tensor:
    """Bilinear samples ``(C, N, P)`` of ``(C, h, w)`` ``channels`` on affinely shaped patches.

    Sample ``p`` of patch ``n`` lies at ``centres[n] + affine[n] @ offsets[p]`` (COLMAP pixels of
    an image of ``size_hw``, default ``(h, w)``; ``centres`` ``(N, 2)``, ``affine`` ``(N, 2, 2)``,
    ``offsets`` ``(P, 2)``).
    """
    # Normalising the centres and the maps first spares a pass over the (N, P, 2) points.
    scale = 2 / size_wh(size_hw or tuple(channels.shape[-2:]), centres)
    grid = (centres * scale - 1)[:, None] + torch.einsum("nij,pj->npi", affine * scale[:, None], offsets)
    return sample_normalized(channels, grid)


def templates_at(grey0: torch.Tensor, centres: torch.Tensor,
                 offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Standardised image-0 patches ``(N, P)`` and their ``(N, 1)`` deviations (:func:`standardize`).

    The patches of ``(1, H, W)`` ``grey0`` are centred on ``(N, 2)`` COLMAP pixels, their points
    at ``(P, 2)`` ``offsets``.
    """
    return standardize(sample_at_pixels(grey0, centres[:, None] + offsets)[0])


def patch_correlation(grey1: torch.Tensor, templates: torch.Tensor, centres: torch.Tensor, affine: torch.Tensor,
                      offsets: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
    """``(N,)`` mean products of standardised templates with the image-1 patches they are compared with.

    Args:
        grey1: ``(1, H, W)`` grey image 1.
        templates: ``(T, P)`` image-0 patches, standardised by :func:`standardize`.
        centres: ``(N, 2)`` COLMAP pixels of image 1, the patches' centres.
        affine: ``(N, 2, 2)`` maps that shape each image-1 patch (see :func:`sample_patches`).
        offsets: ``(P, 2)`` the templates' offsets.
        rows: ``(N,)`` the template of each patch (default: patch ``n`` with template ``n``).

    Returns:
        ``(P - 1) / P`` times each pair's zero-mean normalised correlation (see
        :func:`standardize`), computed :data:`CHUNK_ROWS` patches at a time.
    """
    out = templates.new_empty(len(centres))
    for chunk in row_chunks(len(centres)):
        chunk_templates = templates[chunk] if rows is None else templates.index_select(0, rows[chunk])
        out[chunk] = template_products(sample_patches(grey1, centres[chunk], affine[chunk], offsets)[0],
                                       chunk_templates)
    return out


def template_products(values: torch.Tensor, templates: torch.Tensor) -> torch.Tensor:
    """``(N,)`` mean products of the standardised rows of ``(N, P)`` values with ``(N, P)`` templates.

    The same as ``(standardize(values)[0] * templates).mean(dim=1)`` for templates standardised
    by :func:`standardize` (their rows sum to zero), in fewer passes over the values.
    """
    centred = values - values.mean(dim=1, keepdim=True)
    points = values.shape[1]
    deviation = ((centred * centred).sum(dim=1) / (points - 1)).sqrt().clamp_min(1e-6)
    return (centred * templates).sum(dim=1) / (points * deviation)


def standardize(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-mean, unit-variance rows of ``(N, P)`` values, and each row's ``(N, 1)`` standard deviation.

    The deviation is the unbiased one, so the mean over a row of the product of two standardised
    rows is ``(P - 1) / P`` times their zero-mean normalised correlation.
    """
    centred = values - values.mean(dim=1, keepdim=True)
    # Two passes by hand: Tensor.std along rows is several times slower on the CPU.
    deviation = (centred.square().sum(dim=1, keepdim=True) / (values.shape[1] - 1)).sqrt()
    return centred / deviation.clamp_min(1e-6), deviation


def match_correlation(image0: np.ndarray, image1: np.ndarray, keypoints0: torch.Tensor, keypoints1: torch.Tensor,
                      affine: torch.Tensor, radius: int = 5, sigma: float = 0.7) -> torch.Tensor:
    """``(N,)`` zero-mean normalised correlation in ``[-1, 1]`` of each match's two patches.

    Args:
        image0: the ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8/uint16 image 0.
        image1: image 1 likewise.
        keypoints0: ``(N, 2)`` COLMAP pixels of image 0, the centres of square patches of
            ``2 * radius + 1`` pixels a side.
        keypoints1: ``(N, 2)`` their matches in image 1.
        affine: ``(N, 2, 2)`` local affine maps 0 -> 1 that shape the image-1 patches.
        radius: half side of the patches.
        sigma: Gaussian smoothing of both images first, in pixels; 0 for none.

    Returns:
        The correlations; texture-less patches correlate about 0.
    """
    patch = square_offsets(radius).to(keypoints0.device)
    grey0 = torch.from_numpy(smoothed_grey(image0, sigma))[None].to(keypoints0.device)
    grey1 = torch.from_numpy(smoothed_grey(image1, sigma))[None].to(keypoints0.device)
    templates, _ = templates_at(grey0, keypoints0.float(), patch)
    mean_products = patch_correlation(grey1, templates, keypoints1.float(), affine.float(), patch)
    return mean_products * len(patch) / (len(patch) - 1)
