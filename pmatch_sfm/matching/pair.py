"""Match one image pair end to end: dense matching, sampling, HDF5 matches and pictures."""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import visualize
from ..images import load_image
from ..metrics import homography_errors, precision_at
from ..model.pmatch import PMatch
from ..storage import check_output_avoids_inputs
from ..strict_json import write_json
from .dense import DenseMatchingConfig, sample_pair_matches
from .h5 import write_pair_matches

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PairSummary:
    """What :func:`match_pair` produced."""

    image0: str
    image1: str
    num_matches: int
    mean_certainty: float
    seconds: float
    matches: str
    pictures: list[str]
    homography_precision: dict[str, float] | None = None
    homography_median_error: float | None = None


PAIR_OUTPUTS = ("matches.h5", "matches.png", "certainty.png", "warped.png", "summary.json")
"""What :func:`match_pair` writes in its output folder."""


def check_pair_output(output: Path, image0: Path, image1: Path, homography: Path | None) -> None:
    """Refuse an output folder where :func:`match_pair` would replace one of its inputs.

    Raises:
        ValueError: one of :data:`PAIR_OUTPUTS` in ``output`` is an input or holds one.
    """
    check_output_avoids_inputs(output, PAIR_OUTPUTS, {"IMAGE0": image0, "IMAGE1": image1, "--homography": homography})


def match_pair(image0: Path, image1: Path, output: Path, model: PMatch, config: DenseMatchingConfig | None = None,
               *, seed: int = 0, homography: Path | None = None) -> PairSummary:
    """Match ``image0`` with ``image1`` and write the results into ``output``.

    Writes ``matches.h5`` (layout in :mod:`pmatch_sfm.matching.h5`, replaced if present),
    ``matches.png`` (side by side, coloured by certainty), ``certainty.png`` (both directions),
    ``warped.png`` (image 1 warped into image 0's frame) and ``summary.json``.

    Args:
        image0: the first image file.
        image1: the second image file.
        output: the folder to write into (created).
        model: the matcher.
        config: how the pair is matched, as in :func:`.dense.match_pairs` (the images are used at
            their full size: ``max_load_side`` and ``batch_size`` do not apply).
        seed: the sampling seed.
        homography: a ground-truth homography (a text file, 3 x 3, image-0 to image-1 pixels in
            COLMAP's convention); the summary then reports the matches' end-point errors.

    Returns:
        What was written, with the timing and, given a homography, the accuracy.

    Raises:
        ValueError: an output would replace an input (see :data:`PAIR_OUTPUTS`), or the
            homography is not a usable 3 x 3 matrix.
    """
    config = config or DenseMatchingConfig()
    check_pair_output(output, image0, image1, homography)
    gt_homography = read_homography(homography) if homography else None
    rgb0, rgb1 = load_image(image0), load_image(image1)
    start = time.perf_counter()
    result = model.match(rgb0, rgb1, symmetric=True, working_size=config.working_size,
                         upsample_size=config.upsample_size)
    matches = sample_pair_matches(result, rgb0, rgb1, config, seed)
    seconds = time.perf_counter() - start
    output.mkdir(parents=True, exist_ok=True)
    h5_path = output / "matches.h5"
    write_pair_matches(h5_path, image0.name, image1.name, matches, tuple(rgb0.shape[:2]),
                       tuple(rgb1.shape[:2]), overwrite=True)
    pictures = [
        visualize.save_rgb(output / "matches.png", visualize.draw_matches(rgb0, rgb1, matches)),
        visualize.save_rgb(output / "certainty.png", visualize.certainty_picture(result)),
        visualize.save_rgb(output / "warped.png", visualize.warped_support(rgb1, result)),
    ]
    accuracy = {}
    if gt_homography is not None:
        errors = homography_errors(gt_homography, matches.keypoints0.numpy().astype(np.float64),
                                   matches.keypoints1.numpy().astype(np.float64))
        accuracy = {"homography_precision": precision_at(errors),
                    "homography_median_error": float(np.median(errors)) if errors.size else None}
    summary = PairSummary(
        image0=str(image0), image1=str(image1), num_matches=len(matches),
        mean_certainty=float(matches.scores.mean()) if len(matches) else 0.0, seconds=seconds,
        matches=str(h5_path), pictures=[str(p) for p in pictures], **accuracy,
    )
    write_json(output / "summary.json", asdict(summary))
    return summary


MIN_SINGULAR_VALUE_RATIO = 1e-10
"""A homography whose smallest singular value is below this fraction of its largest is singular:
it maps the image onto a line or a point (the bundled pair's is at 4e-4; one that shifts by 5000 px
with strong perspective and a scale of 0.2 at 3e-8)."""


def read_homography(path: Path) -> np.ndarray:
    """A ground-truth homography ``(3, 3)`` from a text file (image-0 to image-1 pixels).

    Args:
        path: a text file of three rows of three numbers.

    Returns:
        The matrix, float64.

    Raises:
        ValueError: the file cannot be read, or its matrix is not 3 x 3, has NaN or infinite
            entries, or is singular or nearly so (:data:`MIN_SINGULAR_VALUE_RATIO`); the message
            names the file.
    """
    try:
        homography = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as error:
        raise ValueError(f"could not read a homography from {path}: {error}") from error
    if homography.shape != (3, 3):
        raise ValueError(f"{path} must hold a 3 x 3 matrix, got shape {homography.shape}")
    if not np.isfinite(homography).all():
        raise ValueError(f"{path} holds NaN or infinite entries; a homography must be 9 finite numbers")
    singular = np.linalg.svd(homography, compute_uv=False)
    if not singular[-1] > MIN_SINGULAR_VALUE_RATIO * singular[0]:
        raise ValueError(f"{path} holds a singular matrix (singular values {np.array2string(singular, precision=3)}); "
                         "a homography must be invertible")
    return homography
