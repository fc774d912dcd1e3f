"""The stages of a run, each skipped when ``stages.json`` records it done with the same inputs."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from ...matching.dense import (
    DenseMatchingConfig,
    PairMatcher,
    PMatchPairMatcher,
    match_pairs,
    pending_pairs,
    read_matches,
)
from ...matching.h5 import FORMAT_VERSION as MATCH_FORMAT_VERSION
from ...matching.screening import ScreeningConfig, ScreeningResult, screen_pairs
from ...matching.types import Pair, PairMatches
from ...storage import WRITE_MARGIN, require_free_space
from ...strict_json import write_json
from .. import pairs as pairing
from ..database import import_image_set, verify, write_matches
from ..image_set import ImageSet, discover_images
from ..mapping import read_models, remove_scratch_folders, run_mapping
from ..tracks import merge_matches, read_tracks, write_tracks
from .cache import StageRecord, stage_fingerprint
from .config import EXHAUSTIVE_LIMIT, PairingConfig, ReconstructConfig, ReconstructionError
from .sharding import barrier, sharded_matching
from .sift import sift_database


def room_for(output: Path, nbytes: int, what: str) -> None:
    """Check that the run folder's disk has room for ``nbytes`` (and the margin) of ``what``."""
    require_free_space(output, nbytes + WRITE_MARGIN, what)


@dataclass
class Run:
    """What the stages of one :func:`reconstruct` call share.

    Attributes:
        output: the run folder.
        config: the settings of every stage.
        stages: the record of finished stages.
        images: the input images.
        rank: this process's rank under torchrun (0 otherwise).
        world_size: the number of processes.
        overwrite: recompute every stage.
        model: the PMatch model, loaded at its first use.
        weights_id: the weights by versioned name (and official settings), for the fingerprints.
    """

    output: Path
    config: ReconstructConfig
    stages: StageRecord
    images: ImageSet
    rank: int
    world_size: int
    overwrite: bool
    model: Callable[[], Any]
    weights_id: str


def image_stage(image_root: Path, output: Path, config: ReconstructConfig, stages: StageRecord) -> ImageSet:
    """The usable images under ``image_root`` (``output`` and other run folders excluded).

    Raises:
        ReconstructionError: fewer than 2 usable images.
        ValueError: names with spaces for COLMAP's SIFT matching, whose pairs files cannot hold them.
    """
    start = time.perf_counter()
    images = discover_images(image_root, exclude=output, max_pixels=config.max_image_pixels)
    stages.seconds["images"] = round(time.perf_counter() - start, 3)
    if len(images.names) < 2:
        raise ReconstructionError(f"{image_root} has {len(images.names)} usable image(s) "
                                  f"({len(images.skipped)} skipped); a reconstruction needs at least 2")
    spaced = [n for n in images.names if any(c.isspace() for c in n)]
    if config.matcher == "sift" and spaced:
        raise ValueError(f"COLMAP's SIFT matching reads pairs files that cannot hold names with spaces, such as "
                         f"{spaced[0]!r}: rename those images, or match with pmatch")
    return images


def images_fingerprint(images: ImageSet) -> str:
    """The fingerprint of the images' names, sizes and contents."""
    return stage_fingerprint(images.names, [(images.sizes[n], images.digests[n]) for n in images.names])


def choose_pairs(images: ImageSet, config: PairingConfig,
                 descriptors: Callable[[], np.ndarray]) -> list[tuple[str, str]]:
    """The pairs to match; ``descriptors`` is called only for retrieval."""
    names = images.names
    if config.pairs_file:
        return pairing.read_pairs(Path(config.pairs_file), known=names)
    method = config.method
    if method == "auto":
        method = "exhaustive" if len(names) <= EXHAUSTIVE_LIMIT else "retrieval"
    if method == "exhaustive":
        return pairing.exhaustive_pairs(names)
    if method == "sequential":
        return pairing.sequential_pairs(names, config.window, config.loop_closure)
    return pairing.retrieval_pairs(names, descriptors(), config.top_k)


def pair_stage(run: Run) -> tuple[list[Pair], str]:
    """Choose the pairs (rank 0) into ``pairs.txt``; every rank reads them back.

    Returns:
        The pairs and the stage's fingerprint.
    """
    config, pairs_path = run.config, run.output / "pairs.txt"
    fingerprint = stage_fingerprint(images_fingerprint(run.images), asdict(config.pairing), run.weights_id,
                               Path(config.pairing.pairs_file).read_text(encoding="utf-8", errors="replace")
                               if config.pairing.pairs_file
                               and Path(config.pairing.pairs_file).is_file() else None)

    def work() -> None:
        from ..retrieval import global_descriptors
        chosen = choose_pairs(run.images, config.pairing,
                              lambda: global_descriptors(run.model(), run.images.root, run.images.names,
                                                         run.output / "global_descriptors.h5"))
        pairing.write_pairs(pairs_path, chosen)
    if run.rank == 0:
        run.stages.run("pairs", fingerprint, [pairs_path], work)
    if run.world_size > 1:
        barrier()  # the other ranks read the pairs rank 0 chose
    pairs = pairing.read_pairs(pairs_path, known=run.images.names)
    if not pairs:
        raise ReconstructionError("no image pairs to match; check the pairs file or the pairing method")
    return pairs, fingerprint


SCREENED_PAIRS = "screened_pairs.txt"
"""The pairs screening kept, in the run folder."""


def screening_stage(run: Run, pairs: list[Pair], pairs_fp: str,
                    matcher: PairMatcher | None) -> tuple[list[Pair], str]:
    """Drop the pairs a low-resolution pass finds no geometry for (if screening is on).

    Writes ``screening.json`` (every pair's verdict) and ``screened_pairs.txt`` (the kept pairs).
    The custom ``matcher`` of a test, if given, screens in place of PMatch.

    Returns:
        The kept pairs and the stage's fingerprint (``pairs`` and ``pairs_fp`` when screening is off).
    """
    config = run.config.pairing.screening
    if config is None:
        return pairs, pairs_fp
    record, kept_path = run.output / "screening.json", run.output / SCREENED_PAIRS
    fingerprint = stage_fingerprint(pairs_fp, asdict(config), run.config.matching.result_settings(), run.weights_id,
                               "custom matcher" if matcher is not None else "pmatch")

    def work() -> None:
        screener = matcher or LazyPMatch(run.model, run.images.root, screening_matching(run.config.matching, config))
        results = screen_pairs(screener, pairs, config)
        write_json(record, {"pairs": [[a, b, r.matches, r.inliers, r.kept]
                                      for (a, b), r in zip(pairs, results, strict=True)]}, indent=None)
        pairing.write_pairs(kept_path, [pair for pair, r in zip(pairs, results, strict=True) if r.kept])
    if run.rank == 0:
        run.stages.run("screening", fingerprint, [record, kept_path], work)
    if run.world_size > 1:
        barrier()
    kept = pairing.read_pairs(kept_path, known=run.images.names)
    if not kept:
        raise ReconstructionError(f"screening dropped all {len(pairs)} pairs: the images do not overlap, or "
                                  "run without --screen-pairs")
    return kept, fingerprint


def screening_matching(matching: DenseMatchingConfig, screening: ScreeningConfig) -> DenseMatchingConfig:
    """The dense matching settings of the screening pass: low resolution, no photometric steps."""
    return replace(matching, working_size=screening.working_size, upsample_size=0, propagation=None, subpixel=None,
                   selection=None, num_matches=screening.num_matches)


def read_screening(output: Path) -> list[tuple[Pair, ScreeningResult]]:
    """The verdicts of ``output/screening.json`` (empty if the run did not screen)."""
    path = Path(output) / "screening.json"
    if not path.exists():
        return []
    return [((a, b), ScreeningResult(matches, inliers, kept))
            for a, b, matches, inliers, kept in json.loads(path.read_text())["pairs"]]


def sift_database_stage(run: Run, pairs_fp: str) -> str:
    """COLMAP's SIFT extraction, matching and verification into ``database.db``; returns the fingerprint."""
    config = run.config
    pairs_path = run.output / (SCREENED_PAIRS if config.pairing.screening is not None else "pairs.txt")
    fingerprint = stage_fingerprint(pairs_fp, "sift", asdict(config.camera), config.ransac_max_error,
                                    config.min_inliers)
    run.stages.run("database", fingerprint, [run.output / "database.db"],
                   lambda: sift_database(run.output / "database.db", run.images, config.camera, pairs_path, config))
    return fingerprint


def matching_stage(run: Run, pairs: list[Pair], pairs_fp: str, matcher: PairMatcher | None) -> str | None:
    """Match the pairs into ``matches.h5`` (sharded under torchrun); returns the fingerprint.

    Returns ``None`` on the ranks other than 0, whose part ends with their shard.
    """
    config, matches_path = run.config, run.output / "matches.h5"
    images = run.images
    # The match file is keyed by the matcher's settings only: its pairs carry the content hashes
    # of their images, so other pairs or replaced images reuse what still holds.
    settings_fp = stage_fingerprint(run.weights_id, config.matching.result_settings(), MATCH_FORMAT_VERSION,
                               "custom matcher" if matcher is not None else "pmatch")
    pair_matcher = matcher or LazyPMatch(run.model, images.root, config.matching)
    if run.world_size > 1:
        sharded_matching(pairs, run.output, pair_matcher, images, config, run.rank, run.world_size, settings_fp,
                          run.overwrite)
        if run.rank != 0:
            return None
    fingerprint = stage_fingerprint(pairs_fp, settings_fp)
    run.stages.run("matching", fingerprint, [matches_path],
                   lambda: match_pairs(pairs, matches_path, pair_matcher, sizes=images.sizes, digests=images.digests,
                                       batch_size=config.matching.batch_size,
                                       overwrite=run.overwrite and run.world_size == 1, fingerprint=settings_fp),
                   is_intact=lambda: pending_pairs(pairs, matches_path, settings_fp, images.sizes,
                                                   images.digests) == 0)
    return fingerprint


def merging_stage(run: Run, pairs: list[Pair], match_fp: str) -> str:
    """Merge the matches into per-image keypoints and tracks (``tracks.h5``); returns the fingerprint."""
    matches_path, tracks_path = run.output / "matches.h5", run.output / "tracks.h5"
    fingerprint = stage_fingerprint(match_fp, asdict(run.config.merge))

    def work() -> None:
        room_for(run.output, matches_path.stat().st_size, "the merged tracks")
        write_tracks(tracks_path, merge_matches(read_matches(matches_path, pairs), run.config.merge))
    run.stages.run("merging", fingerprint, [tracks_path], work)
    return fingerprint


def database_stage(run: Run, merge_fp: str) -> str:
    """Cameras, keypoints, matches and verified geometries in ``database.db``; returns the fingerprint."""
    config, database, tracks_path = run.config, run.output / "database.db", run.output / "tracks.h5"
    min_inliers = config.verification_min_inliers()
    fingerprint = stage_fingerprint(merge_fp, asdict(config.camera), config.ransac_max_error, min_inliers)

    def work() -> None:
        # Keypoints, matches and verified inlier matches: about three times the tracks.
        room_for(run.output, 3 * tracks_path.stat().st_size, "the COLMAP database")
        ids = import_image_set(database, run.images, config.camera)
        write_matches(database, ids, read_tracks(tracks_path, run.images.names))
        verify(database, max_error=config.ransac_max_error, min_inliers=min_inliers)
    run.stages.run("database", fingerprint, [database], work)
    return fingerprint


def verified_pairs(database: Path, min_inliers: int, tried: int) -> int:
    """Pairs of ``database`` with at least ``min_inliers`` verified inliers.

    Raises:
        ReconstructionError: none (``tried`` pairs were matched).
    """
    with pycolmap.Database.open(str(database)) as db:
        verified = sum(1 for _, geometry in zip(*db.read_two_view_geometries(), strict=True)
                       if len(geometry.inlier_matches) >= min_inliers)
    if verified == 0:
        raise ReconstructionError(f"no image pair passed geometric verification with at least {min_inliers} inliers "
                                  f"({tried} pairs tried): the images do not overlap, or the matches are wrong "
                                  "(--min-inlier-share sets how many inliers a PMatch pair needs)")
    return verified


def mapping_stage(run: Run, db_fp: str, verified: int) -> list[pycolmap.Reconstruction]:
    """Sparse models in ``sparse/<i>``, largest first (read back when the stage is done).

    Raises:
        ReconstructionError: no model could be initialised.
    """
    database, sparse = run.output / "database.db", run.output / "sparse"
    models: list[pycolmap.Reconstruction] = []
    known = bool(run.config.camera.params)
    # What is refined, not how it was asked for: None and its equivalent spelled out are one setting.
    mapping = replace(run.config.mapping, refine_intrinsics=run.config.mapping.refined_intrinsics(known))

    def work() -> None:
        room_for(run.output, database.stat().st_size, "the sparse models")
        models.extend(run_mapping(database, run.images.root, sparse, mapping))
    remove_scratch_folders(run.output)  # left by a mapping that was killed
    if not run.stages.run("mapping", stage_fingerprint(db_fp, asdict(mapping)), [sparse / "0"], work):
        models.extend(read_models(sparse))
    if not models:
        raise ReconstructionError(f"mapping found no model: {verified} verified pairs, but none could "
                                  "initialise a reconstruction (too little overlap or parallax)")
    return models


class LazyPMatch:
    """A :class:`PMatchPairMatcher` whose model is loaded at the first pair (not when all pairs are cached)."""

    def __init__(self, model: Callable[[], Any], image_root: Path, config: DenseMatchingConfig):
        self.model, self.image_root, self.config = model, image_root, config
        self.matcher: PMatchPairMatcher | None = None

    def __call__(self, pairs: Sequence[Pair]) -> list[PairMatches]:  # noqa: D102
        if self.matcher is None:
            self.matcher = PMatchPairMatcher(self.model(), self.image_root, self.config)
        return self.matcher(pairs)
