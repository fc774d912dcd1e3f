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

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import h5py
import numpy as np
import pycolmap

from .. import visualize
from ..configuration import check_positive
from ..devices import resolve_device
from ..images import MAX_IMAGE_PIXELS
from ..matching.dense import (
    DenseMatchingConfig,
    PairMatcher,
    PMatchPairMatcher,
    match_pairs,
    merge_match_files,
    pending_pairs,
    read_matches,
    shard_of,
)
from ..matching.h5 import FORMAT_VERSION as MATCH_FORMAT_VERSION
from ..matching.h5 import image_key, pair_key
from ..matching.screening import ScreeningConfig, ScreeningResult, dropped_reasons, screen_pairs
from ..matching.types import Pair
from ..storage import (
    LOCK_FILE,
    WRITE_MARGIN,
    check_output_avoids_inputs,
    check_output_folder,
    folder_lock,
    require_free_space,
)
from ..strict_json import write_json
from ..weights import DEFAULT as DEFAULT_WEIGHTS
from ..weights import resolve_weights
from . import pairs as pairing
from .database import camera_batches, import_image_set, reader_options, two_view_options, verify, write_matches
from .evaluate import pose_errors
from .image_set import IMAGE_EXTENSIONS, CameraConfig, ImageSet, discover_images, is_run_folder
from .mapping import (
    INTRINSICS,
    MappingConfig,
    read_budget_report,
    read_model,
    read_models,
    remove_scratch_folders,
    run_mapping,
)
from .pictures import top_view_picture, track_length_picture
from .tracks import MergeConfig, MergedMatches, merge_matches

logger = logging.getLogger(__name__)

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
        window, loop_closure: sequential pairing (see :func:`pairs.sequential_pairs`).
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
    """Everything :func:`reconstruct` does, with defaults chosen on the synthetic benchmark scenes."""

    matcher: str = "pmatch"
    weights: str | None = None
    official_settings: str | None = None
    device: str | None = None
    max_image_pixels: int | None = MAX_IMAGE_PIXELS  # larger images are skipped, from their header
    camera: CameraConfig = field(default_factory=CameraConfig)
    pairing: PairingConfig = field(default_factory=PairingConfig)
    matching: DenseMatchingConfig = field(default_factory=DenseMatchingConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    ransac_max_error: float = 4.0  # verification inlier threshold, pixels
    min_inliers: int = 15  # verified inliers a pair needs
    min_inlier_share: float = 0.02  # and, with PMatch, this share of num_matches (see verification_min_inliers)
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


def _fingerprint(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


class _Stages:
    """``stages.json``: fingerprints of finished stages, and wall time of the stages of this run."""

    def __init__(self, output: Path, overwrite: bool):
        self.path = output / "stages.json"
        self.done: dict[str, str] = {}
        if self.path.exists() and not overwrite:
            try:
                self.done = json.loads(self.path.read_text())
            except json.JSONDecodeError:
                logger.warning("%s is corrupt; every stage runs again", self.path)
        self.seconds: dict[str, float] = {}

    def run(self, name: str, fingerprint: str, outputs: list[Path], work: Callable[[], Any],
            is_intact: Callable[[], bool] | None = None) -> bool:
        """Run ``work`` unless the stage is done with this fingerprint; True if it ran.

        Args:
            name: the stage.
            fingerprint: its settings and inputs.
            outputs: files a finished stage leaves; the stage runs again if one is missing.
            work: what the stage does.
            is_intact: checks a finished stage's outputs in depth; the stage runs again if false.

        Returns:
            Whether ``work`` ran.
        """
        if (self.done.get(name) == fingerprint and all(p.exists() for p in outputs)
                and (is_intact is None or is_intact())):
            logger.info("%s: done earlier, skipped", name)
            self.seconds[name] = 0.0
            return False
        self.done.pop(name, None)
        self._save()
        start = time.perf_counter()
        work()
        self.seconds[name] = round(time.perf_counter() - start, 3)
        self.done[name] = fingerprint
        self._save()
        return True

    def _save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        write_json(tmp, self.done)
        os.replace(tmp, self.path)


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


def write_tracks(path: Path, merged: MergedMatches) -> None:
    """``tracks.h5``: groups ``keypoints/<name>`` ``(K, 2)`` and ``matches/<pair key>`` ``(M, 2)``."""
    tmp = path.with_suffix(".tmp")
    with h5py.File(tmp, "w") as f:
        for name, points in merged.keypoints.items():
            f.create_dataset(f"keypoints/{image_key(name)}", data=points)
        for (a, b), matches in merged.matches.items():
            dataset = f.create_dataset(f"matches/{pair_key(a, b)}", data=matches)
            dataset.attrs.update({"name0": a, "name1": b})
    os.replace(tmp, path)


def read_tracks(path: Path, names: list[str]) -> MergedMatches:
    """Inverse of :func:`write_tracks` for the images ``names``."""
    keypoints, matches = {}, {}
    with h5py.File(path, "r") as f:
        for name in names:
            key = f"keypoints/{image_key(name)}"
            if key in f:
                keypoints[name] = f[key][()]
        for dataset in f["matches"].values() if "matches" in f else []:
            matches[(dataset.attrs["name0"], dataset.attrs["name1"])] = dataset[()]
    return MergedMatches(keypoints, {}, matches, {})


def _sift_database(database: Path, images: ImageSet, camera: CameraConfig, pairs_path: Path,
                   config: ReconstructConfig) -> None:
    """COLMAP SIFT extraction and matching of the same pairs, verified with the same RANSAC."""
    if database.exists():
        database.unlink()
    for mode, names in camera_batches(images, camera):
        pycolmap.extract_features(str(database), str(images.root), names, mode, reader_options(camera),
                                  device=pycolmap.Device.cpu)
    pairing_options = pycolmap.ImportedPairingOptions()
    pairing_options.match_list_path = pairs_path
    geometry = two_view_options(config.ransac_max_error, config.min_inliers)
    pycolmap.match_image_pairs(str(database), pairing_options=pairing_options, verification_options=geometry,
                               device=pycolmap.Device.cpu)


def _model_stats(model: pycolmap.Reconstruction) -> dict[str, float | int]:
    return {"registered_images": model.num_reg_images(), "points": model.num_points3D(),
            "mean_track_length": round(float(model.compute_mean_track_length()), 3),
            "mean_reprojection_error": round(float(model.compute_mean_reprojection_error()), 4),
            "observations": model.compute_num_observations()}


def models_stats(per_model: list[dict[str, float | int]]) -> dict[str, float | int]:
    """The statistics of every model together, from those of each (:func:`_model_stats`).

    Args:
        per_model: the statistics of each model of a run (each image is registered in at most one).

    Returns:
        Registered images, points and observations summed over the models; the mean track
        length and reprojection error over all their observations.
    """
    points, observations = sum(s["points"] for s in per_model), sum(s["observations"] for s in per_model)
    error = sum(s["mean_reprojection_error"] * s["observations"] for s in per_model)
    return {"registered_images": sum(s["registered_images"] for s in per_model), "points": points,
            "mean_track_length": round(observations / points, 3) if points else 0.0,
            "mean_reprojection_error": round(error / observations, 4) if observations else 0.0,
            "observations": observations}


def _distributed() -> tuple[int, int]:
    """``(rank, world_size)`` under torchrun, ``(0, 1)`` otherwise."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


RUN_ENTRIES = ("stages.json", "stages.tmp", "pairs.txt", "screening.json", "screened_pairs.txt", "matches*.h5*",
               "tracks.h5", "tracks.tmp", "database.db*", "sparse", ".mapping-*", "summary.json", "pictures",
               "global_descriptors.h5", LOCK_FILE)
"""What a run writes in its folder (names or patterns); nothing else there is touched."""


def check_inputs(config: ReconstructConfig, image_root: Path, output: Path, ground_truth: Path | None,
                 custom_matcher: bool) -> None:
    """Check every setting and input file that a later stage would read, before any stage runs.

    Args:
        config: the run's settings.
        image_root: the image folder.
        output: the run folder; it may lie inside the image folder (it is then not searched for
            images), but it may not be the image folder, and none of what it writes
            (:data:`RUN_ENTRIES`) may be or hold an input.
        ground_truth: the ground-truth model, if given.
        custom_matcher: the caller brings its own pair matcher (PMatch weights are not needed).

    Raises:
        ValueError: a bad camera model or parameter list, an unknown or unavailable ``--device``,
            or a run folder that would write into an input.
        FileNotFoundError: a missing pairs file, ground-truth model or weights file.
    """
    weights = config.weights if config.weights and Path(config.weights).is_file() else None
    inputs = {"the image folder": image_root, "the ground-truth model": ground_truth,
              "the pairs file": config.pairing.pairs_file, "the weights file": weights}
    check_output_avoids_inputs(output, RUN_ENTRIES, inputs, may_nest_in=("the image folder",))
    check_no_images_hidden(image_root, output)
    reader_options(config.camera)
    if config.device is not None:
        resolve_device(config.device)
    if config.pairing.pairs_file and not Path(config.pairing.pairs_file).is_file():
        raise FileNotFoundError(f"pairs file not found: {config.pairing.pairs_file}")
    if ground_truth is not None:
        read_model(ground_truth)
    if (config.matcher == "pmatch" and not custom_matcher) or config.pairing.method in ("auto", "retrieval"):
        resolve_weights(config.weights)


def check_no_images_hidden(image_root: Path, output: Path) -> None:
    """Refuse a new run folder inside the image folder that already holds image files.

    A run folder is never searched for images, so the images in it would silently drop out of
    the reconstruction.

    Args:
        image_root: the image folder.
        output: the run folder.

    Raises:
        ValueError: ``output`` lies inside ``image_root``, is not a run folder yet and holds images.
    """
    out = Path(output).resolve()
    if not out.is_dir() or is_run_folder(out) or Path(image_root).resolve() not in out.parents:
        return
    hidden = [p for p in out.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS]
    if hidden:
        raise ValueError(f"-o {output} holds {len(hidden)} images of the image folder {image_root} (e.g. "
                         f"{hidden[0].name}), which a run folder there would leave out; choose an empty or a new "
                         "folder")


def _room_for(output: Path, nbytes: int, what: str) -> None:
    """Check that the run folder's disk has room for ``nbytes`` (and the margin) of ``what``."""
    require_free_space(output, nbytes + WRITE_MARGIN, what)


@dataclass
class _Run:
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
    stages: _Stages
    images: ImageSet
    rank: int
    world_size: int
    overwrite: bool
    model: Callable[[], Any]
    weights_id: str


def image_stage(image_root: Path, output: Path, config: ReconstructConfig, stages: _Stages) -> ImageSet:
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


def _images_fingerprint(images: ImageSet) -> str:
    return _fingerprint(images.names, [(images.sizes[n], images.digests[n]) for n in images.names])


def pair_stage(run: _Run) -> tuple[list[Pair], str]:
    """Choose the pairs (rank 0) into ``pairs.txt``; every rank reads them back.

    Returns:
        The pairs and the stage's fingerprint.
    """
    config, pairs_path = run.config, run.output / "pairs.txt"
    fingerprint = _fingerprint(_images_fingerprint(run.images), asdict(config.pairing), run.weights_id,
                               Path(config.pairing.pairs_file).read_text(encoding="utf-8", errors="replace")
                               if config.pairing.pairs_file
                               and Path(config.pairing.pairs_file).is_file() else None)

    def work() -> None:
        from .retrieval import global_descriptors
        chosen = choose_pairs(run.images, config.pairing,
                              lambda: global_descriptors(run.model(), run.images.root, run.images.names,
                                                         run.output / "global_descriptors.h5"))
        pairing.write_pairs(pairs_path, chosen)
    if run.rank == 0:
        run.stages.run("pairs", fingerprint, [pairs_path], work)
    if run.world_size > 1:
        _barrier()  # the other ranks read the pairs rank 0 chose
    pairs = pairing.read_pairs(pairs_path, known=run.images.names)
    if not pairs:
        raise ReconstructionError("no image pairs to match; check the pairs file or the pairing method")
    return pairs, fingerprint


SCREENED_PAIRS = "screened_pairs.txt"
"""The pairs screening kept, in the run folder."""


def screening_stage(run: _Run, pairs: list[Pair], pairs_fp: str,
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
    fingerprint = _fingerprint(pairs_fp, asdict(config), run.config.matching.result_settings(), run.weights_id,
                               "custom matcher" if matcher is not None else "pmatch")

    def work() -> None:
        screener = matcher or _LazyPMatch(run.model, run.images.root, screening_matching(run.config.matching, config))
        results = screen_pairs(screener, pairs, config)
        write_json(record, {"pairs": [[a, b, r.matches, r.inliers, r.kept]
                                      for (a, b), r in zip(pairs, results, strict=True)]}, indent=None)
        pairing.write_pairs(kept_path, [pair for pair, r in zip(pairs, results, strict=True) if r.kept])
    if run.rank == 0:
        run.stages.run("screening", fingerprint, [record, kept_path], work)
    if run.world_size > 1:
        _barrier()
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


def sift_database_stage(run: _Run, pairs_fp: str) -> str:
    """COLMAP's SIFT extraction, matching and verification into ``database.db``; returns the fingerprint."""
    config = run.config
    pairs_path = run.output / (SCREENED_PAIRS if config.pairing.screening is not None else "pairs.txt")
    fingerprint = _fingerprint(pairs_fp, "sift", asdict(config.camera), config.ransac_max_error, config.min_inliers)
    run.stages.run("database", fingerprint, [run.output / "database.db"],
                   lambda: _sift_database(run.output / "database.db", run.images, config.camera, pairs_path, config))
    return fingerprint


def matching_stage(run: _Run, pairs: list[Pair], pairs_fp: str, matcher: PairMatcher | None) -> str | None:
    """Match the pairs into ``matches.h5`` (sharded under torchrun); returns the fingerprint.

    Returns ``None`` on the ranks other than 0, whose part ends with their shard.
    """
    config, matches_path = run.config, run.output / "matches.h5"
    images = run.images
    # The match file is keyed by the matcher's settings only: its pairs carry the content hashes
    # of their images, so other pairs or replaced images reuse what still holds.
    settings_fp = _fingerprint(run.weights_id, config.matching.result_settings(), MATCH_FORMAT_VERSION,
                               "custom matcher" if matcher is not None else "pmatch")
    pair_matcher = matcher or _LazyPMatch(run.model, images.root, config.matching)
    if run.world_size > 1:
        _sharded_matching(pairs, run.output, pair_matcher, images, config, run.rank, run.world_size, settings_fp,
                          run.overwrite)
        if run.rank != 0:
            return None
    fingerprint = _fingerprint(pairs_fp, settings_fp)
    run.stages.run("matching", fingerprint, [matches_path],
                   lambda: match_pairs(pairs, matches_path, pair_matcher, sizes=images.sizes, digests=images.digests,
                                       batch_size=config.matching.batch_size,
                                       overwrite=run.overwrite and run.world_size == 1, fingerprint=settings_fp),
                   is_intact=lambda: pending_pairs(pairs, matches_path, settings_fp, images.sizes,
                                                   images.digests) == 0)
    return fingerprint


def merging_stage(run: _Run, pairs: list[Pair], match_fp: str) -> str:
    """Merge the matches into per-image keypoints and tracks (``tracks.h5``); returns the fingerprint."""
    matches_path, tracks_path = run.output / "matches.h5", run.output / "tracks.h5"
    fingerprint = _fingerprint(match_fp, asdict(run.config.merge))

    def work() -> None:
        _room_for(run.output, matches_path.stat().st_size, "the merged tracks")
        write_tracks(tracks_path, merge_matches(read_matches(matches_path, pairs), run.config.merge))
    run.stages.run("merging", fingerprint, [tracks_path], work)
    return fingerprint


def database_stage(run: _Run, merge_fp: str) -> str:
    """Cameras, keypoints, matches and verified geometries in ``database.db``; returns the fingerprint."""
    config, database, tracks_path = run.config, run.output / "database.db", run.output / "tracks.h5"
    min_inliers = config.verification_min_inliers()
    fingerprint = _fingerprint(merge_fp, asdict(config.camera), config.ransac_max_error, min_inliers)

    def work() -> None:
        # Keypoints, matches and verified inlier matches: about three times the tracks.
        _room_for(run.output, 3 * tracks_path.stat().st_size, "the COLMAP database")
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


def mapping_stage(run: _Run, db_fp: str, verified: int) -> list[pycolmap.Reconstruction]:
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
        _room_for(run.output, database.stat().st_size, "the sparse models")
        models.extend(run_mapping(database, run.images.root, sparse, mapping))
    remove_scratch_folders(run.output)  # left by a mapping that was killed
    if not run.stages.run("mapping", _fingerprint(db_fp, asdict(mapping)), [sparse / "0"], work):
        models.extend(read_models(sparse))
    if not models:
        raise ReconstructionError(f"mapping found no model: {verified} verified pairs, but none could "
                                  "initialise a reconstruction (too little overlap or parallax)")
    return models


def reconstruct(image_root: Path, output: Path, config: ReconstructConfig = ReconstructConfig(), *,
                ground_truth: Path | None = None, overwrite: bool = False,
                matcher: PairMatcher | None = None) -> dict[str, Any]:
    """Run every stage; returns (and writes) ``summary.json``.

    The stages (images, pairs, matching, merging, database, mapping, report) are the functions
    above; each skips its work when ``stages.json`` records it as done with the same inputs and
    settings (its fingerprint chains those of the stages before it).

    Args:
        image_root: folder of images (searched recursively).
        output: run folder; rerunning with the same folder resumes.
        config: the settings of every stage.
        ground_truth: a COLMAP model of the true cameras (images matched by name) to report the
            pose errors against.
        overwrite: recompute every stage, matches included.
        matcher: a pair matcher to use instead of PMatch (tests use a ground-truth oracle).

    Returns:
        The summary (under torchrun, ranks other than 0 return their rank and shard).

    Raises:
        ReconstructionError: fewer than 2 usable images, no verified pair, or no model.
        ValueError: a bad setting or a run folder that would write into an input (see
            :func:`check_inputs`).
        FileNotFoundError: a missing input (see :func:`check_inputs`).
        pmatch_sfm.storage.DiskFullError: the disk has no room for a stage's output.
        pmatch_sfm.errors.CommandFailure: another run holds the run folder's lock.

    Example:
        A tiny rendered scene (four views with their true cameras) through every stage, with
        COLMAP's SIFT as the matcher to keep the example fast; the default matcher is PMatch
        (the README's first command runs it on the bundled scene).

        >>> import tempfile
        >>> import numpy as np
        >>> from pmatch_sfm.sfm.synthetic import orbit_cameras, render_views, write_scene
        >>> from pmatch_sfm.training.planar_scenes import sample_scene
        >>> rng = np.random.default_rng(0)
        >>> photos = [(np.kron(rng.random((34, 34, 3)), np.ones((8, 8, 1))) * 255).astype(np.uint8) for _ in range(4)]
        >>> scene = sample_scene(photos, np.random.default_rng(3), "boxes")
        >>> views = render_views(scene, orbit_cameras(4, (240, 320), arc_deg=30, elevation_wobble_deg=8))
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     images, truth = write_scene(views, Path(folder) / "scene")
        ...     summary = reconstruct(images, Path(folder) / "run", ReconstructConfig(matcher="sift"),
        ...                           ground_truth=truth)
        >>> summary["images"], summary["registered_images"] >= 3, summary["ground_truth"]["auc@5"] > 50
        (4, True, True)
    """
    output = Path(output)
    check_inputs(config, Path(image_root), output, ground_truth, matcher is not None)
    check_output_folder(output)
    rank, world_size = _distributed()
    # Every rank of a torchrun job writes into the same folder: rank 0 holds the lock for them.
    with folder_lock(output) if rank == 0 else contextlib.nullcontext():
        return _run_stages(Path(image_root), output, config, rank, world_size, ground_truth, overwrite, matcher)


def _run_stages(image_root: Path, output: Path, config: ReconstructConfig, rank: int, world_size: int,
                ground_truth: Path | None, overwrite: bool, matcher: PairMatcher | None) -> dict[str, Any]:
    """The stages of :func:`reconstruct`, once its inputs are checked and its folder is locked."""
    stages = _Stages(output, overwrite)
    images = image_stage(image_root, output, config, stages)
    # The shipped default by its versioned name, so a new default invalidates cached matches.
    weights_id = (config.weights or DEFAULT_WEIGHTS) + (f"@{config.official_settings}" if config.official_settings
                                                        else "")
    model = functools.cache(lambda: _load_matcher(config))
    run = _Run(output, config, stages, images, rank, world_size, overwrite, model, weights_id)
    pairs, pairs_fp = screening_stage(run, *pair_stage(run), matcher)
    if config.matcher == "sift":
        db_fp = sift_database_stage(run, pairs_fp)
    else:
        match_fp = matching_stage(run, pairs, pairs_fp, matcher)
        if match_fp is None:
            return {"rank": rank, "matched_shard": str(output / f"matches.rank{rank}.h5")}
        db_fp = database_stage(run, merging_stage(run, pairs, match_fp))
    verified = verified_pairs(output / "database.db", config.verification_min_inliers(), len(pairs))
    models = mapping_stage(run, db_fp, verified)
    return _report(output, images, pairs, verified, models, stages.seconds, config, ground_truth)


def _load_matcher(config: ReconstructConfig) -> Any:
    from ..model.pmatch import load_model
    return load_model(config.weights, config.device, config.official_settings)


class _LazyPMatch:
    """A :class:`PMatchPairMatcher` whose model is loaded at the first pair (not when all pairs are cached)."""

    def __init__(self, model: Callable[[], Any], image_root: Path, config: DenseMatchingConfig):
        self.model, self.image_root, self.config = model, image_root, config
        self.matcher: PMatchPairMatcher | None = None

    def __call__(self, pairs):
        if self.matcher is None:
            self.matcher = PMatchPairMatcher(self.model(), self.image_root, self.config)
        return self.matcher(pairs)


def _barrier() -> None:
    """Wait for every rank of the torchrun job (gloo process group, created on first use)."""
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    dist.barrier()


def _sharded_matching(pairs, output: Path, matcher: PairMatcher, images: ImageSet, config: ReconstructConfig,
                      rank: int, world_size: int, fingerprint: str, overwrite: bool) -> None:
    """Under torchrun: each rank matches its shard; rank 0 merges the shards into matches.h5."""
    shard_path = output / f"matches.rank{rank}.h5"
    match_pairs(shard_of(pairs, rank, world_size), shard_path, matcher, sizes=images.sizes, digests=images.digests,
                batch_size=config.matching.batch_size, overwrite=overwrite, fingerprint=fingerprint,
                progress=rank == 0)
    _barrier()
    if rank == 0:
        merge_match_files([output / f"matches.rank{r}.h5" for r in range(world_size)], output / "matches.h5",
                          fingerprint)


def intrinsics_summary(config: ReconstructConfig) -> dict[str, Any]:
    """What the adjustments did to the intrinsics, for ``summary.json``.

    Args:
        config: the run's settings.

    Returns:
        ``given``: whether the intrinsics were given (``--camera-params``), else they were
        initialised from EXIF or the image size; ``refined`` and ``fixed``: the groups of
        :data:`~pmatch_sfm.sfm.mapping.INTRINSICS` the adjustments changed and kept.
    """
    given = bool(config.camera.params)
    refined = config.mapping.refined_intrinsics(known=given)
    return {"given": given, "refined": list(refined), "fixed": [g for g in INTRINSICS if g not in refined]}


def _report(output: Path, images: ImageSet, pairs, verified: int, models: list[pycolmap.Reconstruction],
            seconds: dict[str, float], config: ReconstructConfig, ground_truth: Path | None) -> dict[str, Any]:
    start = time.perf_counter()
    best, per_model = models[0], [_model_stats(m) for m in models]
    summary: dict[str, Any] = {
        "matcher": config.matcher, "image_root": str(images.root.resolve()), "images": len(images.names),
        "skipped_images": images.skipped,
        "pairs": len(pairs), "verified_pairs": verified,
        **models_stats(per_model), "models": per_model,  # largest (sparse/0) first
        "unregistered": sorted(set(images.names) - {m.image(i).name for m in models for i in m.reg_image_ids()}),
        "intrinsics": intrinsics_summary(config),
        "config": asdict(config),
        "image_digests": images.digests,
    }
    screening = read_screening(output)
    if screening:
        summary["screening"] = {"candidate_pairs": len(screening),
                                "dropped": dropped_reasons(result for _, result in screening)}
    budget = read_budget_report(output / "sparse")
    if budget is not None:
        summary["mapping_budget"] = asdict(budget)
    if ground_truth is not None:
        summary["ground_truth"] = pose_errors(best, read_model(ground_truth)).summary()
    pictures = output / "pictures"
    if best.num_reg_images():
        busiest = max(best.reg_image_ids(), key=lambda i: best.image(i).num_points3D)
        summary["pictures"] = [
            str(visualize.save_rgb(pictures / "track_lengths.jpg", track_length_picture(best, images.root, busiest))),
            str(visualize.save_rgb(pictures / "top_view.jpg", top_view_picture(best))),
        ]
    seconds["report"] = round(time.perf_counter() - start, 3)
    summary["seconds"] = seconds
    write_json(output / "summary.json", summary, default=str)
    return summary
