"""Sparse mapping with pycolmap: incremental (default), global (GLOMAP) or hierarchical.

With a :class:`~pmatch_sfm.sfm.mapping_budget.MappingBudget` (the default) the mapper registers
the images on a copy of the database that holds at most a fixed number of well-spread, strongest
keypoints per image and their matches; then, with the poses fixed, every verified match of the
full database is triangulated, the points are refined (poses fixed) and filtered at the mapper's
reprojection threshold. The user gets the dense model; the mapper's cost follows the budget. A
final bundle adjustment with a robust loss then refines poses, intrinsics and points together
over every match.

Intrinsics that were given (known cameras) stay exactly as given in every adjustment, unless
``MappingConfig.refine_intrinsics`` names groups to refine; intrinsics initialised from EXIF or the
image size are refined as COLMAP does (focal length and extra parameters).

Dense matches are less precise than SIFT's, with a long tail of errors of one to a few pixels
that COLMAP's 4 px filter keeps: mapping keeps only observations within
``max_reprojection_error`` (2 px by default), and the final adjustment's Cauchy loss keeps the
rest of that tail from pulling the poses.

Every sub-model is kept and written to ``sparse/<i>`` in order of decreasing number of
registered images, so ``sparse/0`` is always the largest; ``sparse/budget.json`` records what
the budget kept.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap
from tqdm import tqdm

from ..colmap_files import check_model_files
from ..configuration import check_positive
from ..strict_json import write_json
from .mapping_budget import BudgetReport, MappingBudget, copy_verified_matches, write_budget_database

logger = logging.getLogger(__name__)

MAPPERS = ("incremental", "global", "hierarchical")
INTRINSICS = ("focal", "principal-point", "extra")
"""Groups of camera parameters an adjustment can refine: the focal length(s), the principal
point, and the extra (distortion) parameters."""
COLMAP_REFINED_INTRINSICS = ("focal", "extra")
"""What COLMAP's mapper refines by default (its principal point stays where it was initialised)."""


MIN_TRIANGULATED_SHARE = 0.25
"""An image keeps its pose only if at least this fraction of the model's median share of
triangulated keypoints is triangulated in it, once every match is (see :func:`drop_inconsistent_images`)."""


@dataclass(frozen=True)
class MappingConfig:
    """Mapping options.

    Attributes:
        mapper: ``incremental``, ``global`` or ``hierarchical``.
        min_num_matches: verified inliers a pair needs to be used.
        num_threads: ``-1`` for all cores.
        seed: random seed of the mapper (results are repeatable for a given seed).
        budget: the tracks the mapper sees (``None``: all of them, and no triangulation pass).
        max_reprojection_error: pixels; observations farther than this from their point's
            projection are filtered out while mapping (incremental and hierarchical; GLOMAP keeps
            its own angular filter) and in the triangulation pass, and not used there to
            continue or merge tracks (COLMAP's default is 4).
        final_adjustment: after the triangulation pass, one global bundle adjustment of poses,
            intrinsics and points with a Cauchy loss; only with a budget (without one the mapper
            ends with its own global adjustment).
        final_adjustment_iterations: solver iterations of that adjustment (it stops there whether
            or not it has converged; the sweep in docs/benchmarks.md ran with 10).
        final_adjustment_loss_scale: pixels; the Cauchy loss grows quadratically up to about
            this residual and logarithmically beyond, so that the poses follow the most precise
            observations (chosen by the mapping sweep in docs/benchmarks.md).
        refine_intrinsics: comma-separated groups of intrinsics (focal, principal-point, extra)
            that every adjustment (the mapper's, the pose refinement at registration, the
            triangulation pass and the final one) may change, or all or none; the others stay
            exactly as the database has them. ``None``: none where the intrinsics are given,
            else focal and extra, as COLMAP does (see :meth:`refined_intrinsics`).
        min_triangulated_share: with a budget, after the triangulation pass, an image in whose
            keypoints a smaller share than this times the model's median share is triangulated
            has a pose its own matches contradict: it is deregistered and registered again from
            all its matches to the model's points, or else left out (see
            :func:`drop_inconsistent_images`, :func:`reregister_image`; ``None``: every image
            keeps its pose).
    """

    mapper: str = "incremental"
    min_num_matches: int = 15
    num_threads: int = -1
    seed: int = 0
    budget: MappingBudget | None = field(default_factory=MappingBudget)
    max_reprojection_error: float = 2.0
    final_adjustment: bool = True
    final_adjustment_iterations: int = 10
    final_adjustment_loss_scale: float = 0.25
    refine_intrinsics: tuple[str, ...] | None = None
    min_triangulated_share: float | None = MIN_TRIANGULATED_SHARE

    def __post_init__(self) -> None:
        unknown = [name for name in self.refine_intrinsics or () if name not in INTRINSICS]
        if unknown:
            raise ValueError(f"refine_intrinsics: {', '.join(map(repr, unknown))} is not one of "
                             f"{', '.join(INTRINSICS)}")
        if self.mapper not in MAPPERS:
            raise ValueError(f"mapper {self.mapper!r} is not one of {', '.join(MAPPERS)}")
        check_positive("max_reprojection_error", self.max_reprojection_error, "pixels")
        if self.final_adjustment_iterations < 1:
            raise ValueError(f"final_adjustment_iterations must be at least 1, got {self.final_adjustment_iterations}")
        check_positive("final_adjustment_loss_scale", self.final_adjustment_loss_scale, "pixels")
        if self.min_triangulated_share is not None and not 0 < self.min_triangulated_share < 1:
            raise ValueError(f"min_triangulated_share must be in (0, 1) or None (keep every image), "
                             f"got {self.min_triangulated_share}")


    def refined_intrinsics(self, known: bool = False) -> tuple[str, ...]:
        """The groups of :data:`INTRINSICS` the adjustments refine, in :data:`INTRINSICS` order.

        Args:
            known: whether the cameras' intrinsics were given (and not estimated from EXIF or
                the image size); decides what ``refine_intrinsics=None`` means.

        Returns:
            ``refine_intrinsics`` when set; else ``()`` for known intrinsics and
            :data:`COLMAP_REFINED_INTRINSICS` otherwise.
        """
        if self.refine_intrinsics is None:
            return () if known else COLMAP_REFINED_INTRINSICS
        return tuple(name for name in INTRINSICS if name in self.refine_intrinsics)


def parse_intrinsics_groups(text: str) -> tuple[str, ...]:
    """The groups of :data:`INTRINSICS` in ``text``: comma-separated names (``focal,extra``), ``all`` or ``none``.

    Raises:
        ValueError: a name that is not a group.
    """
    if text in ("all", "none"):
        return INTRINSICS if text == "all" else ()
    groups = tuple(g.strip() for g in text.split(","))
    if any(g not in INTRINSICS for g in groups):
        raise ValueError(f"expected a comma-separated list of {', '.join(INTRINSICS)}, or 'all' or 'none', "
                         f"got {text!r}")
    return groups


COLMAP_MAPPING = MappingConfig(budget=None, max_reprojection_error=4.0, final_adjustment=False)
"""COLMAP's incremental mapping as it is: every match, COLMAP's 4 px filter (the benchmarks' SIFT baseline)."""


def read_model(path: Path) -> pycolmap.Reconstruction:
    """A COLMAP model folder (binary or text), its files checked first (:func:`.check_model_files`).

    Raises:
        FileNotFoundError: the folder holds no model; the message says what is missing.
        DamagedModelError: one of its files is truncated or damaged; the message names it.
    """
    check_model_files(path)
    return pycolmap.Reconstruction(str(path))


def _incremental_options(config: MappingConfig) -> pycolmap.IncrementalPipelineOptions:
    options = pycolmap.IncrementalPipelineOptions()
    options.min_num_matches = config.min_num_matches
    options.num_threads = config.num_threads
    options.random_seed = config.seed
    options.mapper.filter_max_reproj_error = config.max_reprojection_error
    options.triangulation.complete_max_reproj_error = config.max_reprojection_error
    options.triangulation.merge_max_reproj_error = config.max_reprojection_error
    refine = config.refined_intrinsics()
    options.ba_refine_focal_length = options.mapper.abs_pose_refine_focal_length = "focal" in refine
    options.ba_refine_extra_params = options.mapper.abs_pose_refine_extra_params = "extra" in refine
    options.ba_refine_principal_point = "principal-point" in refine
    return options


def _set_refined_intrinsics(adjustment: pycolmap.BundleAdjustmentOptions, refine: tuple[str, ...]) -> None:
    """Let the bundle ``adjustment`` change only the intrinsics groups ``refine`` (see :data:`INTRINSICS`)."""
    adjustment.refine_focal_length = "focal" in refine
    adjustment.refine_principal_point = "principal-point" in refine
    adjustment.refine_extra_params = "extra" in refine


SCRATCH_PREFIX = ".mapping-"
"""Name prefix of the temporary folder a mapping writes into, next to its output folder."""


def remove_scratch_folders(folder: Path) -> None:
    """Delete the temporary mapping folders in ``folder``, left there by a mapping that was killed.

    Args:
        folder: the folder holding the mapping's output folder.
    """
    for scratch in Path(folder).glob(f"{SCRATCH_PREFIX}*"):
        if scratch.is_dir():
            shutil.rmtree(scratch, ignore_errors=True)


BUDGET_REPORT = "budget.json"
"""File in the mapping's output folder that records what the budget kept."""


def run_mapping(database: Path, image_root: Path, output: Path, config: MappingConfig = MappingConfig(),
                known_intrinsics: bool = False) -> list[pycolmap.Reconstruction]:
    """Map ``database`` into ``output/<i>`` (largest first); returns the models in that order.

    With ``config.budget`` the mapper runs on a budgeted copy of the database and every model is
    then completed from the full database (see the module docstring).

    Args:
        database: a COLMAP database with verified matches.
        image_root: its images.
        output: the folder of the models (replaced).
        config: the mapping settings.
        known_intrinsics: the database's cameras hold given intrinsics, which stay fixed unless
            ``config.refine_intrinsics`` says otherwise (see :meth:`MappingConfig.refined_intrinsics`).

    Returns:
        The models, largest first; an empty list means no model could be initialised.
    """
    config = replace(config, refine_intrinsics=config.refined_intrinsics(known_intrinsics))
    if output.exists():
        shutil.rmtree(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=SCRATCH_PREFIX) as scratch:
        mapped_database, report = Path(database), None
        if config.budget is not None:
            verified, mapped_database = Path(scratch) / "verified.db", Path(scratch) / "budget.db"
            copy_verified_matches(database, verified)
            report = write_budget_database(verified, mapped_database, config.budget)
            logger.info("mapping budget: %d of %d keypoints, %d of %d matches", report.picked_keypoints,
                        report.keypoints, report.picked_matches, report.matches)
        models = _map(mapped_database, image_root, Path(scratch) / "models", config)
        if config.budget is not None:
            stage = "triangulating every match" + (" and adjusting" if config.final_adjustment else "")
            models = [complete_model(model, verified, image_root, Path(scratch) / f"complete{index}", config)
                      for index, model in enumerate(tqdm(models, desc=f"mapping: {stage}", unit="model",
                                                         disable=not models))]
        ordered = sorted(models, key=lambda m: (-m.num_reg_images(), -m.num_points3D()))
        output.mkdir(parents=True)
        for index, model in enumerate(ordered):
            (output / str(index)).mkdir()
            model.write(str(output / str(index)))
        if report is not None:
            write_json(output / BUDGET_REPORT, asdict(report))
    return ordered


def read_models(output: Path) -> list[pycolmap.Reconstruction]:
    """The models :func:`run_mapping` wrote into ``output``, largest first."""
    folders = [p for p in Path(output).iterdir() if p.is_dir() and p.name.isdigit()]
    return [read_model(p) for p in sorted(folders, key=lambda p: int(p.name))]


def read_budget_report(output: Path) -> BudgetReport | None:
    """The budget report :func:`run_mapping` wrote into ``output`` (``None``: mapped without a budget)."""
    path = Path(output) / BUDGET_REPORT
    return BudgetReport(**json.loads(path.read_text())) if path.exists() else None


def _map(database: Path, image_root: Path, scratch: Path, config: MappingConfig) -> list[pycolmap.Reconstruction]:
    """The mapper's models of ``database`` (any order)."""
    scratch.mkdir()
    if config.mapper == "incremental":
        # pycolmap calls back once per attempt to register a next image (retries included).
        with tqdm(desc="mapping: image registrations", unit="attempt") as bar:
            models = pycolmap.incremental_mapping(str(database), str(image_root), str(scratch),
                                                  options=_incremental_options(config),
                                                  next_image_callback=lambda: bar.update(1))
    elif config.mapper == "global":
        options = pycolmap.GlobalPipelineOptions()
        options.min_num_matches = config.min_num_matches
        options.num_threads = config.num_threads
        options.random_seed = config.seed
        _set_refined_intrinsics(options.mapper.bundle_adjustment, config.refined_intrinsics())
        models = pycolmap.global_mapping(str(database), str(image_root), str(scratch), options=options)
    else:
        options = pycolmap.HierarchicalPipelineOptions()
        options.num_threads = config.num_threads
        options.incremental_options = _incremental_options(config)
        models = pycolmap.hierarchical_mapping(str(database), str(image_root), str(scratch), options=options)
    return list(models.values())


COMPLETION_REFINEMENTS = 1
"""Rounds of track completion, merging and point refinement of the triangulation pass (COLMAP's
``ba_global_max_refinements``, 5 by default; the poses are fixed, so more rounds only refine points)."""


def drop_inconsistent_images(model: pycolmap.Reconstruction,
                             min_share: float = MIN_TRIANGULATED_SHARE) -> dict[str, tuple[float, float]]:
    """Deregister the images whose pose their own matches do not support.

    Once every match is triangulated with the poses fixed, the keypoints of a correctly posed
    image are mostly triangulated (their matches meet in front of both cameras within the
    reprojection threshold); an image registered from a few wrong matches (a repeated texture,
    a symmetric view) has a pose the rest of its matches contradict, and few of its keypoints
    triangulate. Its points would pull the final adjustment, so it is deregistered rather than
    kept with a wrong pose (:func:`complete_model` then tries :func:`reregister_image`).

    Args:
        model: a model after the triangulation pass; changed in place.
        min_share: an image is dropped when the share of its keypoints with a 3-D point is
            below ``min_share`` times the median share over the model's images.

    Returns:
        The dropped images by name: ``(their share, the median share)``.
    """
    shares = {image_id: model.image(image_id).num_points3D / max(model.image(image_id).num_points2D(), 1)
              for image_id in model.reg_image_ids()}
    if len(shares) < 3:
        return {}
    median = float(np.median(list(shares.values())))
    dropped = {}
    for image_id, share in shares.items():
        if share < min_share * median:
            image = model.image(image_id)
            dropped[image.name] = (share, median)
            model.deregister_frame(image.frame_id)
    for name, (share, median) in dropped.items():
        logger.warning("%s: deregistered: only %.1f%% of its keypoints triangulate with its pose, against a "
                       "median of %.1f%% (its pose disagrees with most of its matches)", name, 100 * share,
                       100 * median)
    return dropped


MIN_REREGISTRATION_INLIERS = 100
"""Inliers a dropped image's new pose needs, out of its matches to the model's points, to be registered again."""


def reregister_image(model: pycolmap.Reconstruction, geometries: list[tuple[int, pycolmap.TwoViewGeometry]],
                     image_id: int, max_error: float) -> bool:
    """Register a deregistered image again from all its verified matches to the model's 3-D points.

    Each keypoint of the image matched (verified) to a keypoint of a registered image that has a
    3-D point gives a 2-D-3-D correspondence; LO-RANSAC with refinement (the camera's intrinsics
    fixed) estimates the pose, and the inliers become observations of their points.

    Args:
        model: the model; the image is in it but not registered.
        geometries: ``(pair id, verified geometry)`` of every pair of the database the model was
            triangulated from (same image ids and keypoints).
        image_id: the image.
        max_error: the RANSAC inlier threshold in pixels.

    Returns:
        Whether the image was registered again (at least :data:`MIN_REREGISTRATION_INLIERS`
        inliers, a third of the correspondences).
    """
    image = model.image(image_id)
    registered = set(model.reg_image_ids())
    correspondences: dict[int, int] = {}  # the image's keypoint -> a 3-D point (one each way)
    used: set[int] = set()
    for pair_id, geometry in geometries:
        first, second = pycolmap.pair_id_to_image_pair(pair_id)
        if image.image_id not in (first, second) or len(geometry.inlier_matches) == 0:
            continue
        other = second if first == image.image_id else first
        if other not in registered:
            continue
        ours, theirs = (0, 1) if first == image.image_id else (1, 0)
        points = model.image(other).points2D
        for match in geometry.inlier_matches:
            point, keypoint = points[int(match[theirs])], int(match[ours])
            if point.has_point3D() and keypoint not in correspondences and point.point3D_id not in used:
                correspondences[keypoint] = point.point3D_id
                used.add(point.point3D_id)
    if len(correspondences) < MIN_REREGISTRATION_INLIERS:
        return False
    keypoint_ids = np.fromiter(correspondences, np.int64)
    point_ids = np.array([correspondences[k] for k in keypoint_ids], np.int64)
    xy = np.array([image.points2D[k].xy for k in keypoint_ids], np.float64)
    xyz = np.array([model.point3D(int(p)).xyz for p in point_ids], np.float64)
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = max_error
    estimate = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, model.camera(image.camera_id), options)
    if estimate is None or estimate["num_inliers"] < max(MIN_REREGISTRATION_INLIERS, len(point_ids) / 3):
        return False
    model.frame(image.frame_id).rig_from_world = estimate["cam_from_world"]
    model.register_frame(image.frame_id)
    for inlier in np.flatnonzero(np.asarray(estimate["inlier_mask"], bool)):
        model.add_observation(int(point_ids[inlier]), pycolmap.TrackElement(image.image_id, int(keypoint_ids[inlier])))
    return True


def complete_model(model: pycolmap.Reconstruction, database: Path, image_root: Path, scratch: Path,
                   config: MappingConfig = MappingConfig()) -> pycolmap.Reconstruction:
    """Triangulate every match of ``database`` into ``model`` with its poses fixed.

    The model's points are kept and extended (tracks are continued and merged) and refined with
    the poses fixed; images whose matches contradict their pose are then registered again from
    all their matches, or left out (``config.min_triangulated_share``); with
    ``config.final_adjustment`` one global bundle adjustment with a robust loss then refines
    poses, intrinsics and points. Observations whose reprojection error exceeds
    ``config.max_reprojection_error`` are dropped, and so are points whose triangulation angle
    is below the mapper's minimum.

    Args:
        model: a model mapped on a database with the same images and keypoints as ``database``.
        database: the full database.
        image_root: the images (read for the points' colours).
        scratch: an empty folder pycolmap may write into.
        config: the mapping settings.

    Returns:
        The completed model.
    """
    options = _incremental_options(config)
    options.ba_global_max_refinements = COMPLETION_REFINEMENTS
    completed = pycolmap.triangulate_points(model, str(database), str(image_root), str(scratch),
                                            clear_points=False, options=options)
    if config.min_triangulated_share is not None:
        posed = set(completed.reg_image_ids())
        if drop_inconsistent_images(completed, config.min_triangulated_share):
            with pycolmap.Database.open(str(database)) as db:
                geometries = list(zip(*db.read_two_view_geometries(), strict=True))
            for image_id in sorted(posed - set(completed.reg_image_ids())):
                again = reregister_image(completed, geometries, image_id, config.max_reprojection_error)
                logger.warning("%s: %s", completed.image(image_id).name,
                               "registered again from all its matches to the model's points" if again
                               else "left out of the model")
    if config.final_adjustment:
        adjustment = options.get_global_bundle_adjustment()
        adjustment.print_summary = False
        adjustment.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
        adjustment.ceres.loss_function_scale = config.final_adjustment_loss_scale
        adjustment.ceres.solver_options.max_num_iterations = config.final_adjustment_iterations
        # The adjuster itself, not pycolmap.bundle_adjustment: that one resets COLMAP's log level to INFO.
        problem = pycolmap.BundleAdjustmentConfig()
        for image_id in completed.reg_image_ids():
            problem.add_image(image_id)
        problem.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)
        pycolmap.create_default_bundle_adjuster(adjustment, problem, completed).solve()
    pycolmap.ObservationManager(completed).filter_all_points3D(options.mapper.filter_max_reproj_error,
                                                               options.mapper.filter_min_tri_angle)
    return completed
