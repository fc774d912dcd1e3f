"""The entry point: check every input, lock the run folder, run the stages, report."""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

from ...devices import resolve_device
from ...matching.dense import PairMatcher
from ...storage import LOCK_FILE, check_output_avoids_inputs, check_output_folder, folder_lock
from ...weights import resolve_weights
from ..image_set import IMAGE_EXTENSIONS, is_run_folder
from ..mapping import read_model
from .cache import StageRecord
from .config import ReconstructConfig
from .report import MatchedShard, ReconstructionResult, write_report
from .sharding import distributed
from .stages import (
    Run,
    database_stage,
    image_stage,
    mapping_stage,
    matching_stage,
    merging_stage,
    pair_stage,
    screening_stage,
    sift_database_stage,
    verified_pairs,
)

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
        ValueError: an unknown or unavailable ``--device``, or a run folder that would write into
            an input (the camera's model and parameters are checked by :class:`CameraConfig`).
        FileNotFoundError: a missing pairs file, ground-truth model or weights file.
    """
    weights = config.model.weights if config.model.weights and Path(config.model.weights).is_file() else None
    inputs = {"the image folder": image_root, "the ground-truth model": ground_truth,
              "the pairs file": config.pairing.pairs_file, "the weights file": weights}
    check_output_avoids_inputs(output, RUN_ENTRIES, inputs, may_nest_in=("the image folder",))
    check_no_images_hidden(image_root, output)
    if config.model.device is not None:
        resolve_device(config.model.device)
    if config.pairing.pairs_file and not Path(config.pairing.pairs_file).is_file():
        raise FileNotFoundError(f"pairs file not found: {config.pairing.pairs_file}")
    if ground_truth is not None:
        read_model(ground_truth)
    if (config.matcher == "pmatch" and not custom_matcher) or config.pairing.method in ("auto", "retrieval"):
        resolve_weights(config.model.weights)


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


def reconstruct(image_root: Path, output: Path, config: ReconstructConfig | None = None, *,
                ground_truth: Path | None = None, overwrite: bool = False,
                matcher: PairMatcher | None = None) -> ReconstructionResult | MatchedShard:
    """Run every stage; returns the result, also written as ``summary.json``.

    The stages (images, pairs, matching, merging, database, mapping, report) are the functions
    of :mod:`.stages`; each skips its work when ``stages.json`` records it as done with the same inputs and
    settings (its fingerprint chains those of the stages before it).

    Args:
        image_root: folder of images (searched recursively).
        output: run folder; rerunning with the same folder resumes.
        config: the settings of every stage (``None``: the defaults).
        ground_truth: a COLMAP model of the true cameras (images matched by name) to report the
            pose errors against.
        overwrite: recompute every stage, matches included.
        matcher: a pair matcher to use instead of PMatch (tests use a ground-truth oracle).

    Returns:
        The result (under torchrun, ranks other than 0 return their shard of the matches).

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
        >>> from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
        >>> from pmatch_sfm.synthetic.rendering import sample_scene
        >>> rng = np.random.default_rng(0)
        >>> photos = [(np.kron(rng.random((34, 34, 3)), np.ones((8, 8, 1))) * 255).astype(np.uint8) for _ in range(4)]
        >>> scene = sample_scene(photos, np.random.default_rng(3), "boxes")
        >>> views = render_views(scene, orbit_cameras(4, (240, 320), arc_deg=30, elevation_wobble_deg=8))
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     images, truth = write_scene(views, Path(folder) / "scene")
        ...     result = reconstruct(images, Path(folder) / "run", ReconstructConfig(matcher="sift"),
        ...                          ground_truth=truth)
        >>> result.images, result.registered_images >= 3, result.ground_truth["auc@5"] > 50
        (4, True, True)
    """
    config = ReconstructConfig() if config is None else config
    output = Path(output)
    check_inputs(config, Path(image_root), output, ground_truth, matcher is not None)
    check_output_folder(output)
    rank, world_size = distributed()
    # Every rank of a torchrun job writes into the same folder: rank 0 holds the lock for them.
    with folder_lock(output) if rank == 0 else contextlib.nullcontext():
        return _run_stages(Path(image_root), output, config, rank, world_size, ground_truth, overwrite, matcher)


def _run_stages(image_root: Path, output: Path, config: ReconstructConfig, rank: int, world_size: int,
                ground_truth: Path | None, overwrite: bool,
                matcher: PairMatcher | None) -> ReconstructionResult | MatchedShard:
    """The stages of :func:`reconstruct`, once its inputs are checked and its folder is locked."""
    stages = StageRecord(output, overwrite)
    images = image_stage(image_root, output, config, stages)
    model = functools.cache(config.model.load)
    run = Run(output, config, stages, images, rank, world_size, overwrite, model, config.model.identity())
    pairs, pairs_fp = screening_stage(run, *pair_stage(run), matcher)
    if config.matcher == "sift":
        db_fp = sift_database_stage(run, pairs_fp)
    else:
        match_fp = matching_stage(run, pairs, pairs_fp, matcher)
        if match_fp is None:
            return MatchedShard(rank, output / f"matches.rank{rank}.h5")
        db_fp = database_stage(run, merging_stage(run, pairs, match_fp))
    verified = verified_pairs(output / "database.db", config.verification_min_inliers(), len(pairs))
    models = mapping_stage(run, db_fp, verified)
    return write_report(output, images, pairs, verified, models, stages.seconds, config, ground_truth)
