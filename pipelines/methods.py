"""The matchers the benchmarks compare, behind one interface.

Every method has a ``name`` and ``match(image0, image1) -> (keypoints0, keypoints1, scores)``:
``(H, W, 3)`` uint8 RGB images in, ``(N, 2)`` float64 keypoints out in pixels of the given
images with COLMAP's convention (top-left pixel centre at (0.5, 0.5)). Dense methods also have
``dense(image0, image1)`` returning a :class:`pmatch_sfm.model.result.MatchResult`.

* ``pmatch`` / ``pmatch:<weights>``: this project, shipped weights by name or a checkpoint path;
  suffixes ``-propagation:<spelling>``, ``-subpixel:<spelling>`` and ``-selection:<spelling>`` set
  the propagation, the sub-pixel refinement and the selection as ``--propagation``,
  ``--subpixel`` and ``--selection`` do (``pmatch-propagation:off``,
  ``pmatch:<weights>-subpixel:5:0.7:0.8``, ``pmatch-propagation:off-subpixel:off-selection:off``);
* ``sift``: COLMAP's SIFT extraction and matching through pycolmap, with COLMAP's defaults
  (ratio 0.8, distance 0.7, cross-check), on the CPU;
* the learned sparse peers of :mod:`pipelines.peers` (``aliked-lightglue``, ``disk-lightglue``,
  ``xfeat-lighterglue``), when their weights are installed.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from typing import Protocol

import cv2
import numpy as np
import pycolmap
import torch

from pmatch_sfm.configuration import parse_setting, setting_spelling
from pmatch_sfm.matching.dense import DenseMatchingConfig, sample_pair_matches
from pmatch_sfm.matching.propagation import PropagationConfig
from pmatch_sfm.matching.selection import SelectionConfig
from pmatch_sfm.matching.subpixel import SubpixelConfig
from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.model.pmatch import PMatch
from pmatch_sfm.model.result import MatchResult
from pmatch_sfm.model.sampling import DEFAULT_MAX_CYCLE_ERROR


class Method(Protocol):
    name: str

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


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
        with torch.inference_mode():
            return self.model.match(image0, image1, symmetric=True, working_size=self.working_size,
                                    upsample_size=self.upsample_size)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sparse = sample_pair_matches(self.dense(image0, image1), image0, image1, self.matching_config(), self.seed)
        return (sparse.keypoints0.numpy().astype(np.float64), sparse.keypoints1.numpy().astype(np.float64),
                sparse.scores.numpy().astype(np.float64))


class SiftMethod:
    """COLMAP SIFT (pycolmap's extractor and matcher with COLMAP's default options), CPU."""

    name = "sift"

    def __init__(self, max_features: int = 8192):
        options = pycolmap.FeatureExtractionOptions()
        options.sift.max_num_features = max_features
        self.extractor = pycolmap.FeatureExtractor.create(options, device=pycolmap.Device.cpu)
        self.matcher = pycolmap.FeatureMatcher.create(pycolmap.FeatureMatchingOptions(), device=pycolmap.Device.cpu)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        features = [self.extractor.extract_from_uint8_array(np.ascontiguousarray(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)))
                    for im in (image0, image1)]
        matches = self.matcher.match(features[0][0], features[0][1], features[1][0], features[1][1])
        # pycolmap's SIFT keypoints are already in COLMAP's convention (checked: a blob centred on
        # OpenCV pixel (100, 80) is detected at (100.5, 80.5)).
        points = [pycolmap.keypoints_to_matrix(f[0])[:, :2].astype(np.float64) for f in features]
        matches = np.asarray(matches, np.int64).reshape(-1, 2)
        return points[0][matches[:, 0]], points[1][matches[:, 1]], np.ones(len(matches))


_PMATCH_SUFFIXES = {name: functools.partial(parse_setting, cls) for name, cls in
                    (("propagation", PropagationConfig), ("subpixel", SubpixelConfig), ("selection", SelectionConfig))}


def _split_pmatch_name(name: str) -> tuple[str, dict[str, str]]:
    """``pmatch[:<weights>]`` and the spelling of each ``-<step>:<spelling>`` suffix."""
    base, *suffixes = re.split(f"-({'|'.join(_PMATCH_SUFFIXES)}):", name)
    steps = suffixes[::2]
    if len(set(steps)) < len(steps):
        raise ValueError(f"method {name!r} sets a step twice")
    return base, dict(zip(steps, suffixes[1::2], strict=True))


def _is_pmatch(name: str) -> bool:
    base, _ = _split_pmatch_name(name)
    return base == "pmatch" or base.startswith("pmatch:")


def _pmatch_method(name: str) -> PMatchMethod:
    """``pmatch[:<weights>][-propagation:<spelling>][-subpixel:<spelling>][-selection:<spelling>]``
    (see the module docstring)."""
    base, spellings = _split_pmatch_name(name)
    try:
        steps = {step: _PMATCH_SUFFIXES[step](spelling) for step, spelling in spellings.items()}
    except ValueError as error:
        raise ValueError(f"method {name!r}: {error}") from None
    return PMatchMethod(base.partition(":")[2] or None, **steps)


def build_methods(names: Sequence[str]) -> dict[str, Method]:
    """Methods by name (see the module docstring); unknown names are a ``ValueError``."""
    methods: dict[str, Method] = {}
    peers = [n for n in names if not (n == "sift" or _is_pmatch(n))]
    if peers:
        from .peers import peer_methods
        methods.update(peer_methods(peers))
    for name in names:
        if name == "sift":
            methods[name] = SiftMethod()
        elif _is_pmatch(name):
            methods[name] = _pmatch_method(name)
    return {name: methods[name] for name in names}


class MethodPairMatcher:
    """A method as a :data:`pmatch_sfm.matching.dense.PairMatcher` over images of a folder."""

    def __init__(self, method: Method, image_root):
        from pmatch_sfm.images import load_image
        self.method, self.image_root, self.load = method, image_root, load_image

    def __call__(self, pairs):
        out = []
        for a, b in pairs:
            k0, k1, s = self.method.match(self.load(self.image_root / a), self.load(self.image_root / b))
            out.append(PairMatches(a, b, k0.astype(np.float32), k1.astype(np.float32), s.astype(np.float32)))
        return out
