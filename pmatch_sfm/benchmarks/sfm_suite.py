"""The ``sfm`` suite: whole scenes through :func:`pmatch_sfm.sfm.reconstruct.reconstruct` for every method.

The bundled example scene and, unless quick, two more rendered scenes (a room and free planes)
and the 12-view courtyard of another renderer (:data:`~pmatch_sfm.benchmarks.data.PYRENDER_SCENE`);
registered images, pose AUC, rotation error, track length, reprojection error, points and seconds
per stage.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ..model.spec import ModelSpec
from ..sfm.image_set import CameraConfig
from ..sfm.keypoint_adjustment import AdjustmentConfig
from ..sfm.mapping import COLMAP_MAPPING
from ..sfm.reconstruct import ReconstructConfig, ReconstructionError, reconstruct
from ..sfm.tracks import MergeConfig
from ..synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
from ..synthetic.rendering import sample_scene
from .data import EXAMPLE_SCENE, PYRENDER_SCENE, benchmark_photos, pyrender_ground_truth, repository_scene
from .method_names import SIFT
from .methods import Method, MethodPairMatcher, PMatchMethod

Scene = tuple[str, Path, Path, CameraConfig]
"""``(name, image folder, ground-truth model folder, camera settings)``."""


def _round(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def _scenes(scratch: Path, quick: bool) -> list[Scene]:
    """The scenes of the suite, the rendered ones written under ``scratch``.

    The scenes of the project's renderer start from EXIF or default intrinsics; the pyrender
    scene is given its true intrinsics, which every method holds fixed.
    """
    example = repository_scene(EXAMPLE_SCENE)
    scenes = [("example", example / "images", example / "ground_truth", CameraConfig())]
    if quick:
        return scenes
    photos = benchmark_photos()
    for index, kind in enumerate(["room", "planes"]):
        scene = sample_scene(photos, np.random.default_rng(50 + index), kind)
        cameras = orbit_cameras(8, (480, 640), target=(0.0, 0.0, 2.0), distance=4.0, arc_deg=50,
                                elevation_wobble_deg=6, elevation_deg=10)
        image_dir, truth = write_scene(render_views(scene, cameras), scratch / kind)
        scenes.append((kind, image_dir, truth, CameraConfig()))
    truth, params = pyrender_ground_truth(scratch / "pyrender_truth")
    scenes.append(("pyrender", PYRENDER_SCENE / "images", truth,
                   CameraConfig(mode="single", model="PINHOLE", params=params)))
    return scenes


def suite_sfm(methods: dict[str, Method], quick: bool, adjust_keypoints: bool = True) -> list[dict]:
    """One row per scene and method.

    PMatch runs as ``pmatch-sfm reconstruct`` does (its own pair matcher, with the method's
    settings), and so do the sparse peers; SIFT runs as COLMAP does (its own mapping, unchanged:
    :data:`~pmatch_sfm.sfm.mapping.COLMAP_MAPPING`). ``adjust_keypoints`` switches the merging's
    keypoint adjustment.
    """
    merge = MergeConfig(adjustment=AdjustmentConfig() if adjust_keypoints else None)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for scene_name, image_dir, truth, camera in _scenes(Path(scratch), quick):
            for name, method in methods.items():
                output = Path(scratch) / f"{scene_name}-{name.replace(':', '_').replace('/', '_')}"
                config, matcher = ReconstructConfig(matcher="sift", mapping=COLMAP_MAPPING, camera=camera), None
                if isinstance(method, PMatchMethod):
                    config = ReconstructConfig(model=ModelSpec(method.weights), matching=method.matching_config(),
                                               merge=merge, camera=camera)
                elif name != SIFT:
                    config = ReconstructConfig(merge=merge, camera=camera)
                    matcher = MethodPairMatcher(method, image_dir)
                row = {"scene": scene_name, "method": name}
                try:
                    summary = reconstruct(image_dir, output, config, ground_truth=truth, matcher=matcher).to_dict()
                except ReconstructionError as error:
                    rows.append(row | {"registered": 0, "error": str(error)})
                    continue
                truth_errors, model = summary["ground_truth"], summary["models"][0]
                rows.append(row | {
                    "registered": f"{model['registered_images']}/{summary['images']}",
                    "median_rotation_deg": _round(truth_errors["median_rotation_error_deg"]),
                    **{k: round(v, 1) for k, v in truth_errors.items() if k.startswith("auc@")},
                    "track_length": model["mean_track_length"],
                    "reprojection_px": model["mean_reprojection_error"],
                    "points": model["points"],
                    "seconds": {k: v for k, v in summary["seconds"].items() if v}})
    return rows
