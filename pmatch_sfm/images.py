"""Turning user images (paths, arrays, tensors) into RGB tensors at a working resolution.

Accepted inputs for one image: a path (any format OpenCV reads), a numpy array ``(H, W)``,
``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA, or a tensor ``(H, W)``, ``(1|3, H, W)``. Batches: a
sequence of those, a numpy array ``(B, H, W, 3)`` or a tensor ``(B, 1|3, H, W)``. Integer data
(uint8, uint16) is scaled to ``[0, 1]``; float data must already be in ``[0, 1]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

ImageLike = str | Path | np.ndarray | torch.Tensor
ImageBatchLike = ImageLike | Sequence[ImageLike]

MIN_SIDE = 16
"""Smallest accepted image side in pixels (the network works on stride-8 grids)."""


def load_image(path: str | Path) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` uint8 RGB (or uint16 for 16-bit files).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file exists but cannot be decoded as an image.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise ValueError(f"could not decode {path} as an image (corrupt or unsupported format)")
    if image.ndim == 2 or image.shape[2] <= 2:  # grey, or grey + alpha
        grey = image if image.ndim == 2 else image[..., 0]
        return np.repeat(grey[..., None], 3, axis=2)
    code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(image, code)


def rgb_to_tensor(image: np.ndarray) -> torch.Tensor:
    """An ``(H, W, 3)`` uint8 RGB array as a ``(3, H, W)`` float32 tensor in ``[0, 1]`` (no checks)."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0


def _scale_to_unit(data: torch.Tensor, what: str) -> torch.Tensor:
    if data.dtype == torch.uint8:
        return data.float() / 255.0
    if data.dtype == torch.uint16:
        return data.float() / 65535.0
    if data.dtype in (torch.float16, torch.bfloat16, torch.float32, torch.float64):
        data = data.float()
        if data.numel() and (data.min() < 0 or data.max() > 1):
            raise ValueError(
                f"float {what} has values in [{data.min():.3g}, {data.max():.3g}]; float images "
                "must be in [0, 1] (divide uint8 data by 255)"
            )
        return data
    raise TypeError(f"unsupported image dtype {data.dtype}; use uint8, uint16 or float in [0, 1]")


def _array_to_chw(image: np.ndarray) -> torch.Tensor:
    if image.dtype == np.uint16:  # torch has limited uint16 support: scale in numpy
        image = image.astype(np.float32) / 65535.0
    elif image.dtype not in (np.uint8, np.float16, np.float32, np.float64):
        raise TypeError(f"unsupported image dtype {image.dtype}; use uint8, uint16 or float in [0, 1]")
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise ValueError(f"numpy image must be (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    return _channels_to_rgb(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1), "array")


def _channels_to_rgb(chw: torch.Tensor, what: str) -> torch.Tensor:
    chw = _scale_to_unit(chw, what)
    if chw.shape[0] == 1:
        chw = chw.expand(3, -1, -1)
    elif chw.shape[0] == 4:
        chw = chw[:3]
    h, w = chw.shape[-2:]
    if min(h, w) < MIN_SIDE:
        raise ValueError(f"image is {h}x{w} pixels; PMatch needs at least {MIN_SIDE} pixels per side")
    return chw.contiguous()


def image_to_tensor(image: ImageLike) -> torch.Tensor:
    """One image as a ``(3, H, W)`` float32 RGB tensor in ``[0, 1]`` (on the input's device)."""
    if isinstance(image, (str, Path)):
        return _array_to_chw(load_image(image))
    if isinstance(image, np.ndarray):
        return _array_to_chw(image)
    if isinstance(image, torch.Tensor):
        if image.ndim == 2:
            image = image[None]
        if image.ndim != 3 or image.shape[0] not in (1, 3):
            raise ValueError(f"image tensor must be (H, W) or (1|3, H, W), got shape {tuple(image.shape)}")
        return _channels_to_rgb(image, "tensor")
    raise TypeError(f"unsupported image type {type(image).__name__}; pass a path, numpy array or tensor")


def images_to_batch(images: ImageBatchLike) -> torch.Tensor:
    """A single image or a batch as a ``(B, 3, H, W)`` float32 tensor in ``[0, 1]``.

    Raises ``ValueError`` if the images of a batch do not share one size.
    """
    if isinstance(images, torch.Tensor) and images.ndim == 4:
        items: list[ImageLike] = list(images)
    elif isinstance(images, np.ndarray) and images.ndim == 4:
        items = list(images)
    elif isinstance(images, (list, tuple)):
        items = list(images)
        if not items:
            raise ValueError("empty image batch")
    else:
        items = [images]  # type: ignore[list-item]
    tensors = [image_to_tensor(item) for item in items]
    sizes = {tuple(t.shape[-2:]) for t in tensors}
    if len(sizes) > 1:
        raise ValueError(f"images of one batch must share one size, got sizes {sorted(sizes)}; "
                         "match pairs of different sizes in separate calls")
    return torch.stack(tensors)


def working_size(size_hw: tuple[int, int], long_side: int, multiple: int = 8) -> tuple[int, int]:
    """Size ``(h, w)`` with long side ~``long_side``, the aspect ratio kept, both multiples of 8."""
    if long_side < MIN_SIDE:
        raise ValueError(f"working size (long side) must be at least {MIN_SIDE} pixels, got {long_side}")
    h, w = size_hw
    scale = long_side / max(h, w)
    return (max(multiple, round(h * scale / multiple) * multiple),
            max(multiple, round(w * scale / multiple) * multiple))


def resize(images: torch.Tensor, size_hw: tuple[int, int], resize_filter: str = "bilinear") -> torch.Tensor:
    """Resize ``(B, C, H, W)`` images in ``[0, 1]`` to ``size_hw``.

    Args:
        images: the batch to resize.
        size_hw: the target ``(H, W)``.
        resize_filter: ``"bilinear"`` (antialiased) or ``"pil_bicubic"``: what PIL's
            ``Image.resize(..., Image.BICUBIC)`` does to 8-bit images, a horizontal then a vertical
            antialiased bicubic pass (a = -0.5), each rounded to 8-bit levels (measured against PIL
            13 on the bundled coffee pair: within one level, on at most 0.15% of the pixels).

    Returns:
        ``(B, C, *size_hw)`` float images in ``[0, 1]``.
    """
    if tuple(images.shape[-2:]) == tuple(size_hw):
        return images
    if resize_filter == "bilinear":
        return F.interpolate(images, size=size_hw, mode="bilinear", align_corners=False, antialias=True)
    if resize_filter != "pil_bicubic":
        raise ValueError(f"unknown resize filter {resize_filter!r}; use 'bilinear' or 'pil_bicubic'")
    levels = images * 255.0
    for size in ((images.shape[-2], size_hw[1]), tuple(size_hw)):
        if tuple(levels.shape[-2:]) != size:
            levels = F.interpolate(levels, size=size, mode="bicubic", align_corners=False, antialias=True)
            levels = levels.round_().clamp_(0.0, 255.0)
    return levels / 255.0
