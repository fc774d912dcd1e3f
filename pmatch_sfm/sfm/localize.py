"""Visual localization of new photos against a COLMAP model with dense matching.

Per query: retrieve the ``top_k`` model images most similar by global descriptor
(:mod:`.retrieval`), match the query with each, tie every match to the model keypoint with a 3-D
point nearest to its database-side end (within ``match_radius`` pixels; the query end is moved
by the same offset), and estimate the pose
from the 2-D-3-D correspondences with pycolmap's LO-RANSAC and refinement. With covisibility
clustering, the retrieved images are split into groups that share 3-D points, a pose is estimated
per group and the one with most inliers kept. A pose is reported only when the evidence supports
it (:func:`rejection`): enough inliers, a large enough share of the correspondences, inliers
spread over the image, all in front of the camera with a small reprojection error; unrelated
photos and noise images get correspondences and even a RANSAC pose, but fail these checks. A
query without a pose is reported with the reason; it never inherits a neighbour's pose.

A query's camera is given (an intrinsics file or one camera for all), read from EXIF, or, when
neither holds a focal length, guessed by pycolmap (1.2 times the long side) and then estimated
with the pose: P4Pf RANSAC, then a refinement of the focal length and the distortion parameters
(:func:`query_camera`, :data:`INTRINSICS_SOURCES`).

Poses are world-to-camera (``x_cam = R X + t``) as COLMAP writes them; a poses file has one line
``name qw qx qy qz tx ty tz`` per query (the format of hloc and of visual localization benchmarks).
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap
from tqdm import tqdm

from ..colmap_files import check_model_files
from ..configuration import check_positive
from ..matching.dense import DenseMatchingConfig, PairMatcher, PMatchPairMatcher
from ..model.spec import ModelSpec
from ..storage import check_output_avoids_inputs, check_output_file, check_output_folder
from ..strict_json import write_json
from .cameras import check_camera_size, format_camera, read_intrinsics
from .image_set import ImageSet, discover_images
from .mapping import read_model
from .poses import RECALL_THRESHOLDS, evaluate_poses, read_poses, write_poses
from .retrieval import global_descriptors

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocalizeConfig:
    """Localization options.

    The acceptance thresholds come from the bundled example scene with the shipped weights:
    views held out of the model localize with thousands of inliers, nearly all correspondences,
    over two thirds of the grid and under 1 px, while unrelated photos and noise images reach at
    most a few dozen inliers on a few grid cells; each threshold sits between the two.

    Attributes:
        top_k: model images retrieved per query.
        match_radius: a match's database end must be this close (px) to a triangulated keypoint.
        ransac_max_error: inlier reprojection threshold of the pose RANSAC (px).
        min_inliers: fewer inliers than this is a failure.
        min_inlier_ratio: inliers as a share of the 2-D-3-D correspondences, at least.
        min_coverage: share of the cells of a :data:`COVERAGE_GRID` grid over the query image
            that hold an inlier, at least.
        max_reprojection_error: median reprojection error of the inliers (px), at most.
        covisibility_clustering: estimate one pose per group of co-visible retrieved images.
        matching: how PMatch matches each query with its retrieved images.
        model: the PMatch weights and device.
    """

    top_k: int = 10
    match_radius: float = 3.0
    ransac_max_error: float = 12.0
    min_inliers: int = 100
    min_inlier_ratio: float = 0.3
    min_coverage: float = 0.25
    max_reprojection_error: float = 4.0
    covisibility_clustering: bool = False
    matching: DenseMatchingConfig = field(default_factory=DenseMatchingConfig)
    model: ModelSpec = field(default_factory=ModelSpec)

    def __post_init__(self) -> None:
        if self.top_k < 1:
            raise ValueError(f"top_k must be at least 1, got {self.top_k}")
        if self.min_inliers < 0:
            raise ValueError(f"min_inliers must be at least 0, got {self.min_inliers}")
        for name in ("match_radius", "ransac_max_error", "max_reprojection_error"):
            check_positive(name, getattr(self, name), "pixels")
        for name in ("min_inlier_ratio", "min_coverage"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"{name} must be a share in [0, 1], got {value}")


@dataclass
class QueryResult:
    """What happened to one query (also its JSON log entry)."""

    name: str
    camera: pycolmap.Camera | None = None  # the log spells it "MODEL WIDTH HEIGHT params..."
    intrinsics: str = "given"  # one of INTRINSICS_SOURCES
    qvec: list[float] | None = None  # (w, x, y, z) of R
    tvec: list[float] | None = None
    inliers: int = 0
    correspondences: int = 0
    retrieved: list[str] = field(default_factory=list)
    matches: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    failure: str | None = None
    inlier_ratio: float = 0.0
    coverage: float = 0.0
    reprojection_error: float | None = None
    inlier_points3D: list[int] = field(default_factory=list)
    inlier_points2D: list[list[float]] = field(default_factory=list)


INTRINSICS_SOURCES = ("given", "exif", "estimated")
"""Where a query's intrinsics come from: an intrinsics list or the shared camera; EXIF; or nowhere,
so that the focal length and the distortion parameters are estimated with the pose."""


def query_camera(path: Path, name: str, intrinsics: Mapping[str, pycolmap.Camera] | None,
                 shared: pycolmap.Camera | None) -> tuple[pycolmap.Camera, str]:
    """The camera of a query and where its intrinsics come from (one of :data:`INTRINSICS_SOURCES`).

    Args:
        path: the query image file.
        name: its name, the key of ``intrinsics``.
        intrinsics: query name -> camera (``None``: ``shared``, else the image).
        shared: one camera for every query (``None``: the image).

    Returns:
        ``(camera, source)``: ``"given"`` from ``intrinsics`` or ``shared``; from the image,
        ``"exif"`` when its EXIF holds the focal length, else ``"estimated"``, with pycolmap's
        guess (a focal length of 1.2 times the long side) to start the estimation from.

    Raises:
        ValueError: ``intrinsics`` has no camera for ``name``.
    """
    if intrinsics is not None:
        if name not in intrinsics:
            raise ValueError(f"no intrinsics for query {name}; add a line '{name} MODEL W H params...'")
        return intrinsics[name], "given"
    if shared is not None:
        return shared, "given"
    camera = pycolmap.infer_camera_from_image(str(path))
    return camera, "exif" if camera.has_prior_focal_length else "estimated"


def check_query_cameras(queries: ImageSet, intrinsics: Mapping[str, pycolmap.Camera] | None,
                        shared: pycolmap.Camera | None) -> None:
    """Check that every query has its given camera and that the camera has the image's size.

    Args:
        queries: the query images, with their ``(H, W)`` sizes.
        intrinsics: query name -> camera from ``--intrinsics`` (``None``: not given).
        shared: the ``--camera`` of every query (``None``: not given).

    Raises:
        ValueError: a query without a camera in ``intrinsics``, or a camera of another size than
            its image; the message names the query and both sizes.
    """
    if intrinsics is None and shared is None:
        return  # the cameras come from the images themselves
    option = "--intrinsics" if intrinsics is not None else "--camera"
    for name in queries.names:
        camera, _ = query_camera(queries.root / name, name, intrinsics, shared)
        check_camera_size(camera, queries.sizes[name], option, f"query {name}")


def triangulated_keypoints(model: pycolmap.Reconstruction) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per registered image name: ``xy (K, 2)`` of its keypoints with a 3-D point and their ids ``(K,)``."""
    out = {}
    for image in model.images.values():
        if not image.has_pose:
            continue
        points = [(p.xy, p.point3D_id) for p in image.points2D if p.has_point3D()]
        xy = np.array([p[0] for p in points], np.float64).reshape(-1, 2)
        out[image.name] = (xy, np.array([p[1] for p in points], np.int64))
    return out


def tie_to_points(database_points: np.ndarray, keypoints: np.ndarray, point_ids: np.ndarray,
                  radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The keypoint nearest each of ``database_points (N, 2)`` within ``radius``.

    Returns:
        ``ids (N,)``: its 3-D point id, -1 when none is within the radius; ``offsets (N, 2)``:
        keypoint minus database point (zero where untied).
    """
    ids = np.full(len(database_points), -1, np.int64)
    offsets = np.zeros_like(database_points, dtype=np.float64)
    if len(keypoints) == 0 or len(database_points) == 0:
        return ids, offsets
    # Squared distances |a|^2 + |b|^2 - 2ab in chunks of about 4M entries (16 MB), whatever K is.
    step = max(1, 4_000_000 // len(keypoints))
    keypoints32 = keypoints.astype(np.float32)
    norms = (keypoints32 ** 2).sum(1)
    for start in range(0, len(database_points), step):
        chunk = database_points[start:start + step]
        chunk32 = chunk.astype(np.float32)
        squared = (chunk32 ** 2).sum(1)[:, None] + norms[None] - 2 * chunk32 @ keypoints32.T
        nearest = squared.argmin(1)
        close = np.linalg.norm(keypoints[nearest] - chunk, axis=1) <= radius
        rows = np.arange(start, start + len(chunk))[close]
        ids[rows] = point_ids[nearest[close]]
        offsets[rows] = keypoints[nearest[close]] - chunk[close]
    return ids, offsets


def covisible_groups(names: Sequence[str], observed: dict[str, np.ndarray]) -> list[list[str]]:
    """Connected groups of ``names`` where two images are joined when they see a common 3-D point."""
    parent = {n: n for n in names}

    def root(n: str) -> str:
        while parent[n] != n:
            parent[n] = parent[parent[n]]
            n = parent[n]
        return n
    sets = {n: set(observed[n].tolist()) for n in names}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if sets[a] & sets[b]:
                parent[root(a)] = root(b)
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(root(n), []).append(n)
    return list(groups.values())


COVERAGE_GRID = 8
"""The query image is divided into this many cells per side to measure how inliers spread."""


def coverage(points: np.ndarray, width: int, height: int, grid: int = COVERAGE_GRID) -> float:
    """The share of the cells of a ``grid`` x ``grid`` division of the image that hold a point.

    Args:
        points: ``(N, 2)`` pixel coordinates.
        width: the image width.
        height: the image height.
        grid: cells per side.

    Returns:
        A share in [0, 1].
    """
    if len(points) == 0:
        return 0.0
    cells = np.floor(points / [width, height] * grid).clip(0, grid - 1).astype(int)
    return len(np.unique(cells[:, 1] * grid + cells[:, 0])) / grid**2


def pose_support(pose: pycolmap.Rigid3d, camera: pycolmap.Camera, points2d: np.ndarray,
                 points3d: np.ndarray) -> tuple[float, float]:
    """How well a pose explains its inliers: the share in front of the camera and the median error.

    Args:
        pose: world-to-camera pose.
        camera: the query camera.
        points2d: ``(N, 2)`` inlier pixel coordinates.
        points3d: ``(N, 3)`` their world points.

    Returns:
        ``(in_front, reprojection_error)``: the share of points with positive depth, and the
        median reprojection error in pixels of those.
    """
    in_camera = pose * points3d
    front = in_camera[:, 2] > 0
    if not front.any():
        return 0.0, float("inf")
    errors = np.linalg.norm(camera.img_from_cam(in_camera[front]) - points2d[front], axis=1)
    return float(front.mean()), float(np.median(errors))


def rejection(result: QueryResult, in_front: float, config: LocalizeConfig) -> str | None:
    """Why the pose of ``result`` is not supported by its evidence, or ``None`` if it is.

    Args:
        result: the query with its inlier count, inlier ratio, coverage and reprojection error.
        in_front: the share of inliers in front of the camera.
        config: the thresholds.

    Returns:
        The reason, as the query's failure.
    """
    if result.inliers < config.min_inliers:
        return f"only {result.inliers} inliers (at least {config.min_inliers} needed)"
    if result.inlier_ratio < config.min_inlier_ratio:
        return (f"only {result.inlier_ratio:.0%} of {result.correspondences} correspondences are inliers "
                f"(at least {config.min_inlier_ratio:.0%} needed)")
    if result.coverage < config.min_coverage:
        return (f"the inliers cover {result.coverage:.0%} of the image grid (at least {config.min_coverage:.0%} "
                "needed)")
    if in_front < 1.0:
        return f"{1 - in_front:.0%} of the inliers lie behind the camera"
    if result.reprojection_error > config.max_reprojection_error:
        return (f"median reprojection error {result.reprojection_error:.1f} px (at most "
                f"{config.max_reprojection_error:g} needed)")
    return None


PLAUSIBLE_INTRINSICS = (0.1, 10.0, 1.0)
"""COLMAP's bounds of plausible intrinsics: focal length over image side, at least and at most;
largest extra parameter."""


def estimate_pose(points2d: np.ndarray, points3d: np.ndarray, camera: pycolmap.Camera, config: LocalizeConfig,
                  estimate_intrinsics: bool = False) -> tuple[dict, pycolmap.Camera] | None:
    """The query pose by pycolmap's RANSAC and refinement, with the intrinsics too if asked.

    Args:
        points2d: ``(N, 2)`` query pixel coordinates (COLMAP's convention).
        points3d: ``(N, 3)`` their world points.
        camera: the query camera (left unchanged).
        config: the RANSAC threshold.
        estimate_intrinsics: estimate the focal length with the pose (P4Pf RANSAC) and refine it
            and the camera's extra (distortion) parameters with it; the principal point stays.

    Returns:
        ``(estimate, camera)``: pycolmap's result (``cam_from_world`` world-to-camera,
        ``num_inliers``, ``inlier_mask``) and the camera it holds for, a copy of ``camera``
        (estimated where asked), or ``None`` when no pose was found or the estimated intrinsics
        are implausible (COLMAP's check: a focal length 0.1 to 10 times the image side, extra
        parameters at most 1).
    """
    camera = copy.copy(camera)
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.ransac.max_error = config.ransac_max_error
    estimation.estimate_focal_length = estimate_intrinsics
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.refine_focal_length = refinement.refine_extra_params = estimate_intrinsics
    estimate = pycolmap.estimate_and_refine_absolute_pose(points2d, points3d, camera, estimation, refinement)
    if estimate is None or (estimate_intrinsics and camera.has_bogus_params(*PLAUSIBLE_INTRINSICS)):
        return None
    return estimate, camera


def localize_query(query_path: Path, name: str, camera: pycolmap.Camera, retrieved: list[str],
                   database_paths: dict[str, Path], matcher: PairMatcher, model: pycolmap.Reconstruction,
                   keypoints: dict[str, tuple[np.ndarray, np.ndarray]], config: LocalizeConfig,
                   intrinsics: str = "given") -> QueryResult:
    """Localize one query against its retrieved model images (see the module docstring).

    ``intrinsics`` says where ``camera`` comes from (:func:`query_camera`); for ``"estimated"``
    its focal length and distortion are estimated with the pose, and the result holds the
    estimated camera.
    """
    start = time.perf_counter()
    result = QueryResult(name=name, camera=camera, intrinsics=intrinsics, retrieved=list(retrieved))
    matches = matcher([(str(query_path), str(database_paths[r])) for r in retrieved])
    per_image: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for db_name, pair in zip(retrieved, matches, strict=True):
        xy, ids = keypoints.get(db_name, (np.zeros((0, 2)), np.zeros(0, np.int64)))
        point_ids, offsets = tie_to_points(pair.keypoints1.astype(np.float64), xy, ids, config.match_radius)
        tied = point_ids >= 0
        # Moving the database end onto the keypoint moves the query end by about the same offset
        # (first order, the local warp being close to a translation at this scale).
        query_points = pair.keypoints0.astype(np.float64) + offsets
        per_image[db_name] = (query_points[tied], point_ids[tied], pair.scores[tied])
        result.matches[db_name] = int(tied.sum())
    groups = (covisible_groups(retrieved, {n: per_image[n][1] for n in retrieved})
              if config.covisibility_clustering else [list(retrieved)])
    best = None
    for group in groups:
        q = np.concatenate([per_image[n][0] for n in group])
        ids = np.concatenate([per_image[n][1] for n in group])
        scores = np.concatenate([per_image[n][2] for n in group])
        if len(ids) == 0:
            continue
        # One correspondence per 3-D point: the most confident match.
        order = np.argsort(-scores, kind="stable")
        _, first = np.unique(ids[order], return_index=True)
        keep = order[first]
        q, ids = q[keep], ids[keep]
        xyz = np.array([model.point3D(int(i)).xyz for i in ids], np.float64)
        estimate = (estimate_pose(q, xyz, camera, config, intrinsics == "estimated") if len(ids) >= 4
                    else None)
        if estimate is not None and (best is None or estimate[0]["num_inliers"] > best[0]["num_inliers"]):
            best = (*estimate, q, ids)
            result.correspondences = len(ids)
        elif best is None:
            result.correspondences = max(result.correspondences, len(ids))
    result.seconds = round(time.perf_counter() - start, 3)
    if best is None:
        result.failure = ("no match reached a triangulated model point" if result.correspondences == 0
                          else "pose estimation failed")
        return result
    estimate, camera, q, ids = best
    result.camera = camera
    pose, mask = estimate["cam_from_world"], np.asarray(estimate["inlier_mask"], bool)
    result.inliers = int(estimate["num_inliers"])
    result.inlier_ratio = round(result.inliers / len(ids), 4)
    result.coverage = round(coverage(q[mask], camera.width, camera.height), 4)
    xyz = np.array([model.point3D(int(i)).xyz for i in ids[mask]], np.float64).reshape(-1, 3)
    in_front, error = pose_support(pose, camera, q[mask], xyz)
    result.reprojection_error = round(error, 3)
    result.failure = rejection(result, in_front, config)
    if result.failure:
        return result
    x, y, z, w = np.asarray(pose.rotation.quat, float)  # pycolmap stores (x, y, z, w)
    result.qvec, result.tvec = [w, x, y, z], np.asarray(pose.translation, float).tolist()
    result.inlier_points3D, result.inlier_points2D = ids[mask].tolist(), q[mask].tolist()
    return result


def localize(model_dir: Path, image_root: Path, queries: Sequence[Path], output: Path, matcher: PairMatcher,
             descriptors: Callable[[Sequence[Path]], np.ndarray], config: LocalizeConfig = LocalizeConfig(),
             intrinsics: dict[str, pycolmap.Camera] | None = None, shared_camera: pycolmap.Camera | None = None,
             query_root: Path | None = None) -> list[QueryResult]:
    """Localize every query; writes ``output`` (poses) and ``output`` with ``.json`` (per-query log).

    Args:
        model_dir: a COLMAP model.
        image_root: its images (names as in the model); relative paths are taken from the
            current folder.
        queries: query image files; their names are relative to ``query_root`` when given.
        output: the poses file to write.
        matcher: matches pairs of absolute image file paths (query first).
        descriptors: global descriptors ``(n, D)`` of image files, e.g.
            :func:`.retrieval.global_descriptors`.
        config: retrieval, matching and acceptance settings.
        intrinsics: query name -> camera (``None``: ``shared_camera`` or EXIF).
        shared_camera: one camera for every query (``None``: EXIF).
        query_root: the folder query names are relative to (``None``: file names).

    Returns:
        One result per query, in order; a query without a supported pose has its ``failure``.
    """
    model = read_model(model_dir)
    keypoints = triangulated_keypoints(model)
    names = sorted(keypoints)
    if not names:
        raise ValueError(f"{model_dir} has no registered image with 3-D points")
    database_paths = {n: (Path(image_root) / n).resolve() for n in names}
    missing = [n for n in names if not database_paths[n].is_file()]
    if missing:
        raise FileNotFoundError(f"{len(missing)} model images are not under {image_root}, e.g. {missing[0]}")
    database_descriptors = descriptors([database_paths[n] for n in names])
    query_names = [Path(q).relative_to(query_root).as_posix() if query_root else Path(q).name for q in queries]
    repeated = sorted({n for n in query_names if query_names.count(n) > 1} | (set(query_names) & set(names)))
    if repeated:
        raise ValueError(f"query names must be unique and differ from the model's images: {repeated[:3]} "
                         "(rename those queries, or put them in a subfolder of --queries)")
    queries = [Path(q).resolve() for q in queries]
    query_descriptors = descriptors(queries)
    similarity = query_descriptors @ database_descriptors.T
    results = []
    for index, (path, name) in enumerate(tqdm(list(zip(queries, query_names, strict=True)), desc="localizing",
                                              unit="query")):
        retrieved = [names[i] for i in np.argsort(-similarity[index], kind="stable")[:config.top_k]]
        camera, source = query_camera(path, name, intrinsics, shared_camera)
        result = localize_query(path, name, camera, retrieved, database_paths, matcher, model, keypoints, config,
                                source)
        if result.failure:
            logger.warning("%s: not localized: %s", name, result.failure)
        results.append(result)
    write_poses(output, results)
    log = [{k: format_camera(v) if k == "camera" else v for k, v in vars(r).items()
            if not k.startswith("inlier_points")} for r in results]
    write_json(output.with_suffix(".json"), log)
    return results


def register_queries(model_dir: Path, results: Sequence[QueryResult], output: Path) -> pycolmap.Reconstruction:
    """A copy of the model with the localized queries added, with their inlier observations."""
    model = read_model(model_dir)
    next_camera = max(model.cameras, default=0) + 1
    next_image = max(model.images, default=0) + 1
    for result in results:
        if result.qvec is None:
            continue
        camera = copy.copy(result.camera)
        camera.camera_id = next_camera
        model.add_camera_with_trivial_rig(camera)
        w, x, y, z = result.qvec
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([x, y, z, w])), np.array(result.tvec))
        image = pycolmap.Image(name=result.name, camera_id=next_camera, image_id=next_image)
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(np.array(xy)) for xy in result.inlier_points2D])
        model.add_image_with_trivial_frame(image, pose)
        for index, point_id in enumerate(result.inlier_points3D):
            model.add_observation(point_id, pycolmap.TrackElement(next_image, index))
        next_camera += 1
        next_image += 1
    output.mkdir(parents=True, exist_ok=True)
    model.write(str(output))
    return model


@dataclass(frozen=True)
class Localization:
    """What :func:`localize_queries` did.

    Attributes:
        results: one per query, in the order of their names under the query folder.
        poses: the poses file written (``name qw qx qy qz tx ty tz``, world-to-camera).
        log: the per-query JSON log written beside it.
        registered: the model copy with the localized queries added (``None``: not asked for).
        metrics: recall (%) and median errors against the ground truth (``None``: none given),
            see :func:`evaluate_poses`.
    """

    results: list[QueryResult]
    poses: Path
    log: Path
    registered: Path | None = None
    metrics: dict[str, float] | None = None

    @property
    def localized(self) -> int:
        """The number of queries with a pose."""
        return sum(r.qvec is not None for r in self.results)


MODEL_FILES = ("cameras.*", "images.*", "points3D.*", "rigs.*", "frames.*")
"""The files of a COLMAP model (binary or text), what ``--register`` writes."""


def localization_outputs(output: Path) -> tuple[str, ...]:
    """The names a localization writing the poses file ``output`` writes beside it (poses, log, cache)."""
    return output.name, output.with_suffix(".json").name, descriptor_cache(output).name


def descriptor_cache(output: Path) -> Path:
    """The global descriptor cache of a localization writing the poses file ``output``.

    Args:
        output: the poses file, e.g. ``out/poses.txt``.

    Returns:
        ``out/poses_descriptors.h5``: beside it, so a rerun reuses the model images' descriptors.
    """
    return output.parent / f"{output.stem}_descriptors.h5"


def localize_queries(model_dir: Path, image_root: Path, query_root: Path, output: Path,
                     config: LocalizeConfig | None = None, *,
                     intrinsics: Path | None = None, camera: pycolmap.Camera | None = None,
                     register: Path | None = None,
                     ground_truth: Path | None = None,
                     thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS,
                     on_localized: Callable[[list[QueryResult]], None] | None = None) -> Localization:
    """``pmatch-sfm localize``: every image under ``query_root`` against a model, with PMatch.

    Retrieval ranks the model images by PMatch's global descriptors (:mod:`.retrieval`, cached
    in :func:`descriptor_cache`), PMatch matches each query with its retrieved images and
    :func:`localize` estimates the poses. First no output may be an input folder or lie inside
    one, and the ``register`` folder may not contain the model; then the output file, the
    queries, the ``register`` folder, the intrinsics, the camera (and each query's size), the
    ground truth and the model's files are checked in this order before the weights load; the
    model's images after, by :func:`localize`.

    Args:
        model_dir: a COLMAP model.
        image_root: its images (names as in the model).
        query_root: the folder of query images (searched recursively); query names are
            relative to it.
        output: the poses file to write (its folder is created); the JSON log goes beside it
            with ``.json``.
        config: retrieval, matching, tying and acceptance settings, and the model (``None``: the
            defaults).
        intrinsics: a file of ``name MODEL WIDTH HEIGHT params...`` query cameras (see
            :func:`~pmatch_sfm.sfm.cameras.read_intrinsics`; ``None``: ``camera``, else EXIF).
        camera: one camera for every query (see :func:`~pmatch_sfm.sfm.cameras.parse_camera`;
            ``None``: EXIF).
        register: a folder to write a copy of the model with the localized queries into (see
            :func:`register_queries`; ``None``: none).
        ground_truth: a poses file of the true query poses to evaluate against (``None``: none).
        thresholds: ``(metres, degrees)`` recall thresholds of the evaluation.
        on_localized: called with the results once the poses and the log are written, before the
            registration and the evaluation (so a caller can report them even if those fail).

    Returns:
        The results and the written paths, with the metrics when ``ground_truth`` was given.

    Raises:
        ValueError: an output cannot be written or would write into an input folder, no query
            image was found, a camera is malformed, missing or of another size than its query, or
            the ground truth or the query names are malformed.
        FileNotFoundError: the model, its images, the intrinsics or the ground truth are missing.
        DamagedModelError: a file of the model is truncated or damaged.
    """
    config = LocalizeConfig() if config is None else config
    inputs = {"--model": model_dir, "--images": image_root, "--queries": query_root, "--intrinsics": intrinsics,
              "--ground-truth": ground_truth}
    check_output_avoids_inputs(Path(output).parent, localization_outputs(output), inputs, given=output)
    if register:
        check_output_avoids_inputs(register, MODEL_FILES, inputs, option="--register")
    check_output_file(output)
    queries = discover_images(query_root)
    if not queries.names:
        raise ValueError(f"no query images under {query_root}")
    if register:
        check_output_folder(register, "--register")
    cameras = read_intrinsics(intrinsics) if intrinsics else None
    check_query_cameras(queries, cameras, camera)
    truth = read_poses(ground_truth) if ground_truth else None
    check_model_files(model_dir)
    model = config.model.load()
    matcher = PMatchPairMatcher(model, Path("/"), config.matching)
    cache = descriptor_cache(output)

    def descriptors(paths: Sequence[Path]) -> np.ndarray:
        return global_descriptors(model, Path("/"), [str(Path(p).resolve()) for p in paths], cache)
    results = localize(model_dir, image_root, [(query_root / n).resolve() for n in queries.names], output, matcher,
                       descriptors, config, intrinsics=cameras, shared_camera=camera,
                       query_root=query_root.resolve())
    if on_localized is not None:
        on_localized(results)
    if register:
        register_queries(model_dir, results, register)
    metrics = evaluate_poses(read_poses(output), truth, thresholds) if truth is not None else None
    return Localization(results, output, output.with_suffix(".json"), register, metrics)
