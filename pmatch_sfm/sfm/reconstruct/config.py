"""The settings of :func:`~pmatch_sfm.sfm.reconstruct.reconstruct`: one frozen config per stage, nested."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ...configuration import check_positive
from ...images import MAX_IMAGE_PIXELS
from ...matching.dense import DenseMatchingConfig
from ...matching.screening import ScreeningConfig
from ...model.spec import ModelSpec
from ..image_set import CameraConfig
from ..mapping import MappingConfig
from ..tracks import MergeConfig

PAIRING_METHODS = ("auto", "exhaustive", "sequential", "retrieval")
MATCHERS = ("pmatch", "sift")
EXHAUSTIVE_LIMIT = 60
"""``auto`` pairing is exhaustive up to this many images, retrieval beyond."""


class ReconstructionError(RuntimeError):
    """The input cannot give a reconstruction (too few images, no overlap); the message says why."""


@dataclass(frozen=True)
class PairingConfig:
    """Which pairs are matched.

    Attributes:
        method: ``auto`` (exhaustive up to :data:`EXHAUSTIVE_LIMIT` images, else retrieval),
            ``exhaustive``, ``sequential`` (by name order) or ``retrieval``.
        pairs_file: a pairs file to use instead (``method`` is then ignored).
        window: sequential pairing: each frame is paired with the frames up to this many apart.
        loop_closure: sequential pairing: extra far pairs per frame, for loops (see
            :func:`pairs.sequential_pairs`).
        top_k: retrieval pairing, neighbours per image.
        screening: a low-resolution first pass that drops pairs before full matching
            (:mod:`pmatch_sfm.matching.screening`; ``None``: every pair is matched).
    """

    method: str = "auto"
    pairs_file: str | None = None
    window: int = 5
    loop_closure: int = 0
    top_k: int = 20
    screening: ScreeningConfig | None = None

    def __post_init__(self) -> None:
        if self.method not in PAIRING_METHODS:
            raise ValueError(f"pairing method {self.method!r} is not one of {', '.join(PAIRING_METHODS)}")
        for name in ("window", "top_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.loop_closure < 0:
            raise ValueError(f"loop_closure must be at least 0, got {self.loop_closure}")


MAX_SHARE_INLIERS = 1000
"""The most verified inliers that ``min_inlier_share`` asks of a pair (see
:meth:`ReconstructConfig.verification_min_inliers`)."""


@dataclass(frozen=True)
class ReconstructConfig:
    """Everything :func:`reconstruct` does, with defaults chosen on the synthetic benchmark scenes.

    Attributes:
        matcher: ``pmatch``, or ``sift``: COLMAP's SIFT through the same stages, as a baseline.
        model: the PMatch weights and device (also used by retrieval pairing).
        max_image_pixels: images with more pixels, read from the file's header before decoding,
            are skipped (``None``: no limit).
        camera: how cameras are assigned and initialised.
        pairing: which pairs are matched.
        matching: how PMatch runs on each pair.
        merge: how the pairs' matches are merged into keypoints and tracks.
        ransac_max_error: inlier threshold of the two-view verification, in pixels.
        min_inliers: verified inliers every pair needs.
        min_inlier_share: with PMatch, a pair also needs this share of ``num_matches`` as
            verified inliers, so that unrelated images, which get a few dozen chance inliers, are
            not paired (at most 1,000 inliers are asked; 0: only ``min_inliers``).
        mapping: the mapper and the adjustments after it.
    """

    matcher: str = "pmatch"
    model: ModelSpec = field(default_factory=ModelSpec)
    max_image_pixels: int | None = MAX_IMAGE_PIXELS
    camera: CameraConfig = field(default_factory=CameraConfig)
    pairing: PairingConfig = field(default_factory=PairingConfig)
    matching: DenseMatchingConfig = field(default_factory=DenseMatchingConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    ransac_max_error: float = 4.0
    min_inliers: int = 15
    min_inlier_share: float = 0.02
    mapping: MappingConfig = field(default_factory=MappingConfig)

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"matcher {self.matcher!r} is not one of {', '.join(MATCHERS)}")
        check_positive("ransac_max_error", self.ransac_max_error, "pixels")
        if self.min_inliers < 8:
            raise ValueError(f"min_inliers must be at least 8 (a fundamental matrix needs 8), got {self.min_inliers}")
        if not 0 <= self.min_inlier_share <= 1:
            raise ValueError(f"min_inlier_share must be a share in [0, 1], got {self.min_inlier_share}")
        if self.max_image_pixels is not None and self.max_image_pixels < 1:
            raise ValueError(f"max_image_pixels must be at least 1, got {self.max_image_pixels}")

    def verification_min_inliers(self) -> int:
        """The verified inliers a pair needs to be kept for mapping.

        PMatch returns matches for any pair, unrelated images too, and RANSAC finds a few dozen
        chance inliers among them, more than ``min_inliers``; a pair of overlapping views gives
        thousands. With PMatch a pair therefore also needs ``min_inlier_share`` of the matches
        asked for as inliers (100 of the default 5,000), at most :data:`MAX_SHARE_INLIERS`:
        merging and the matching grid bound what a pair keeps, whatever is asked for. COLMAP's
        SIFT returns few matches for unrelated images, and keeps ``min_inliers``.

        Returns:
            The larger of ``min_inliers`` and that share, for PMatch; ``min_inliers`` for SIFT.
        """
        if self.matcher == "sift":
            return self.min_inliers
        share = math.ceil(self.min_inlier_share * self.matching.num_matches)
        return max(self.min_inliers, min(share, MAX_SHARE_INLIERS))
