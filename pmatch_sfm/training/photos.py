"""Photos the data engine may use, split so that no benchmark image is ever trained on.

Sources (all installable offline, none downloaded at run time):

* scikit-image's bundled images (``pip install scikit-image``): astronaut, brick, camera,
  chelsea, coins, grass, gravel, hubble_deep_field, ihc, moon, page, retina, rocket, text;
* Debian's ``mate-backgrounds`` photos (``apt-get install mate-backgrounds``):
  ``/usr/share/backgrounds/mate/nature/*.jpg`` and ``abstract/Elephants.jpg``;
* single photos among Debian's OpenCV examples (``apt-get install opencv-doc``, in
  ``/usr/share/doc/opencv-doc/examples/data``): apple, baboon, building, butterfly, fruits, home,
  messi5, orange, smarties, squirrel_cls, starry_night, stuff. Its image pairs (graf, aloe,
  leuven, aero, rubberwhale, basketball, the calibration views) are not sources.

Splits (by file stem):

* ``val``: Blinds, astronaut: checkpoint selection only;
* ``benchmark``: Storm, GreenMeadow, Wood, RainDrops, rocket, chelsea, and coffee (the
  bundled example): reserved for benchmarks and examples, never used for training or selection;
* ``train``: every other photo found.

scikit-image's stereo_motorcycle (Middlebury) and OpenCV's graf images are benchmark data and
are not sources at all: the benchmark reads them from their packages itself.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

logger = logging.getLogger(__name__)

SKIMAGE_PHOTOS = ("astronaut", "brick", "camera", "chelsea", "coins", "grass", "gravel",
                  "hubble_deep_field", "ihc", "moon", "page", "retina", "rocket", "text", "coffee")
DEBIAN_PHOTO_GLOBS = ("/usr/share/backgrounds/mate/nature/*.jpg",
                      "/usr/share/backgrounds/mate/abstract/Elephants.jpg")
OPENCV_DOC_DATA = Path("/usr/share/doc/opencv-doc/examples/data")
OPENCV_DOC_PHOTOS = ("apple.jpg", "baboon.jpg", "building.jpg", "butterfly.jpg", "fruits.jpg", "home.jpg",
                     "messi5.jpg", "orange.jpg", "smarties.png", "squirrel_cls.jpg", "starry_night.jpg", "stuff.jpg")
VAL_STEMS = frozenset({"Blinds", "astronaut"})
BENCHMARK_STEMS = frozenset({"Storm", "GreenMeadow", "Wood", "RainDrops", "rocket", "chelsea", "coffee"})
SPLITS = ("train", "val", "benchmark")


def _skimage_files() -> list[Path]:
    try:
        import skimage
    except ImportError:
        return []
    folder = Path(skimage.__file__).resolve().parent / "data"
    files = []
    for stem in SKIMAGE_PHOTOS:
        files += sorted(folder.glob(f"{stem}.*"))
    return [f for f in files if f.suffix.lower() in (".png", ".jpg")]


def _debian_files() -> list[Path]:
    files: list[Path] = []
    for pattern in DEBIAN_PHOTO_GLOBS:
        root = Path(pattern).parent
        files += sorted(root.glob(Path(pattern).name)) if root.is_dir() else []
    return files + [OPENCV_DOC_DATA / name for name in OPENCV_DOC_PHOTOS if (OPENCV_DOC_DATA / name).is_file()]


def split_of(path: Path) -> str:
    """The split (``train``, ``val`` or ``benchmark``) a photo belongs to."""
    if path.stem in BENCHMARK_STEMS:
        return "benchmark"
    return "val" if path.stem in VAL_STEMS else "train"


def photo_files(split: str) -> list[Path]:
    """Installed photos of one split, in a fixed order.

    Raises ``FileNotFoundError`` with install instructions if none are installed.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    files = [f for f in _skimage_files() + _debian_files() if split_of(f) == split]
    if not files:
        raise FileNotFoundError(
            f"no {split} photos installed: `pip install scikit-image` and/or "
            "`apt-get install mate-backgrounds opencv-doc` provide the training photos"
        )
    return files


def load_photos(files: list[Path], max_side: int = 1280) -> list[np.ndarray]:
    """Read photos as RGB uint8, downscaled (area) so that the long side is at most ``max_side``."""
    photos = []
    for path in files:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            logger.warning("skipping unreadable photo %s", path)
            continue
        scale = max_side / max(image.shape[:2])
        if scale < 1:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        photos.append(np.ascontiguousarray(image[..., ::-1]))
    if not photos:
        raise FileNotFoundError(f"none of {len(files)} photos could be read")
    return photos
