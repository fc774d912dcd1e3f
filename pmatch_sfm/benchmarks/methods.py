"""The matchers the benchmarks compare, behind one interface.

Every method has a ``name`` and ``match(image0, image1) -> (keypoints0, keypoints1, scores)``:
``(H, W, 3)`` uint8 RGB images in, ``(N, 2)`` float64 keypoints out in pixels of the given
images with COLMAP's convention (top-left pixel centre at (0.5, 0.5)). Dense methods also have
``dense(image0, image1)`` returning a :class:`pmatch_sfm.model.result.MatchResult`.

:func:`build_methods` builds them by name (:mod:`.method_names`): PMatch
(:class:`PMatchMethod`), COLMAP SIFT through pycolmap with COLMAP's defaults (ratio 0.8,
distance 0.7, cross-check) on the CPU (:class:`SiftMethod`), and the learned sparse peers of
:mod:`.peers` when their weights are installed.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple, Protocol

import cv2
import numpy as np
import pycolmap
import torch

from ..configuration import setting_spelling
from ..images import load_image
from ..matching.dense import DenseMatchingConfig, sample_pair_matches
from ..matching.propagation import PropagationConfig
from ..matching.selection import SelectionConfig
from ..matching.subpixel import SubpixelConfig
from ..matching.types import PairMatches
from ..model.pmatch import PMatch
from ..model.result import MatchResult
from ..model.sampling import DEFAULT_MAX_CYCLE_ERROR
from .method_names import PEERS, SIFT, check_method_name, parse_pmatch_name

logger = logging.getLogger(__name__)


class Method(Protocol):
    """A matcher the benchmarks compare (see the module docstring)."""

    name: str

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keypoints ``(N, 2)`` of ``image0`` and ``image1`` that match, and their scores ``(N,)``."""
        ...


class TimedMatches(NamedTuple):
    """A method's matches of one pair and the seconds they took."""

    keypoints0: np.ndarray
    keypoints1: np.ndarray
    scores: np.ndarray
    seconds: float


def timed_match(method: Method, image0: np.ndarray, image1: np.ndarray) -> TimedMatches | None:
    """The method's matches of a pair, timed, or ``None`` with the error logged if the method fails.

    A failing method is a result of the benchmark, not its end: the suites record it and go on.
    """
    start = time.perf_counter()
    try:
        keypoints0, keypoints1, scores = method.match(image0, image1)
    except Exception:
        logger.warning("%s failed:\n%s", method.name, traceback.format_exc())
        return None
    return TimedMatches(keypoints0, keypoints1, scores, time.perf_counter() - start)


class PMatchMethod:
    """PMatch: dense matching, then ``num`` spatially balanced samples above ``threshold``.

    ``working_size``: long side of the matching resolution (default: the weights' own);
    ``upsample_size``: long side of an extra stride-1 refinement pass (``None``: the weights'
    default, ``0``: none);
    ``max_cycle_error``: forward-backward check of the sampling (``None``: off);
    ``propagation``: neighbours' warps compete with the sampled matches (``None``: off);
    ``subpixel``: photometric refinement of the sampled matches (``None``: off);
    ``selection``: oversampling and selection by patch correlation (``None``: off);
    ``seed``: the sampling seed.
    """

    def __init__(self, weights: str | None = None, num: int = 5000, threshold: float = 0.05,
                 working_size: int | None = None, max_cycle_error: float | None = DEFAULT_MAX_CYCLE_ERROR,
                 upsample_size: int | None = None, subpixel: SubpixelConfig | None = SubpixelConfig(),
                 propagation: PropagationConfig | None = PropagationConfig(),
                 selection: SelectionConfig | None = SelectionConfig(), seed: int = 0):
        self.weights = weights
        self.model = PMatch.from_pretrained(weights).eval()
        self.name = "pmatch" if weights is None else f"pmatch:{weights}"
        if working_size:
            self.name += f"@{working_size}"
        if upsample_size is not None:
            self.name += f"-up:{upsample_size or 'off'}"
        if max_cycle_error != DEFAULT_MAX_CYCLE_ERROR:
            self.name += f"-cycle:{'off' if max_cycle_error is None else max_cycle_error}"
        if propagation != PropagationConfig():
            self.name += f"-propagation:{setting_spelling(propagation)}"
        if subpixel != SubpixelConfig():
            self.name += f"-subpixel:{setting_spelling(subpixel)}"
        if selection != SelectionConfig():
            self.name += f"-selection:{setting_spelling(selection)}"
        self.num, self.threshold, self.working_size = num, threshold, working_size
        self.max_cycle_error, self.upsample_size = max_cycle_error, upsample_size
        self.propagation, self.subpixel, self.selection, self.seed = propagation, subpixel, selection, seed

    def matching_config(self) -> DenseMatchingConfig:
        """These settings as ``pmatch-sfm reconstruct`` takes them."""
        return DenseMatchingConfig(num_matches=self.num, threshold=self.threshold, max_cycle_error=self.max_cycle_error,
                                   working_size=self.working_size, upsample_size=self.upsample_size,
                                   propagation=self.propagation, subpixel=self.subpixel, selection=self.selection)

    def dense(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        """The symmetric dense match of a pair, at these settings' resolution."""
        with torch.inference_mode():
            return self.model.match(image0, image1, symmetric=True, working_size=self.working_size,
                                    upsample_size=self.upsample_size)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sparse matches ``pmatch-sfm reconstruct`` would keep of the pair, with their certainty."""
        sparse = sample_pair_matches(self.dense(image0, image1), image0, image1, self.matching_config(), self.seed)
        return (sparse.keypoints0.numpy().astype(np.float64), sparse.keypoints1.numpy().astype(np.float64),
                sparse.scores.numpy().astype(np.float64))


class SiftMethod:
    """COLMAP SIFT (pycolmap's extractor and matcher with COLMAP's default options), CPU."""

    name = SIFT

    def __init__(self, max_features: int = 8192):
        options = pycolmap.FeatureExtractionOptions()
        options.sift.max_num_features = max_features
        self.extractor = pycolmap.FeatureExtractor.create(options, device=pycolmap.Device.cpu)
        self.matcher = pycolmap.FeatureMatcher.create(pycolmap.FeatureMatchingOptions(), device=pycolmap.Device.cpu)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """SIFT keypoints of both images matched by COLMAP's matcher (scores all 1)."""
        features = [self.extractor.extract_from_uint8_array(np.ascontiguousarray(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)))
                    for im in (image0, image1)]
        matches = self.matcher.match(features[0][0], features[0][1], features[1][0], features[1][1])
        # pycolmap's SIFT keypoints are already in COLMAP's convention (checked: a blob centred on
        # OpenCV pixel (100, 80) is detected at (100.5, 80.5)).
        points = [pycolmap.keypoints_to_matrix(f[0])[:, :2].astype(np.float64) for f in features]
        matches = np.asarray(matches, np.int64).reshape(-1, 2)
        return points[0][matches[:, 0]], points[1][matches[:, 1]], np.ones(len(matches))


def build_methods(names: Sequence[str]) -> dict[str, Method]:
    """Methods by name (:mod:`.method_names`), in the order of ``names``.

    Raises:
        ValueError: a name that is not a method's, before anything is built.
    """
    for name in names:
        check_method_name(name)
    methods: dict[str, Method] = {}
    peers = [name for name in names if name in PEERS]
    if peers:
        from .peers import peer_methods
        methods.update(peer_methods(peers))
    for name in names:
        if name == SIFT:
            methods[name] = SiftMethod()
        elif (pmatch := parse_pmatch_name(name)) is not None:
            methods[name] = PMatchMethod(pmatch.weights, **pmatch.steps)
    return {name: methods[name] for name in names}


class MethodPairMatcher:
    """A method as a :data:`pmatch_sfm.matching.dense.PairMatcher` over the images of a folder."""

    def __init__(self, method: Method, image_root: Path):
        self.method, self.image_root = method, image_root

    def __call__(self, pairs: Sequence[tuple[str, str]]) -> list[PairMatches]:
        """The method's matches of each ``(name0, name1)`` pair of images under the folder."""
        out = []
        for a, b in pairs:
            k0, k1, s = self.method.match(load_image(self.image_root / a), load_image(self.image_root / b))
            out.append(PairMatches(a, b, k0.astype(np.float32), k1.astype(np.float32), s.astype(np.float32)))
        return out
