"""The data the suites read, and what to install where some is missing; nothing is downloaded.

* scikit-image's bundled images (``pip install -e ".[bench]"``): the Middlebury motorcycle
  (``real``), the astronaut (``speed``) and the benchmark photos (``homography``, ``pose``, ``sfm``);
* Debian's ``opencv-doc`` (graf1, graf3 and their homography: ``real``) and ``mate-backgrounds``
  (the rest of the benchmark photos): ``apt-get install -y opencv-doc mate-backgrounds``;
* two scenes of the repository (``sfm``), so a checkout (``pip install -e .``):
  :data:`EXAMPLE_SCENE` and :data:`PYRENDER_SCENE`.

:func:`check_data` says everything a config's suites need and do not find, before any work.
"""

from __future__ import annotations

import importlib.util
import json
import logging
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np

from ..errors import CommandFailure
from ..training.photos import BENCHMARK_STEMS, OPENCV_DOC_DATA, load_photos, photo_files
from .config import BenchmarkConfig

logger = logging.getLogger(__name__)

REPOSITORY = Path(__file__).resolve().parents[2]
EXAMPLE_SCENE = REPOSITORY / "examples" / "scene"
"""The bundled example scene: ``images/`` and their true cameras, ``ground_truth/``."""
PYRENDER_SCENE = REPOSITORY / "pipelines" / "data" / "pyrender_courtyard"
"""A scene of another renderer (pyrender): ``images/``, ``cameras.json`` (``pipelines/make_pyrender_scene.py``)."""
GRAF = OPENCV_DOC_DATA / "graf1.png", OPENCV_DOC_DATA / "graf3.png", OPENCV_DOC_DATA / "H1to3p.xml"
INSTALL_BENCH = 'pip install -e ".[bench]"'
INSTALL_OPENCV_DOC = "apt-get install -y opencv-doc"
INSTALL_PHOTOS = f"{INSTALL_BENCH} and apt-get install -y mate-backgrounds"


class MissingBenchmarkData(CommandFailure):
    """Data or a package that a suite reads is not installed; the message says what to install."""


def _scikit_image() -> str | None:
    return None if importlib.util.find_spec("skimage") else f"scikit-image ({INSTALL_BENCH})"


def _graf() -> str | None:
    missing = [path for path in GRAF if not path.is_file()]
    return f"{missing[0]} of Debian's opencv-doc ({INSTALL_OPENCV_DOC})" if missing else None


def _photos() -> str | None:
    try:
        photo_files("benchmark")
    except FileNotFoundError:
        return f"the benchmark photos ({INSTALL_PHOTOS})"
    return None


def _repository_data(path: Path) -> Callable[[], str | None]:
    def check() -> str | None:
        return None if path.exists() else f"{path} (data of the repository: run from a checkout, pip install -e .)"
    return check


def _needs(config: BenchmarkConfig) -> dict[str, tuple[Callable[[], str | None], ...]]:
    """Suite -> the checks of what it reads, for the suites of ``config``."""
    sfm = (_repository_data(EXAMPLE_SCENE),) + (() if config.quick else (_photos, _repository_data(PYRENDER_SCENE)))
    needs = {"real": (_scikit_image, _graf), "homography": () if config.photos else (_photos,), "pose": (_photos,),
             "sfm": sfm, "speed": (_scikit_image,)}
    return {suite: needs[suite] for suite in config.suites}


def check_data(config: BenchmarkConfig) -> None:
    """Make sure that what the suites of ``config`` read is installed.

    Warns where the benchmark photos are incomplete (the suites then run on fewer photos than
    the published runs).

    Raises:
        MissingBenchmarkData: naming every missing piece, the suites that need it and how to
            install it.
        FileNotFoundError: a path of the config (photos, MegaDepth, ScanNet) that does not exist.
    """
    given = [config.photos] if config.photos else []
    given += [*(config.megadepth or ()), *(config.scannet or ())]
    for path in given:
        if not Path(path).exists():
            raise FileNotFoundError(f"{path} not found")
    missing: dict[str, list[str]] = {}
    for suite, checks in _needs(config).items():
        for problem in filter(None, (check() for check in checks)):
            missing.setdefault(problem, []).append(suite)
    if missing:
        raise MissingBenchmarkData("not installed: " + "; ".join(
            f"{problem} for the {' and '.join(suites)} suite{'s' if len(suites) > 1 else ''}"
            for problem, suites in missing.items()))
    if any(check is _photos for checks in _needs(config).values() for check in checks):
        absent = sorted(BENCHMARK_STEMS - {path.stem for path in photo_files("benchmark")})
        if absent:
            logger.warning("benchmark photos %s are not installed (%s): the results are not comparable to "
                           "published runs", ", ".join(absent), INSTALL_PHOTOS)


def _skimage_data() -> ModuleType:
    """``skimage.data``."""
    if _scikit_image():
        raise MissingBenchmarkData(f"not installed: {_scikit_image()}")
    from skimage import data
    return data


def motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury motorcycle (scikit-image): left and right RGB images, the left disparity (NaN: none)."""
    return _skimage_data().stereo_motorcycle()


def astronaut() -> np.ndarray:
    """scikit-image's astronaut, RGB."""
    return _skimage_data().astronaut()


def _opencv_shift(homography: np.ndarray) -> np.ndarray:
    """A homography between OpenCV pixels (integer centres) as one between COLMAP pixels."""
    shift = np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]])
    return shift @ homography @ np.linalg.inv(shift)


def graf_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """graf1 and graf3 (opencv-doc), RGB, and the true homography from graf1 to graf3 (COLMAP pixels)."""
    if _graf():
        raise MissingBenchmarkData(f"not installed: {_graf()}")
    storage = cv2.FileStorage(str(GRAF[2]), cv2.FILE_STORAGE_READ)  # its nodes read from it: keep it open
    homography = storage.getFirstTopLevelNode().mat()
    storage.release()
    image0, image1 = (cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB) for path in GRAF[:2])
    return image0, image1, _opencv_shift(homography)


def benchmark_photos() -> list[np.ndarray]:
    """The benchmark split of :mod:`pmatch_sfm.training.photos` (never trained on), RGB."""
    if _photos():
        raise MissingBenchmarkData(f"not installed: {_photos()}")
    return load_photos(photo_files("benchmark"))


def folder_photos(folder: Path) -> list[np.ndarray]:
    """The ``.jpg`` and ``.png`` photos of a folder, in name order, RGB.

    Raises:
        FileNotFoundError: the folder has none.
    """
    files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in {".jpg", ".png"})
    if not files:
        raise FileNotFoundError(f"no .jpg or .png photos in {folder}")
    return load_photos(files)


def repository_scene(path: Path) -> Path:
    """``path``, a scene of the repository (:data:`EXAMPLE_SCENE`, :data:`PYRENDER_SCENE`).

    Raises:
        MissingBenchmarkData: it is not there (an installation without the repository).
    """
    problem = _repository_data(path)()
    if problem:
        raise MissingBenchmarkData(f"not found: {problem}")
    return path


def pyrender_ground_truth(folder: Path) -> tuple[Path, str]:
    """The ground-truth model of :data:`PYRENDER_SCENE`, written into ``folder``.

    Returns:
        ``folder``, and the scene's shared PINHOLE intrinsics as ``--camera-params`` spell them.
    """
    from ..synthetic.colmap_scenes import ground_truth_model
    from ..synthetic.rendering import Camera

    scene = repository_scene(PYRENDER_SCENE)
    views = json.loads((scene / "cameras.json").read_text())
    names = sorted(views)
    cameras = [Camera(np.array(views[n]["K"]), np.array(views[n]["R"]), np.array(views[n]["t"]),
                      cv2.imread(str(scene / "images" / n)).shape[:2]) for n in names]
    folder.mkdir(parents=True, exist_ok=True)
    ground_truth_model(cameras, names).write(str(folder))
    k = cameras[0].K
    return folder, f"{k[0, 0]:.17g},{k[1, 1]:.17g},{k[0, 2]:.17g},{k[1, 2]:.17g}"
