"""PMatch against the matchers users would pick instead, every method in the same run.

Suites (``--suites``, all by default); metrics are explained in ``pipelines/README.md``:

* ``real``: Middlebury motorcycle (scikit-image, disparity ground truth) and graf1 -> graf3
  (Debian opencv-doc, homography ground truth): matches, precision at 1/3/5 px; for the
  motorcycle also the share of matches near depth edges and the 3 px precision near and away from
  them; for graf the corner error of an OpenCV RANSAC homography; for dense methods the dense PCK over the pixels
  with ground truth and the share of pixels above the sampling threshold.
* ``homography``: HPatches-like pairs generated with fixed seeds from a folder of photos (strong
  perspective, illumination and blur changes), corner-error AUC at 3/5/10 px.
* ``pose``: pairs of rendered scenes with ground-truth cameras (benchmark textures only),
  essential matrix with RANSAC, pose AUC at 5/10/20 degrees, and the matches' Sampson distance
  to the true epipolar geometry.
* ``sfm``: the bundled example scene and more rendered scenes through the same reconstruction
  code for every method: registered images, pose AUC, rotation error, track length,
  reprojection error, points, seconds per stage.
* ``speed``: seconds per pair at 480x640 and peak memory growth, same threads for everyone.

Every method sees the same images at their native size (each resizes internally as it was
designed to); every pose or homography comes from the same OpenCV RANSAC. A method that fails
on a pair records the failure (infinite error) and the suite continues.

    python -m pipelines.benchmark --quick                      # everything, under 10 minutes
    python -m pipelines.benchmark --suites real pose --methods pmatch sift aliked-lightglue
"""

from __future__ import annotations

import argparse
import logging
import platform
import resource
import tempfile
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import torch

import pmatch_sfm
from pmatch_sfm.log import set_colmap_verbosity
from pmatch_sfm.metrics import (
    auc,
    corner_error,
    disparity_errors,
    distance_to_depth_edges,
    epipolar_errors,
    estimate_homography,
    homography_errors,
    precision_at,
    relative_pose,
    relative_pose_error,
    values_at_pixels,
)
from pmatch_sfm.model.spec import ModelSpec
from pmatch_sfm.strict_json import write_json

from .methods import Method, MethodPairMatcher, PMatchMethod, build_methods

logger = logging.getLogger("pipelines.benchmark")

SUITES = ("real", "homography", "pose", "sfm", "speed")
DEFAULT_METHODS = ("pmatch", "sift", "aliked-lightglue", "disk-lightglue", "xfeat-lighterglue")
OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")
# Motorcycle matches closer than this (pixels) to a disparity jump of more than 2 px are reported
# apart: PMatch's wrong matches lie mostly within this band (model card, depth-edge section).
DEPTH_EDGE_BAND_PX = 16.0
EXAMPLE_SCENE = Path(__file__).resolve().parents[1] / "examples" / "scene"
PYRENDER_SCENE = Path(__file__).resolve().parent / "data" / "pyrender_courtyard"
"""A scene made by another renderer (pyrender), with its true cameras (:mod:`pipelines.make_pyrender_scene`)."""


def pyrender_ground_truth(folder: Path) -> tuple[Path, str]:
    """The ground-truth model of :data:`PYRENDER_SCENE` written into ``folder``, and its shared
    PINHOLE intrinsics as ``--camera-params`` spell them."""
    import json

    from pmatch_sfm.synthetic.colmap_scenes import ground_truth_model
    from pmatch_sfm.synthetic.rendering import Camera

    views = json.loads((PYRENDER_SCENE / "cameras.json").read_text())
    names = sorted(views)
    cameras = [Camera(np.array(views[n]["K"]), np.array(views[n]["R"]), np.array(views[n]["t"]),
                      cv2.imread(str(PYRENDER_SCENE / "images" / n)).shape[:2]) for n in names]
    folder.mkdir(parents=True, exist_ok=True)
    ground_truth_model(cameras, names).write(str(folder))
    k = cameras[0].K
    return folder, f"{k[0, 0]:.17g},{k[1, 1]:.17g},{k[0, 2]:.17g},{k[1, 2]:.17g}"


def _timed_match(method: Method, image0: np.ndarray, image1: np.ndarray):
    """``(k0, k1, scores, seconds)``, or ``None`` with the error logged if the method fails."""
    start = time.perf_counter()
    try:
        k0, k1, scores = method.match(image0, image1)
    except Exception:  # a failing method is a result, not the end of the benchmark
        logger.warning("%s failed:\n%s", method.name, traceback.format_exc())
        return None
    return k0, k1, scores, time.perf_counter() - start


def _opencv_shift(homography: np.ndarray) -> np.ndarray:
    """A homography between OpenCV pixels (integer centres) as one between COLMAP pixels."""
    shift = np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]])
    return shift @ homography @ np.linalg.inv(shift)


def _dense_extras(method: Method, image0: np.ndarray, image1: np.ndarray, truth_of) -> dict[str, float]:
    """Dense PCK over ground-truth pixels of image 0 and the share of confident pixels (dense methods)."""
    if not hasattr(method, "dense"):
        return {}
    result = method.dense(image0, image1)
    source, target = result.pixels("0to1")
    source, target = source.reshape(-1, 2).numpy(), target[0].reshape(-1, 2).numpy()
    errors, valid = truth_of(source, target)
    certainty = result.certainty0to1[0].reshape(-1).numpy()
    threshold = getattr(method, "threshold", 0.05)
    return {f"dense_pck{k[1:]}": v for k, v in precision_at(errors[valid]).items()} | {
        "confident_share": float(100 * np.mean(certainty >= threshold))}


def _precision_by_depth_edges(errors: np.ndarray, edge_distance: np.ndarray) -> dict[str, float]:
    """Share of matches within :data:`DEPTH_EDGE_BAND_PX` of a depth edge, and the 3 px precision
    of those and of the rest (``(N,)`` errors and distances to the nearest edge, pixels)."""
    near = edge_distance < DEPTH_EDGE_BAND_PX
    return {"near_depth_edges_%": float(100 * near.mean()) if near.size else float("nan"),
            "@3px_near_edges": precision_at(errors[near], (3.0,))["@3px"],
            "@3px_off_edges": precision_at(errors[~near], (3.0,))["@3px"]}


def suite_real(methods: dict[str, Method], quick: bool) -> list[dict]:
    """Motorcycle (disparity) and graf1 -> graf3 (homography)."""
    from skimage import data

    rows = []
    left, right, disparity = data.stereo_motorcycle()
    edge_distance = distance_to_depth_edges(disparity)

    def stereo_truth(k0, k1):
        return disparity_errors(disparity, k0, k1)
    graf = None
    if (OPENCV_DATA / "graf1.png").exists():
        storage = cv2.FileStorage(str(OPENCV_DATA / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
        node = storage.getFirstTopLevelNode()
        graf = (cv2.cvtColor(cv2.imread(str(OPENCV_DATA / "graf1.png")), cv2.COLOR_BGR2RGB),
                cv2.cvtColor(cv2.imread(str(OPENCV_DATA / "graf3.png")), cv2.COLOR_BGR2RGB), _opencv_shift(node.mat()))
    else:
        logger.warning("graf1/graf3 missing: install them with `apt-get install -y opencv-doc`")
    for name, method in methods.items():
        out = _timed_match(method, left, right)
        row = {"method": name, "pair": "motorcycle"}
        if out is not None:
            k0, k1, _, seconds = out
            errors, valid = stereo_truth(k0, k1)
            row |= {"matches": int(valid.sum()), **precision_at(errors[valid]), "seconds": round(seconds, 2)}
            row |= _precision_by_depth_edges(errors[valid], values_at_pixels(edge_distance, k0[valid]))
            row |= _dense_extras(method, left, right, stereo_truth)
        rows.append(row)
        if graf is None:
            continue
        image0, image1, homography = graf
        out = _timed_match(method, image0, image1)
        row = {"method": name, "pair": "graf1-graf3"}
        if out is not None:
            k0, k1, _, seconds = out
            row |= {"matches": len(k0), **precision_at(homography_errors(homography, k0, k1)),
                    "corner_error_px": round(corner_error(homography, estimate_homography(k0, k1),
                                                          image0.shape[:2]), 3), "seconds": round(seconds, 2)}

            def plane_truth(k0, k1, h=homography):
                return homography_errors(h, k0, k1), np.ones(len(k0), bool)
            row |= _dense_extras(method, image0, image1, plane_truth)
        rows.append(row)
    return rows


def _benchmark_photos() -> list[np.ndarray]:
    from pmatch_sfm.training.photos import load_photos, photo_files
    return load_photos(photo_files("benchmark"))


def suite_homography(methods: dict[str, Method], quick: bool, photo_dir: Path | None = None) -> list[dict]:
    """Corner-error AUC on generated HPatches-like pairs (fixed seeds)."""
    from pmatch_sfm.synthetic.homography_pairs import HomographyConfig, sample_pair_and_homography
    from pmatch_sfm.synthetic.photometric import PhotometricConfig
    from pmatch_sfm.training.photos import load_photos

    photos = (load_photos(sorted(p for p in photo_dir.iterdir() if p.suffix.lower() in {".jpg", ".png"}))
              if photo_dir else _benchmark_photos())
    # Strong perspective and scale change, illumination change and blur in every pair.
    config = HomographyConfig(image_size=(480, 640), perspective=0.2, max_scale_ratio=2.5)
    photometric = PhotometricConfig(brightness=0.25, contrast=1.6, gamma=1.6, blur_probability=0.5)
    count = 6 if quick else 30
    pairs = [sample_pair_and_homography(photos[i % len(photos)], np.random.default_rng(1000 + i), config, photometric)
             for i in range(count)]
    rows = []
    for name, method in methods.items():
        errors, seconds = [], []
        for sample, homography in pairs:
            image0, image1 = (_to_uint8(sample[k]) for k in ("image0", "image1"))
            out = _timed_match(method, image0, image1)
            if out is None:
                errors.append(np.inf)
                continue
            errors.append(corner_error(homography, estimate_homography(out[0], out[1]), image0.shape[:2]))
            seconds.append(out[3])
        rows.append({"method": name, "pairs": count, **auc(np.array(errors), (3.0, 5.0, 10.0)),
                     "failures": int(np.isinf(errors).sum()), "seconds_per_pair": _mean(seconds)})
    return rows


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    return (image.permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 3) if values else None


def pose_rows(methods: dict[str, Method], pairs: list[tuple], load=lambda image: image) -> list[dict]:
    """Pose AUC@5/10/20 of every method over ``(image0, image1, K0, K1, R, t)`` pairs, and the
    precision of its matches against the true epipolar geometry (Sampson distance,
    :func:`pmatch_sfm.metrics.epipolar_errors`): the mean over pairs of the share within 1 px (a
    pair without matches counts 0) and the median over pairs with matches of their median distance.

    ``load`` turns a pair's image entry into an RGB array (identity for arrays, a reader for paths).
    """
    rows = []
    for name, method in methods.items():
        errors, seconds, within_1px, medians = [], [], [], []
        for image0, image1, k0, k1, rotation, translation in pairs:
            out = _timed_match(method, load(image0), load(image1))
            if out is None or not len(out[0]):
                errors.append(np.inf)
                within_1px.append(0.0)
                continue
            errors.append(relative_pose_error(out[0], out[1], k0, k1, rotation, translation))
            seconds.append(out[3])
            distances = epipolar_errors(out[0], out[1], k0, k1, rotation, translation)
            within_1px.append(100 * float(np.mean(distances <= 1.0)))
            medians.append(float(np.median(distances)))
        rows.append({"method": name, "pairs": len(pairs), **auc(np.array(errors), (5.0, 10.0, 20.0)),
                     "failures": int(np.isinf(errors).sum()), "sampson_@1px": _mean(within_1px),
                     "sampson_median_px": round(float(np.median(medians)), 3) if medians else None,
                     "seconds_per_pair": _mean(seconds)})
    return rows


def rendered_pose_pairs(count: int) -> list[tuple]:
    """``count`` fixed rendered-scene pairs ``(image0, image1, K0, K1, R, t)``, 480x640, at least
    20% co-visible, textured with the benchmark photos."""
    from pmatch_sfm.synthetic.rendering import correspondence, render, sample_cameras, sample_scene

    photos = _benchmark_photos()
    pairs = []
    rng = np.random.default_rng(2024)
    while len(pairs) < count:
        scene = sample_scene(photos, rng)
        cam0, cam1 = sample_cameras(rng, scene, (480, 640), max_angle_deg=40)
        view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
        if correspondence(view0, view1)[1].mean() >= 0.2:
            pairs.append((view0.image, view1.image, cam0.K, cam1.K, *relative_pose(cam0.R, cam0.t, cam1.R, cam1.t)))
    return pairs


def suite_pose(methods: dict[str, Method], quick: bool, pairs: int = 40) -> list[dict]:
    """Relative pose AUC on ``pairs`` rendered-scene pairs with ground-truth cameras (6 if quick)."""
    return pose_rows(methods, rendered_pose_pairs(6 if quick else pairs))


def suite_dataset_pose(methods: dict[str, Method], pairs: list[tuple], quick: bool) -> list[dict]:
    """Pose AUC on a real dataset's pairs (MegaDepth-1500 / ScanNet-1500 protocol), images read from disk."""
    from pmatch_sfm.images import load_image

    return pose_rows(methods, pairs[:20] if quick else pairs, load_image)


def suite_sfm(methods: dict[str, Method], quick: bool, adjust_keypoints: bool = True) -> list[dict]:
    """The bundled example and rendered scenes through :func:`pmatch_sfm.sfm.reconstruct.reconstruct`.

    PMatch runs as ``pmatch-sfm reconstruct`` does (its own pair matcher, with the method's
    settings), and so do the sparse peers; SIFT runs as COLMAP does (its own mapping, unchanged:
    :data:`~pmatch_sfm.sfm.mapping.COLMAP_MAPPING`). ``adjust_keypoints`` switches the merging's
    keypoint adjustment. The scenes of the project's renderer start from EXIF or default
    intrinsics; the scene of another renderer (``pyrender``, 12 views) is given its true
    intrinsics, which every method holds fixed.
    """
    from pmatch_sfm.sfm.image_set import CameraConfig
    from pmatch_sfm.sfm.keypoint_adjustment import AdjustmentConfig
    from pmatch_sfm.sfm.mapping import COLMAP_MAPPING
    from pmatch_sfm.sfm.reconstruct import ReconstructConfig, ReconstructionError, reconstruct
    from pmatch_sfm.sfm.tracks import MergeConfig
    from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
    from pmatch_sfm.synthetic.rendering import sample_scene

    merge = MergeConfig(adjustment=AdjustmentConfig() if adjust_keypoints else None)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        scenes = [("example", EXAMPLE_SCENE / "images", EXAMPLE_SCENE / "ground_truth", CameraConfig())]
        photos = _benchmark_photos()
        for index, kind in enumerate([] if quick else ["room", "planes"]):
            scene = sample_scene(photos, np.random.default_rng(50 + index), kind)
            cameras = orbit_cameras(8, (480, 640), target=(0.0, 0.0, 2.0), distance=4.0, arc_deg=50,
                                    elevation_wobble_deg=6, elevation_deg=10)
            image_dir, truth = write_scene(render_views(scene, cameras), Path(scratch) / kind)
            scenes.append((kind, image_dir, truth, CameraConfig()))
        if not quick:
            truth, params = pyrender_ground_truth(Path(scratch) / "pyrender_truth")
            scenes.append(("pyrender", PYRENDER_SCENE / "images", truth,
                           CameraConfig(mode="single", model="PINHOLE", params=params)))
        for scene_name, image_dir, truth, camera in scenes:
            for name, method in methods.items():
                output = Path(scratch) / f"{scene_name}-{name.replace(':', '_').replace('/', '_')}"
                config, matcher = ReconstructConfig(matcher="sift", mapping=COLMAP_MAPPING, camera=camera), None
                if isinstance(method, PMatchMethod):
                    config = ReconstructConfig(model=ModelSpec(method.weights), matching=method.matching_config(),
                                               merge=merge, camera=camera)
                elif name != "sift":
                    config = ReconstructConfig(merge=merge, camera=camera)
                    matcher = MethodPairMatcher(method, image_dir)
                row = {"scene": scene_name, "method": name}
                try:
                    summary = reconstruct(image_dir, output, config, ground_truth=truth, matcher=matcher).to_dict()
                except ReconstructionError as error:
                    rows.append(row | {"registered": 0, "error": str(error)})
                    continue
                truth_errors = summary["ground_truth"]
                rows.append(row | {
                    "registered": f"{summary['models'][0]['registered_images']}/{summary['images']}",
                    "median_rotation_deg": _round(truth_errors["median_rotation_error_deg"]),
                    **{k: round(v, 1) for k, v in truth_errors.items() if k.startswith("auc@")},
                    "track_length": summary["models"][0]["mean_track_length"],
                    "reprojection_px": summary["models"][0]["mean_reprojection_error"],
                    "points": summary["models"][0]["points"],
                    "seconds": {k: v for k, v in summary["seconds"].items() if v}})
    return rows


def _round(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def suite_speed(methods: dict[str, Method], quick: bool) -> list[dict]:
    """Seconds per pair (median of repeats after a warm-up) and peak memory growth at 480x640."""
    from skimage import data

    image0 = cv2.resize(data.astronaut(), (640, 480))
    image1 = cv2.warpAffine(image0, cv2.getRotationMatrix2D((320, 240), 10, 1.1), (640, 480))
    repeats = 2 if quick else 5
    rows = []
    for name, method in methods.items():
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if _timed_match(method, image0, image1) is None:
            rows.append({"method": name, "error": "failed"})
            continue
        times = [_timed_match(method, image0, image1)[3] for _ in range(repeats)]
        grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before
        rows.append({"method": name, "seconds_per_pair": round(float(np.median(times)), 3),
                     "peak_memory_growth_mib": round(grown, 1)})
    return rows


def markdown(results: dict[str, list[dict]]) -> str:
    """One table per suite; nested values (per-stage seconds) are printed inline."""
    lines = []
    for suite, rows in results.items():
        if not rows:
            continue
        header = list(dict.fromkeys(key for row in rows for key in row))
        lines += [f"### {suite}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for row in rows:
            cells = []
            for key in header:
                value = row.get(key, "")
                if isinstance(value, float):
                    value = f"{value:.1f}" if abs(value) >= 10 else f"{value:.3g}"
                elif isinstance(value, dict):
                    value = ", ".join(f"{k} {v:.1f}" for k, v in value.items())
                cells.append(str(value))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def environment() -> dict[str, str | int]:
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "torch": torch.__version__, "pycolmap": pycolmap.__version__,
            "opencv": cv2.__version__, "pmatch_sfm": pmatch_sfm.__version__}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suites", nargs="+", choices=SUITES, default=list(SUITES))
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS),
                        help="pmatch, pmatch:<weights or checkpoint>, sift, aliked-lightglue, disk-lightglue, "
                        "xfeat-lighterglue")
    parser.add_argument("--quick", action="store_true", help="fewer pairs and scenes (under 10 minutes)")
    parser.add_argument("--pose-pairs", type=int, default=40,
                        help="pose suite: rendered pairs (default 40; the first 40 of any count are the same)")
    parser.add_argument("--photos", type=Path, help="homography suite: folder of photos (e.g. HPatches images)")
    parser.add_argument("--megadepth", nargs="+", metavar=("ROOT", "SCENE_INFO"),
                        help="also run MegaDepth pose: dataset root and scene-info files (e.g. LoFTR's "
                        "megadepth_test_1500_scene_info/*.npz)")
    parser.add_argument("--scannet", nargs=3, metavar=("ROOT", "INDEX", "INTRINSICS"),
                        help="also run ScanNet pose: root, LoFTR index .npz (e.g. scannet_test_1500/test.npz), "
                        "intrinsics .npz")
    parser.add_argument("--no-adjust-keypoints", dest="adjust_keypoints", action="store_false",
                        help="sfm suite: keep the merged keypoints' averaged positions (as reconstruct's flag)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for every method")
    parser.add_argument("--output", type=Path, default=Path("benchmark_results"), help="folder for JSON and markdown")
    args = parser.parse_args()
    if args.pose_pairs < 1:
        parser.error(f"--pose-pairs must be at least 1, got {args.pose_pairs}")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    set_colmap_verbosity(False)  # COLMAP's warnings only, as the command line shows them
    torch.set_num_threads(args.threads)
    methods = build_methods(args.methods)
    results: dict[str, list[dict]] = {}
    for suite in args.suites:
        start = time.perf_counter()
        if suite == "homography":
            results[suite] = suite_homography(methods, args.quick, args.photos)
        elif suite == "pose":
            results[suite] = suite_pose(methods, args.quick, args.pose_pairs)
        elif suite == "sfm":
            results[suite] = suite_sfm(methods, args.quick, args.adjust_keypoints)
        else:
            results[suite] = {"real": suite_real, "speed": suite_speed}[suite](methods, args.quick)
        logger.info("suite %s done in %.0f s", suite, time.perf_counter() - start)
        print(markdown({suite: results[suite]}))
    if args.megadepth:
        from pmatch_sfm.training.datasets import megadepth_pose_pairs
        if len(args.megadepth) < 2:
            parser.error("--megadepth takes a dataset root and at least one scene-info file")
        root, *infos = args.megadepth
        results["megadepth"] = suite_dataset_pose(methods, megadepth_pose_pairs(Path(root), [Path(i) for i in infos]),
                                                  args.quick)
        print(markdown({"megadepth": results["megadepth"]}))
    if args.scannet:
        from pmatch_sfm.training.datasets import scannet_pose_pairs
        results["scannet"] = suite_dataset_pose(methods, scannet_pose_pairs(*(Path(a) for a in args.scannet)),
                                                args.quick)
        print(markdown({"scannet": results["scannet"]}))
    args.output.mkdir(parents=True, exist_ok=True)
    report = {"environment": environment(), "arguments": {k: str(v) for k, v in vars(args).items()},
              "results": results}
    write_json(args.output / "benchmark.json", report, default=str)
    (args.output / "benchmark.md").write_text(
        f"Run {report['environment']['date']} on {report['environment']['processor']}, "
        f"{args.threads} threads; versions: " + ", ".join(f"{k} {v}" for k, v in report["environment"].items()
                                                         if k not in ("date", "machine", "processor")) +
        "\n\n" + markdown(results))
    print(f"results: {args.output / 'benchmark.json'}, {args.output / 'benchmark.md'}")


if __name__ == "__main__":
    main()
