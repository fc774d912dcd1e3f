"""``pmatch-sfm reconstruct``: a folder of photos to COLMAP sparse models, stage by stage.

Stages and their files under the output folder::

    images      (read and check every image)
    pairs       pairs.txt
    matching    matches.h5          raw per-pair matches, one group per pair (resumes pair by pair)
    merging     tracks.h5           per-image merged keypoints and per-pair index matches
    database    database.db         COLMAP database, geometrically verified by pycolmap
    mapping     sparse/0, 1, ...    models, largest first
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

import functools
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import h5py
import numpy as np
import pycolmap

from .. import visualize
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
from ..storage import WRITE_MARGIN, require_free_space
from ..weights import DEFAULT as DEFAULT_WEIGHTS
from ..weights import resolve_weights
from . import pairs as pairing
from .database import camera_batches, import_image_set, reader_options, two_view_options, verify, write_matches
from .evaluate import pose_errors
from .image_set import CameraConfig, ImageSet, discover_images
from .mapping import MappingConfig, read_model, remove_scratch_folders, run_mapping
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
    """

    method: str = "auto"
    pairs_file: str | None = None
    window: int = 5
    loop_closure: int = 0
    top_k: int = 20

    def __post_init__(self) -> None:
        if self.method not in PAIRING_METHODS:
            raise ValueError(f"pairing method {self.method!r} is not one of {', '.join(PAIRING_METHODS)}")


@dataclass(frozen=True)
class ReconstructConfig:
    """Everything :func:`reconstruct` does, with defaults chosen on the synthetic benchmark scenes."""

    matcher: str = "pmatch"
    weights: str | None = None
    official_settings: str | None = None
    device: str | None = None
    camera: CameraConfig = field(default_factory=CameraConfig)
    pairing: PairingConfig = field(default_factory=PairingConfig)
    matching: DenseMatchingConfig = field(default_factory=DenseMatchingConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    ransac_max_error: float = 4.0
    min_inliers: int = 15
    mapping: MappingConfig = field(default_factory=MappingConfig)

    def __post_init__(self) -> None:
        if self.matcher not in MATCHERS:
            raise ValueError(f"matcher {self.matcher!r} is not one of {', '.join(MATCHERS)}")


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
        tmp.write_text(json.dumps(self.done, indent=2))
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


def _distributed() -> tuple[int, int]:
    """``(rank, world_size)`` under torchrun, ``(0, 1)`` otherwise."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def check_inputs(config: ReconstructConfig, ground_truth: Path | None, custom_matcher: bool) -> None:
    """Check every setting and input file that a later stage would read, before any stage runs.

    Args:
        config: the run's settings.
        ground_truth: the ground-truth model, if given.
        custom_matcher: the caller brings its own pair matcher (PMatch weights are not needed).

    Raises:
        ValueError: a bad camera model or parameter list.
        FileNotFoundError: a missing pairs file, ground-truth model or weights file.
    """
    reader_options(config.camera)
    if config.pairing.pairs_file and not Path(config.pairing.pairs_file).is_file():
        raise FileNotFoundError(f"pairs file not found: {config.pairing.pairs_file}")
    if ground_truth is not None:
        read_model(ground_truth)
    if (config.matcher == "pmatch" and not custom_matcher) or config.pairing.method in ("auto", "retrieval"):
        resolve_weights(config.weights)


def _room_for(output: Path, nbytes: int, what: str) -> None:
    """Check that the run folder's disk has room for ``nbytes`` (and the margin) of ``what``."""
    require_free_space(output, nbytes + WRITE_MARGIN, what)


def reconstruct(image_root: Path, output: Path, config: ReconstructConfig = ReconstructConfig(), *,
                ground_truth: Path | None = None, overwrite: bool = False,
                matcher: PairMatcher | None = None) -> dict[str, Any]:
    """Run every stage; returns (and writes) ``summary.json``.

    Args:
        image_root: folder of images (searched recursively).
        output: run folder; rerunning with the same folder resumes.
        config: the settings of every stage.
        ground_truth: a COLMAP model of the true cameras (images matched by name) to report the
            pose errors against.
        overwrite: recompute every stage, matches included.
        matcher: a pair matcher to use instead of PMatch (tests use a ground-truth oracle).

    Returns:
        The summary.

    Raises:
        ReconstructionError: fewer than 2 usable images, no verified pair, or no model.
        ValueError: a bad setting (see :func:`check_inputs`).
        FileNotFoundError: a missing input (see :func:`check_inputs`).
        pmatch_sfm.storage.DiskFullError: the disk has no room for a stage's output.
    """
    output = Path(output)
    check_inputs(config, ground_truth, matcher is not None)
    output.mkdir(parents=True, exist_ok=True)
    stages = _Stages(output, overwrite)
    rank, world_size = _distributed()
    start = time.perf_counter()
    images = discover_images(image_root, exclude=output)
    stages.seconds["images"] = round(time.perf_counter() - start, 3)
    if len(images.names) < 2:
        raise ReconstructionError(f"{image_root} has {len(images.names)} usable image(s) "
                                  f"({len(images.skipped)} skipped); a reconstruction needs at least 2")
    spaced = [n for n in images.names if any(c.isspace() for c in n)]
    if config.matcher == "sift" and spaced:
        raise ValueError(f"COLMAP's SIFT matching reads pairs files that cannot hold names with spaces, such as "
                         f"{spaced[0]!r}: rename those images, or match with pmatch")
    images_fp = _fingerprint(images.names, [(images.sizes[n], images.digests[n]) for n in images.names])

    @functools.cache
    def model():
        from ..model.pmatch import load_model
        return load_model(config.weights, config.device, config.official_settings)

    # The shipped default by its versioned name, so a new default invalidates cached matches.
    weights_id = config.weights or DEFAULT_WEIGHTS
    if config.official_settings:
        weights_id += f"@{config.official_settings}"
    pairs_path = output / "pairs.txt"
    pairs_fp = _fingerprint(images_fp, asdict(config.pairing), weights_id,
                            Path(config.pairing.pairs_file).read_text() if config.pairing.pairs_file
                            and Path(config.pairing.pairs_file).is_file() else None)

    def pair_stage() -> None:
        from .retrieval import global_descriptors
        chosen = choose_pairs(images, config.pairing,
                              lambda: global_descriptors(model(), images.root, images.names,
                                                         output / "global_descriptors.h5"))
        pairing.write_pairs(pairs_path, chosen)
    if rank == 0:
        stages.run("pairs", pairs_fp, [pairs_path], pair_stage)
    if world_size > 1:
        _barrier()  # the other ranks read the pairs rank 0 chose
    pairs = pairing.read_pairs(pairs_path, known=images.names)
    if not pairs:
        raise ReconstructionError("no image pairs to match; check the pairs file or the pairing method")

    database = output / "database.db"
    if config.matcher == "sift":
        db_fp = _fingerprint(pairs_fp, "sift", asdict(config.camera), config.ransac_max_error, config.min_inliers)
        stages.run("database", db_fp, [database],
                   lambda: _sift_database(database, images, config.camera, pairs_path, config))
    else:
        matches_path = output / "matches.h5"
        # The match file is keyed by the matcher's settings only: its pairs carry the content
        # hashes of their images, so other pairs or replaced images reuse what still holds.
        settings_fp = _fingerprint(weights_id, asdict(config.matching), MATCH_FORMAT_VERSION,
                                   "custom matcher" if matcher is not None else "pmatch")
        match_fp = _fingerprint(pairs_fp, settings_fp)
        pair_matcher = matcher or _LazyPMatch(model, images.root, config.matching)
        if world_size > 1:
            _sharded_matching(pairs, output, pair_matcher, images, config, rank, world_size, settings_fp, overwrite)
            if rank != 0:
                return {"rank": rank, "matched_shard": str(output / f"matches.rank{rank}.h5")}
        stages.run("matching", match_fp, [matches_path],
                   lambda: match_pairs(pairs, matches_path, pair_matcher, sizes=images.sizes, digests=images.digests,
                                       batch_size=config.matching.batch_size,
                                       overwrite=overwrite and world_size == 1, fingerprint=settings_fp),
                   is_intact=lambda: pending_pairs(pairs, matches_path, settings_fp, images.sizes,
                                                   images.digests) == 0)
        tracks_path = output / "tracks.h5"
        merge_fp = _fingerprint(match_fp, asdict(config.merge))

        def merge_stage() -> None:
            _room_for(output, matches_path.stat().st_size, "the merged tracks")
            write_tracks(tracks_path, merge_matches(read_matches(matches_path, pairs), config.merge))
        stages.run("merging", merge_fp, [tracks_path], merge_stage)
        db_fp = _fingerprint(merge_fp, asdict(config.camera), config.ransac_max_error, config.min_inliers)

        def database_stage() -> None:
            # Keypoints, matches and verified inlier matches: about three times the tracks.
            _room_for(output, 3 * tracks_path.stat().st_size, "the COLMAP database")
            ids = import_image_set(database, images, config.camera)
            write_matches(database, ids, read_tracks(tracks_path, images.names))
            verify(database, max_error=config.ransac_max_error, min_inliers=config.min_inliers)
        stages.run("database", db_fp, [database], database_stage)

    with pycolmap.Database.open(str(database)) as db:
        verified = sum(1 for _, geometry in zip(*db.read_two_view_geometries(), strict=True)
                       if len(geometry.inlier_matches) >= config.min_inliers)
    if verified == 0:
        raise ReconstructionError(f"no image pair passed geometric verification ({len(pairs)} pairs tried): the "
                                  "images do not overlap, or the matches are wrong")

    sparse = output / "sparse"
    models: list[pycolmap.Reconstruction] = []

    def mapping_stage() -> None:
        _room_for(output, database.stat().st_size, "the sparse models")
        models.extend(run_mapping(database, images.root, sparse, config.mapping))
    remove_scratch_folders(output)  # left by a mapping that was killed
    if not stages.run("mapping", _fingerprint(db_fp, asdict(config.mapping)), [sparse / "0"], mapping_stage):
        models.extend(read_model(p) for p in sorted(sparse.iterdir(), key=lambda p: int(p.name)))
    if not models:
        raise ReconstructionError(f"mapping found no model: {verified} verified pairs, but none could "
                                  "initialise a reconstruction (too little overlap or parallax)")
    summary = _report(output, images, pairs, verified, models, stages.seconds, config, ground_truth)
    return summary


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


def _report(output: Path, images: ImageSet, pairs, verified: int, models: list[pycolmap.Reconstruction],
            seconds: dict[str, float], config: ReconstructConfig, ground_truth: Path | None) -> dict[str, Any]:
    start = time.perf_counter()
    best = models[0]
    summary: dict[str, Any] = {
        "matcher": config.matcher, "image_root": str(images.root.resolve()), "images": len(images.names),
        "skipped_images": images.skipped,
        "pairs": len(pairs), "verified_pairs": verified,
        **_model_stats(best), "models": [_model_stats(m) for m in models],
        "unregistered": sorted(set(images.names) - {best.image(i).name for i in best.reg_image_ids()}),
        "config": asdict(config),
    }
    if ground_truth is not None:
        summary["ground_truth"] = pose_errors(best, pycolmap.Reconstruction(str(ground_truth))).summary()
    pictures = output / "pictures"
    if best.num_reg_images():
        busiest = max(best.reg_image_ids(), key=lambda i: best.image(i).num_points3D)
        summary["pictures"] = [
            str(visualize.save_rgb(pictures / "track_lengths.jpg", track_length_picture(best, images.root, busiest))),
            str(visualize.save_rgb(pictures / "top_view.jpg", top_view_picture(best))),
        ]
    seconds["report"] = round(time.perf_counter() - start, 3)
    summary["seconds"] = seconds
    (output / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
