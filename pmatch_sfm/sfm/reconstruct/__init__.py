"""``pmatch-sfm reconstruct``: a folder of photos to COLMAP sparse models, stage by stage.

Stages and their files under the output folder::

    images      (read and check every image)
    pairs       pairs.txt
    screening   screening.json, screened_pairs.txt  (optional: pairs a low-resolution pass kept)
    matching    matches.h5          raw per-pair matches, one group per pair (resumes pair by pair)
    merging     tracks.h5           per-image merged keypoints and per-pair index matches
    database    database.db         COLMAP database, geometrically verified by pycolmap
    mapping     sparse/0, 1, ...    models, largest first (sparse/budget.json: what the mapper saw)
    report      summary.json, pictures/

``stages.json`` records a fingerprint of each finished stage (its settings, the content of the
images, and those of the stages before it); rerunning skips a stage whose outputs exist with the
same fingerprint, so an interrupted run continues and a changed setting or a replaced image
recomputes only what depends on it. The match cache is checked pair by pair (content hashes of
both images, a checksum of the arrays), so a replaced image re-matches only its own pairs and a
damaged entry is matched again. With
``matcher="sift"`` the matching, merging and database stages are replaced by COLMAP's SIFT
extraction and matching on the same pairs.
"""

from .config import (
    EXHAUSTIVE_LIMIT,
    MATCHERS,
    MAX_SHARE_INLIERS,
    PAIRING_METHODS,
    PairingConfig,
    ReconstructConfig,
    ReconstructionError,
)
from .report import MatchedShard, ModelStats, ReconstructionResult, intrinsics_summary
from .run import RUN_ENTRIES, check_inputs, reconstruct
from .stages import read_screening, screening_matching

__all__ = ["EXHAUSTIVE_LIMIT", "MATCHERS", "MAX_SHARE_INLIERS", "PAIRING_METHODS", "RUN_ENTRIES", "MatchedShard",
           "ModelStats", "PairingConfig", "ReconstructConfig", "ReconstructionError", "ReconstructionResult",
           "check_inputs", "intrinsics_summary", "read_screening", "reconstruct",
           "screening_matching"]
