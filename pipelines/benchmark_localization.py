"""Localization of views held out of a model: ``pmatch-sfm localize`` against COLMAP SIFT, one run.

Two scenes with their true cameras: the bundled one (eight views of the project's renderer) and
the SfM suite's pyrender courtyard (twelve views of another renderer,
:data:`pmatch_sfm.benchmarks.data.PYRENDER_SCENE`). In each, every third view from the second is a
query; the others are reconstructed with their true intrinsics held fixed, once with PMatch
(``reconstruct``'s defaults) and once with COLMAP SIFT (COLMAP's own mapping). Each query is then
localized with its true intrinsics:

* PMatch: ``localize_queries`` against the PMatch model;
* SIFT: the query's SIFT features matched to every image of the SIFT model (COLMAP's extractor
  and matcher), tied to the model's 3-D points through the matched keypoints, and the pose
  estimated by pycolmap's LO-RANSAC and refinement, accepted with COLMAP's registration
  thresholds (30 inliers, a quarter of the correspondences).

Both models are aligned to the truth by a similarity fitted to their own cameras' centres, which
carries the query poses into the true frame. Reported per method: queries localized, median
rotation and centre errors (the centre error relative to the scene's extent, the mean distance of
the true cameras from their centroid), recall within (1%, 1 deg), (5%, 2 deg) and (10%, 5 deg),
how many of ``--unrelated`` views of another rendered scene got a pose (none should), and the
seconds per query (the whole localization, model loading and retrieval included, over every
query, unrelated ones too).

    python -m pipelines.benchmark_localization --output benchmark_results/localization_2026-12-21
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from pmatch_sfm.benchmarks.data import EXAMPLE_SCENE, PYRENDER_SCENE, pyrender_ground_truth, repository_scene
from pmatch_sfm.metrics import camera_centre, rotation_angle_deg
from pmatch_sfm.sfm.cameras import format_camera
from pmatch_sfm.sfm.evaluate import model_poses
from pmatch_sfm.sfm.image_set import CameraConfig
from pmatch_sfm.sfm.localize import localize_queries
from pmatch_sfm.sfm.mapping import COLMAP_MAPPING
from pmatch_sfm.sfm.poses import read_poses
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct
from pmatch_sfm.strict_json import write_json
from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
from pmatch_sfm.synthetic.rendering import sample_scene

RECALL = ((0.01, 1.0), (0.05, 2.0), (0.10, 5.0))
"""(share of the scene's extent, degrees) thresholds of the recall."""
SIFT_MIN_INLIERS, SIFT_MIN_INLIER_RATIO = 30, 0.25
"""COLMAP's ``abs_pose_min_num_inliers`` and ``abs_pose_min_inlier_ratio``."""

Pose = tuple[np.ndarray, np.ndarray]


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` minimising ``|s R source + t - target|`` over ``(N, 3)`` points (Umeyama)."""
    mean_s, mean_t = source.mean(0), target.mean(0)
    a, b = source - mean_s, target - mean_t
    u, d, vt = np.linalg.svd(b.T @ a / len(a))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / a.var(0).sum())
    return scale, rotation, mean_t - scale * rotation @ mean_s


def query_errors(model: pycolmap.Reconstruction, queries: dict[str, Pose], truth: dict[str, Pose]
                 ) -> dict[str, tuple[float, float]]:
    """Query name -> (rotation error deg, centre error) in the true frame, the model aligned by its cameras."""
    own = model_poses(model)
    names = sorted(set(own) & set(truth))
    scale, rotation, shift = similarity(np.stack([camera_centre(*own[n]) for n in names]),
                                        np.stack([camera_centre(*truth[n]) for n in names]))
    errors = {}
    for name, (r, t) in queries.items():
        centre = scale * rotation @ camera_centre(r, t) + shift
        errors[name] = (rotation_angle_deg(r @ rotation.T @ truth[name][0].T),
                        float(np.linalg.norm(centre - camera_centre(*truth[name]))))
    return errors


def sift_register(query: Path, camera: pycolmap.Camera, model: pycolmap.Reconstruction,
                  database: Path) -> Pose | None:
    """The pose of ``query`` by SIFT matching against every registered image of ``model``."""
    extractor = pycolmap.FeatureExtractor.create(pycolmap.FeatureExtractionOptions(), device=pycolmap.Device.cpu)
    matcher = pycolmap.FeatureMatcher.create(pycolmap.FeatureMatchingOptions(), device=pycolmap.Device.cpu)
    keypoints, descriptors = extractor.extract_from_uint8_array(cv2.imread(str(query), cv2.IMREAD_GRAYSCALE))
    xy = pycolmap.keypoints_to_matrix(keypoints)[:, :2].astype(np.float64)
    points2d, points3d, seen = [], [], set()
    with pycolmap.Database.open(str(database)) as db:
        ids = {image.name: image.image_id for image in db.read_all_images()}
        for image in model.images.values():
            if not image.has_pose:
                continue
            for q, d in matcher.match(keypoints, descriptors, None, db.read_descriptors(ids[image.name])):
                point = image.points2D[int(d)]
                if point.has_point3D() and point.point3D_id not in seen:
                    seen.add(point.point3D_id)
                    points2d.append(xy[q])
                    points3d.append(model.points3D[point.point3D_id].xyz)
    if len(points2d) < SIFT_MIN_INLIERS:
        return None
    estimate = pycolmap.estimate_and_refine_absolute_pose(np.array(points2d), np.array(points3d), camera)
    if estimate is None or estimate["num_inliers"] < max(SIFT_MIN_INLIERS, SIFT_MIN_INLIER_RATIO * len(points2d)):
        return None
    pose = estimate["cam_from_world"]
    return pose.rotation.matrix(), np.asarray(pose.translation)


def summarise(errors: dict[str, tuple[float, float]], queries: list[str], extent: float,
              unrelated_posed: int, unrelated: int) -> dict[str, float | int | str]:
    """The row of one method: localized, median errors, recall at :data:`RECALL`, unrelated queries posed."""
    rotations = [errors[n][0] if n in errors else np.inf for n in queries]
    centres = [errors[n][1] / extent if n in errors else np.inf for n in queries]
    row = {"localized": f"{len(errors)}/{len(queries)}", "median_rotation_deg": round(float(np.median(rotations)), 3),
           "median_centre_%_extent": round(100 * float(np.median(centres)), 3)}
    for share, degrees in RECALL:
        within = [r <= degrees and c <= share for r, c in zip(rotations, centres, strict=True)]
        row[f"recall_{100 * share:g}%_{degrees:g}deg"] = round(100 * float(np.mean(within)), 1)
    return row | {"unrelated_posed": f"{unrelated_posed}/{unrelated}"}


def unrelated_views(folder: Path, count: int) -> Path:
    """``count`` 640x480 views of another rendered scene (random textures) in ``folder``."""
    rng = np.random.default_rng(5)
    photos = [cv2.GaussianBlur((rng.random((256, 256, 3)) * 255).astype(np.uint8), (0, 0), 2) for _ in range(4)]
    scene = sample_scene(photos, np.random.default_rng(3), "boxes")
    images, _ = write_scene(render_views(scene, orbit_cameras(count, (480, 640), arc_deg=30)), folder, prefix="other")
    return images


def held_out(names: list[str]) -> list[str]:
    """Every third of the sorted ``names``, from the second on: the queries of a scene."""
    return sorted(names)[1::3]


def benchmark_scene(image_dir: Path, truth_dir: Path, unrelated: list[Path], work: Path) -> list[dict]:
    """The rows of PMatch and COLMAP SIFT on one scene (see the module docstring)."""
    truth_model = pycolmap.Reconstruction(str(truth_dir))
    truth = model_poses(truth_model)
    centres = np.stack([camera_centre(*pose) for pose in truth.values()])
    extent = float(np.linalg.norm(centres - centres.mean(0), axis=1).mean())
    cameras = {im.name: truth_model.cameras[im.camera_id] for im in truth_model.images.values()}
    queries_held = held_out(list(truth))
    camera = cameras[queries_held[0]]
    known = CameraConfig(mode="single", model=camera.model.name, params=",".join(f"{p:.17g}" for p in camera.params))
    (work / "model_images").mkdir(parents=True)
    (work / "queries").mkdir()
    for name in sorted(truth):
        shutil.copy(image_dir / name, work / ("queries" if name in queries_held else "model_images") / name)
    for path in unrelated:
        shutil.copy(path, work / "queries" / path.name)
    queries = sorted(p.name for p in (work / "queries").iterdir())
    (work / "intrinsics.txt").write_text("".join(f"{n} {format_camera(camera)}\n" for n in queries))
    rows = []

    def row(method: str, model: pycolmap.Reconstruction, posed: dict[str, Pose], seconds: float) -> dict:
        held = {n: pose for n, pose in posed.items() if n in queries_held}
        return {"method": method, **summarise(query_errors(model, held, truth), queries_held, extent,
                                              len(posed) - len(held), len(unrelated)),
                "seconds_per_query": round(seconds / len(queries), 2)}
    # PMatch: reconstruct's defaults with the known camera, then localize.
    reconstruct(work / "model_images", work / "pmatch", ReconstructConfig(camera=known))
    started = time.perf_counter()
    localize_queries(work / "pmatch" / "sparse" / "0", work / "model_images", work / "queries",
                     work / "pmatch_poses" / "poses.txt", intrinsics=work / "intrinsics.txt")
    rows.append(row("pmatch", pycolmap.Reconstruction(str(work / "pmatch" / "sparse" / "0")),
                    read_poses(work / "pmatch_poses" / "poses.txt"), time.perf_counter() - started))
    # COLMAP SIFT: COLMAP's mapping with the known camera, then SIFT registration.
    reconstruct(work / "model_images", work / "sift", ReconstructConfig(matcher="sift", camera=known,
                                                                        mapping=COLMAP_MAPPING))
    model = pycolmap.Reconstruction(str(work / "sift" / "sparse" / "0"))
    started = time.perf_counter()
    posed = {n: pose for n in queries
             if (pose := sift_register(work / "queries" / n, camera, model, work / "sift" / "database.db"))}
    rows.append(row("sift", model, posed, time.perf_counter() - started))
    return [{"scene": image_dir.parent.name, "queries": ", ".join(queries_held), **r} for r in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--unrelated", type=int, default=2, help="views of another scene localized too")
    parser.add_argument("--output", type=Path, help="folder for results.json and results.md")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch)
        unrelated = sorted(unrelated_views(work / "unrelated", args.unrelated).iterdir()) if args.unrelated else []
        pyrender_truth, _ = pyrender_ground_truth(work / "pyrender_truth")
        scene = repository_scene(EXAMPLE_SCENE)
        for index, (image_dir, truth_dir) in enumerate([(scene / "images", scene / "ground_truth"),
                                                        (PYRENDER_SCENE / "images", pyrender_truth)]):
            rows += benchmark_scene(image_dir, truth_dir, unrelated, work / str(index))
    header = list(rows[0])
    text = "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(str(r[k]) for k in header) + " |" for r in rows])
    print(text)
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        write_json(args.output / "results.json", {"unrelated": args.unrelated, "rows": rows})
        (args.output / "results.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
