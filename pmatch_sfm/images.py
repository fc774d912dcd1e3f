"""Turning user images (paths, arrays, tensors) into RGB tensors at a working resolution.

Accepted inputs for one image: a path (any format OpenCV reads), a numpy array ``(H, W)``,
``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA, or a tensor ``(H, W)``, ``(1|3, H, W)``. Batches: a
sequence of those, a numpy array ``(B, H, W, 3)`` or a tensor ``(B, 1|3, H, W)``. Integer data
(uint8, uint16) is scaled to ``[0, 1]``; float data must already be in ``[0, 1]``.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
import torch
import torch.nn.functional as F

ImageLike = str | Path | np.ndarray | torch.Tensor
ImageBatchLike = ImageLike | Sequence[ImageLike]

MIN_SIDE = 16
"""Smallest accepted image side in pixels (the network works on stride-8 grids)."""


MAX_IMAGE_PIXELS = 50_000_000
"""Default limit on the pixels of an image file: larger ones are refused from their header, before
decoding (decoded, 50 MP take 150 MB as 8-bit RGB, 400 MB as 16-bit RGBA)."""

_BYTES_PER_BLIND_PIXEL = 1 / 1000
"""A file whose header gives no size is decoded only if it has at most this many bytes per pixel of
the limit (50 KB at 50 MP). Deflate packs about a thousand pixels into a byte at most (a constant
8000x8000 grey PNG: 1,026); a lossless WebP packs far more (25,580 for a constant RGB one), but
WebP, like every format with a header reader, never takes this path."""


class ImageReadError(ValueError):
    """An image file that cannot be used; ``reason`` says why without naming the file."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.reason = reason


class ImageTooLargeError(ImageReadError):
    """An image file with more pixels than the limit it was read with."""


def _png_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    if head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack_from(">II", head, 16)
    return height, width


_JPEG_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""SOF0 to SOF15: the markers of the segment that holds the size (not DHT, JPG or DAC)."""


def _jpeg_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    """The size in the frame header, found by skipping the segments before it (EXIF and others)."""
    file.seek(2)
    while _next_jpeg_marker(file):
        marker = file.read(1)
        while marker == b"\xff":  # fill bytes
            marker = file.read(1)
        if not marker or marker[0] in (0xD9, 0xDA):  # end of file or image, or the scan: no frame header
            return None
        if marker[0] == 0x01 or 0xD0 <= marker[0] <= 0xD8:  # markers without a segment
            continue
        (length,) = struct.unpack(">H", file.read(2))
        if marker[0] in _JPEG_FRAME_MARKERS:
            _, height, width = struct.unpack(">BHH", file.read(5))
            return height, width
        if length < 2:
            return None
        file.seek(length - 2, os.SEEK_CUR)
    return None


JPEG_MAX_STRAY_BYTES = 4096
"""Bytes between two JPEG segments that are skipped to reach the next marker, as libjpeg does."""


def _next_jpeg_marker(file: BinaryIO) -> bool:
    """Move past the ``0xFF`` that starts the next marker, skipping a few stray bytes; False if none."""
    for _ in range(JPEG_MAX_STRAY_BYTES + 1):
        byte = file.read(1)
        if byte == b"\xff":
            return True
        if not byte:
            return False
    return False


def _bmp_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    (header_size,) = struct.unpack_from("<I", head, 14)
    width, height = struct.unpack_from("<HH" if header_size == 12 else "<ii", head, 18)  # 12: OS/2 header
    return abs(height), abs(width)  # a negative height stores the rows top-down


_TIFF_INTEGERS = {3: "H", 4: "I", 16: "Q"}
"""TIFF field types that an image size may have (SHORT, LONG, LONG8), as struct formats."""


def _tiff_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    """ImageWidth (256) and ImageLength (257) of the first directory, of a TIFF or a BigTIFF."""
    order = "<" if head[:2] == b"II" else ">"
    big = head[2:4] in (b"+\0", b"\0+")
    count_format, entry_format = ("Q", "HHQ8s") if big else ("H", "HHI4s")
    (offset,) = struct.unpack_from(order + ("Q" if big else "I"), head, 8 if big else 4)
    file.seek(offset)
    (count,) = struct.unpack(order + count_format, file.read(struct.calcsize(order + count_format)))
    entries = file.read(struct.calcsize(order + entry_format) * min(count, 4096))
    size = {tag: struct.unpack_from(order + _TIFF_INTEGERS[kind], value)[0]
            for tag, kind, _, value in struct.iter_unpack(order + entry_format, entries)
            if tag in (256, 257) and kind in _TIFF_INTEGERS}
    return (size[257], size[256]) if len(size) == 2 else None


def _webp_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    if head[8:12] != b"WEBP":
        return None
    if head[12:16] == b"VP8 " and head[23:26] == b"\x9d\x01\x2a":  # lossy: 14-bit sizes after the start code
        width, height = struct.unpack_from("<HH", head, 26)
        return height & 0x3FFF, width & 0x3FFF
    if head[12:16] == b"VP8L":  # lossless: 14-bit sizes less one after the signature byte
        (bits,) = struct.unpack_from("<I", head, 21)
        return ((bits >> 14) & 0x3FFF) + 1, (bits & 0x3FFF) + 1
    if head[12:16] == b"VP8X":  # extended: 24-bit canvas sizes less one
        return int.from_bytes(head[27:30], "little") + 1, int.from_bytes(head[24:27], "little") + 1
    return None


def _pnm_size(file: BinaryIO, head: bytes) -> tuple[int, int] | None:
    fields = re.sub(rb"#[^\n]*", b" ", head + file.read(1024)).split()  # magic, width, height, ...
    return int(fields[2]), int(fields[1])


_HEADER_READERS: tuple[tuple[tuple[bytes, ...], Callable[[BinaryIO, bytes], tuple[int, int] | None]], ...] = (
    ((b"\x89PNG\r\n\x1a\n",), _png_size),
    ((b"\xff\xd8",), _jpeg_size),
    ((b"BM",), _bmp_size),
    ((b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"), _tiff_size),
    ((b"RIFF",), _webp_size),
    (tuple(b"P%d" % kind for kind in range(1, 7)), _pnm_size),
)
"""The file signatures whose headers :func:`read_image_size` reads, and the reader of each."""


def read_image_size(path: str | Path) -> tuple[int, int] | None:
    """``(H, W)`` of a PNG, JPEG, BMP, TIFF, WebP or PNM file from its header, without decoding it.

    Only the header is read (for JPEG the segments before the frame header are skipped, for
    TIFF the first directory is read). EXIF orientation is ignored, as OpenCV's unchanged
    decoding and COLMAP ignore it.

    Args:
        path: the file.

    Returns:
        The size, or ``None`` for another format or a header that does not parse.

    Raises:
        OSError: the file cannot be read.
    """
    with open(path, "rb") as file:
        head = file.read(32)
        reader = next((read for signatures, read in _HEADER_READERS if head.startswith(signatures)), None)
        try:
            return reader(file, head) if reader is not None else None
        except (struct.error, ValueError, IndexError):  # truncated or malformed header
            return None


def _check_pixels(path: Path, size_hw: tuple[int, int], max_pixels: int | None) -> None:
    """Raise :class:`ImageTooLargeError` if an image of ``size_hw`` has more than ``max_pixels``."""
    h, w = size_hw
    if max_pixels is not None and h * w > max_pixels:
        raise ImageTooLargeError(path, f"{w}x{h} pixels is over the limit of {max_pixels / 1e6:g} MP")


def read_image_file(path: str | Path, max_pixels: int | None = MAX_IMAGE_PIXELS) -> tuple[np.ndarray, bytes]:
    """Decode an image file as stored (OpenCV's unchanged decoding), its size checked first.

    The size is read from the header (:func:`read_image_size`), so a file over ``max_pixels`` is
    refused without decoding it; a file whose header gives no size is decoded only if it is small
    enough that it cannot hold much more than ``max_pixels``, and checked after decoding.

    Args:
        path: the file.
        max_pixels: the most pixels an image may have (``None``: no limit).

    Returns:
        The image, ``(H, W)`` or ``(H, W, C)`` with BGR(A) channels, 8 or 16 bits, and the
        file's bytes.

    Raises:
        FileNotFoundError: the file does not exist.
        ImageTooLargeError: the image has more than ``max_pixels`` pixels.
        ImageReadError: the file cannot be read or decoded (the reason says which).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    try:
        size = read_image_size(path)
        if size is not None:
            _check_pixels(path, size, max_pixels)
        elif max_pixels is not None and path.stat().st_size > max_pixels * _BYTES_PER_BLIND_PIXEL:
            raise ImageReadError(path, "its header gives no image size (not a PNG, JPEG, BMP, TIFF, WebP or PNM "
                                 "header) and it is too large to decode blindly")
        data = path.read_bytes()
    except OSError as error:
        raise ImageReadError(path, f"cannot be read ({error.strerror or error})") from error
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    except cv2.error as error:
        raise ImageReadError(path, f"could not decode it as an image (OpenCV: {error.err})") from error
    if image is None:
        raise ImageReadError(path, "could not decode it as an image (corrupt, truncated or unsupported format)")
    _check_pixels(path, image.shape[:2], max_pixels)
    return image, data


def load_image(path: str | Path, max_pixels: int | None = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` uint8 RGB (or uint16 for 16-bit files).

    Args:
        path: the file.
        max_pixels: the most pixels an image may have, checked from the header before decoding
            (``None``: no limit).

    Raises:
        FileNotFoundError: the file does not exist.
        ImageReadError: the file cannot be decoded as an image, or has more than ``max_pixels``
            pixels (:func:`read_image_file`); a ``ValueError``.
    """
    image, _ = read_image_file(path, max_pixels)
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
