"""Finding the images of a reconstruction and deciding their cameras.

Images are found recursively under a root; their names are paths relative to it with ``/``
separators (nested folders are kept, so ``a/001.jpg`` and ``b/001.jpg`` are different images).
Every candidate file is decoded once: unreadable files are reported and skipped, never fatal.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..images import MIN_SIDE

logger = logging.getLogger(__name__)

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm"})
CAMERA_MODES = ("auto", "single", "per-folder", "per-image")


@dataclass(frozen=True)
class CameraConfig:
    """How cameras are assigned and initialised (COLMAP's image reader options).

    Attributes:
        mode: ``single`` (one camera for all), ``per-folder``, ``per-image`` (COLMAP's own
            default), or ``auto``: one camera per group of images that have the same size and
            the same EXIF focal length (or none), see
            :func:`pmatch_sfm.sfm.database.camera_batches`.
        model: a COLMAP camera model name (``SIMPLE_RADIAL``, ``PINHOLE``, ``OPENCV``, ...).
        params: known intrinsics in that model's parameter order, e.g. ``"fx,fy,cx,cy"`` for
            ``PINHOLE``; empty to initialise from EXIF or a default focal length.
    """

    mode: str = "auto"
    model: str = "SIMPLE_RADIAL"
    params: str = ""

    def __post_init__(self) -> None:
        if self.mode not in CAMERA_MODES:
            raise ValueError(f"camera mode {self.mode!r} is not one of {', '.join(CAMERA_MODES)}")


@dataclass(frozen=True)
class ImageSet:
    """The usable images under ``root``: ``names`` (sorted), their ``(H, W)`` sizes, and the
    files that were skipped with the reason."""

    root: Path
    names: list[str]
    sizes: dict[str, tuple[int, int]]
    skipped: dict[str, str] = field(default_factory=dict)


def _probe(path: Path) -> tuple[int, int] | str:
    """``(H, W)`` of a decodable image, or why it cannot be used."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as error:
        return f"cannot be read: {error}"
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        return "not a decodable image (corrupt, truncated or unsupported)"
    h, w = image.shape[:2]
    if min(h, w) < MIN_SIDE:
        return f"too small ({w}x{h}; at least {MIN_SIDE} px per side)"
    return h, w


def discover_images(root: Path, names: list[str] | None = None, progress: bool = True,
                    exclude: Path | None = None) -> ImageSet:
    """The images under ``root`` (recursive), or exactly ``names`` (relative to it) when given.

    ``exclude``: a folder to leave out (a run's output folder inside the image folder, whose
    pictures must not become images of the next run).

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"image folder not found: {root}")
    skip = Path(exclude).resolve() if exclude is not None else None
    if names is None:
        candidates = sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                            if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
                            and (skip is None or not p.resolve().is_relative_to(skip)))
    else:
        candidates = list(dict.fromkeys(names))
    found, sizes, skipped = [], {}, {}
    for name in tqdm(candidates, desc="reading images", unit="image", disable=not progress):
        if any(c.isspace() for c in name):
            skipped[name] = "has white space in its name, which COLMAP's pairs files cannot hold"
            continue
        probe = _probe(root / name) if (root / name).is_file() else "file not found"
        if isinstance(probe, str):
            skipped[name] = probe
        else:
            found.append(name)
            sizes[name] = probe
    for name, reason in skipped.items():
        logger.warning("skipping %s: %s", name, reason)
    return ImageSet(root, found, sizes, skipped)
