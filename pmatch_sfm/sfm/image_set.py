"""Finding the images of a reconstruction and deciding their cameras.

Images are found recursively under a root; their names are paths relative to it with ``/``
separators (nested folders are kept, so ``a/001.jpg`` and ``b/001.jpg`` are different images).
Every candidate file is decoded once: unreadable files, and files whose header gives more
pixels than the limit (checked before decoding), are reported and skipped, never fatal.
Folders holding a ``stages.json`` are run folders of ``pmatch-sfm reconstruct`` (their pictures
are outputs, not photos) and are never searched.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
from tqdm import tqdm

from ..images import MAX_IMAGE_PIXELS, MIN_SIDE, ImageReadError, ImageTooLargeError, read_image_file
from .cameras import check_model_name, parse_params

logger = logging.getLogger(__name__)

IMAGE_EXTENSIONS = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm"})
CAMERA_MODES = ("auto", "single", "per-folder", "per-image")
RUN_FOLDER_MARKER = "stages.json"
"""A folder holding this file is a reconstruct run folder and is not searched for images."""


def is_run_folder(path: Path) -> bool:
    """Whether ``path`` is a ``pmatch-sfm reconstruct`` run folder (it holds :data:`RUN_FOLDER_MARKER`)."""
    return (Path(path) / RUN_FOLDER_MARKER).is_file()


@dataclass(frozen=True)
class CameraConfig:
    """How cameras are assigned and initialised (COLMAP's image reader options).

    Attributes:
        mode: ``single`` (one camera for all), ``per-folder``, ``per-image`` (COLMAP's own
            default), or ``auto``: one camera per group of images that have the same size and
            the same EXIF focal length (or none).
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
        check_model_name(self.model, "camera model")
        if self.params:
            parse_params(self.model, self.params, "camera params")


@dataclass(frozen=True)
class ImageSet:
    """The usable images under a folder.

    Attributes:
        root: the image folder.
        names: image names relative to ``root``, sorted.
        sizes: ``(H, W)`` of every image.
        skipped: files that were left out, with the reason.
        digests: content hash of every image file (:func:`file_digest`).
    """

    root: Path
    names: list[str]
    sizes: dict[str, tuple[int, int]]
    skipped: dict[str, str] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)


def file_digest(data: bytes | np.ndarray) -> str:
    """The content hash of an image file, by which cached results of the image are recognised.

    Args:
        data: the file's bytes.

    Returns:
        32 hexadecimal digits (BLAKE2b).
    """
    return hashlib.blake2b(data, digest_size=16).hexdigest()


def _probe(path: Path, max_pixels: int | None) -> tuple[tuple[int, int], str] | str:
    """``(H, W)`` and content hash of a decodable image of at most ``max_pixels``, or why it cannot be used."""
    try:
        image, data = read_image_file(path, max_pixels)
    except ImageTooLargeError as error:
        return f"{error.reason} (--max-image-pixels)"
    except ImageReadError as error:
        return error.reason
    h, w = image.shape[:2]
    if min(h, w) < MIN_SIDE:
        return f"too small ({w}x{h}; at least {MIN_SIDE} px per side)"
    return (h, w), file_digest(data)


def _image_files(root: Path, exclude: Path | None) -> list[str]:
    """Names of the files with an image extension under ``root``, leaving out run folders."""
    skip = Path(exclude).resolve() if exclude is not None else None
    names = []
    for folder, subfolders, files in os.walk(root):
        here = Path(folder)
        subfolders[:] = [d for d in subfolders if not is_run_folder(here / d)
                         and (skip is None or (here / d).resolve() != skip)]
        names += [(here / f).relative_to(root).as_posix() for f in files if Path(f).suffix.lower() in IMAGE_EXTENSIONS]
    return sorted(names)


def discover_images(root: Path, names: list[str] | None = None, progress: bool = True,
                    exclude: Path | None = None, max_pixels: int | None = MAX_IMAGE_PIXELS) -> ImageSet:
    """The images under ``root`` (recursive), or exactly ``names`` (relative to it) when given.

    Args:
        root: the image folder.
        names: the images to take (``None``: every image file under ``root``, leaving out run
            folders, those holding a ``stages.json``).
        progress: show a progress bar.
        exclude: a folder to leave out too (the output folder of the run being started inside
            the image folder, before it holds a ``stages.json``).
        max_pixels: files whose header gives more pixels are skipped without being decoded
            (``None``: no limit).

    Returns:
        The usable images and the skipped files with the reason.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"image folder not found: {root}")
    candidates = _image_files(root, exclude) if names is None else list(dict.fromkeys(names))
    found, sizes, digests, skipped = [], {}, {}, {}
    for name in tqdm(candidates, desc="reading images", unit="image", disable=not progress):
        if any(c in name for c in "\t\n\r"):
            skipped[name] = "has a tab or line break in its name, which pairs files cannot hold"
            continue
        probe = _probe(root / name, max_pixels) if (root / name).is_file() else "file not found"
        if isinstance(probe, str):
            skipped[name] = probe
        else:
            found.append(name)
            sizes[name], digests[name] = probe
    for name, reason in skipped.items():
        logger.warning("skipping %s: %s", name, reason)
    return ImageSet(root, found, sizes, skipped, digests)
