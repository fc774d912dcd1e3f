"""Pair screening: a cheap first pass that drops pairs before full-resolution dense matching.

Exhaustive pairing of N images asks for N(N-1)/2 dense matches, many of which, in a scene walked
around or through, are between images that see little or nothing in common. Screening runs a
pair matcher at a low working size (by default PMatch at :data:`SCREENING_WORKING_SIZE` pixels,
no upsample pass, no sub-pixel refinement, :data:`SCREENING_MATCHES` sampled matches) and keeps
a pair if enough of its matches agree with one epipolar geometry (OpenCV RANSAC on the
fundamental matrix, in the original images' pixels). A dropped pair is never matched, so the
threshold sits well below what verification and mapping need; each dropped pair records why:
too few confident matches to try, or too few of them consistent with one geometry.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from tqdm import tqdm

from ..configuration import check_positive
from .types import Pair, PairMatches

SCREENING_WORKING_SIZE = 256
"""Long side of the screening pass's working resolution."""
SCREENING_MATCHES = 1000
"""Matches the screening pass samples per pair."""


@dataclass(frozen=True)
class ScreeningConfig:
    """Settings of the screening pass.

    Attributes:
        working_size: long side of the low-resolution matching pass.
        num_matches: matches sampled per pair.
        min_inliers: epipolar RANSAC inliers a pair needs to go on to full matching.
        ransac_threshold: RANSAC inlier distance in pixels of the original images.
    """

    working_size: int = SCREENING_WORKING_SIZE
    num_matches: int = SCREENING_MATCHES
    min_inliers: int = 50
    ransac_threshold: float = 4.0

    def __post_init__(self) -> None:
        if self.min_inliers < 8:
            raise ValueError(f"min_inliers must be at least 8 (a fundamental matrix needs 8), got {self.min_inliers}")
        if self.num_matches < self.min_inliers:
            raise ValueError(f"num_matches ({self.num_matches}) must be at least min_inliers ({self.min_inliers})")
        check_positive("ransac_threshold", self.ransac_threshold, "pixels")


@dataclass(frozen=True)
class ScreeningResult:
    """The screening verdict on one pair.

    Attributes:
        matches: matches the low-resolution pass returned.
        inliers: of those, the epipolar RANSAC inliers (0 when too few matches to try).
        kept: whether the pair goes on to full matching.
    """

    matches: int
    inliers: int
    kept: bool

    @property
    def reason(self) -> str | None:
        """Why the pair was dropped (``None`` if kept)."""
        if self.kept:
            return None
        return "too few confident matches" if self.inliers == 0 else "too few epipolar inliers"


def epipolar_inliers(matches: PairMatches, threshold: float, seed: int = 0) -> int:
    """Inliers of an OpenCV RANSAC fundamental matrix fitted to ``matches`` (0 below 8 matches)."""
    if len(matches.scores) < 8:
        return 0
    cv2.setRNGSeed(seed)
    _, mask = cv2.findFundamentalMat(matches.keypoints0.astype(np.float64), matches.keypoints1.astype(np.float64),
                                     cv2.FM_RANSAC, threshold, 0.999, 2000)
    return 0 if mask is None else int(mask.sum())


def judge(matches: PairMatches, config: ScreeningConfig = ScreeningConfig()) -> ScreeningResult:
    """The verdict on one pair from its low-resolution matches."""
    count = len(matches.scores)
    if count < config.min_inliers:
        return ScreeningResult(count, 0, False)
    inliers = epipolar_inliers(matches, config.ransac_threshold)
    return ScreeningResult(count, inliers, inliers >= config.min_inliers)


def screen_pairs(matcher, pairs: Sequence[Pair], config: ScreeningConfig = ScreeningConfig(),
                 progress: bool = True) -> list[ScreeningResult]:
    """The verdict on every pair, in order.

    Args:
        matcher: a :data:`~pmatch_sfm.matching.dense.PairMatcher` set up for the screening pass
            (low working size; see :data:`SCREENING_WORKING_SIZE`).
        pairs: the candidate pairs.
        config: the thresholds.
        progress: show a progress bar.
    """
    return [judge(matcher([pair])[0], config)
            for pair in tqdm(pairs, desc="screening pairs", unit="pair", disable=not progress)]


def dropped_reasons(results: Iterable[ScreeningResult]) -> dict[str, int]:
    """How many pairs were dropped for each reason."""
    return dict(Counter(result.reason for result in results if result.reason is not None))
