"""What the triangulation pass does with an image whose pose is wrong: turn one camera of a run's model, complete again.

A ``reconstruct`` run folder's largest model has one image's pose turned by ``--degrees`` about
the camera's y axis and its observations removed (as if the mapper had registered it from a few
wrong matches); the triangulation pass (:func:`pmatch_sfm.sfm.mapping.complete_model`) then runs
on the run's verified matches at the default mapping settings, with the check of
``MappingConfig.min_triangulated_share`` on and off. Prints, for each, whether the image is
still registered and the pose errors against the ground truth (JSON lines).

    python -m pipelines.benchmark_scale -o OUT --views 40 --runs pmatch-screened
    python -m scripts.experiments.wrong_pose OUT/runs/pmatch-screened-40 \\
        OUT/scenes/views40/images OUT/scenes/views40/ground_truth --image view_28.jpg --degrees 73
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

from pmatch_sfm.sfm.evaluate import pose_errors
from pmatch_sfm.sfm.mapping import MappingConfig, complete_model
from pmatch_sfm.sfm.mapping_budget import copy_verified_matches
from pmatch_sfm.strict_json import json_text


def turned_model(model_dir: Path, name: str, degrees: float) -> pycolmap.Reconstruction:
    """The model with image ``name`` turned by ``degrees`` about its camera's y axis, without its observations."""
    model = pycolmap.Reconstruction(str(model_dir))
    image = next(model.image(i) for i in model.reg_image_ids() if model.image(i).name == name)
    for index, point in enumerate(image.points2D):
        if point.has_point3D():
            model.delete_observation(image.image_id, index)
    frame = model.frame(image.frame_id)
    half = np.radians(degrees) / 2
    turn = pycolmap.Rotation3d(np.array([0.0, np.sin(half), 0.0, np.cos(half)]))
    frame.rig_from_world = pycolmap.Rigid3d(turn * frame.rig_from_world.rotation, frame.rig_from_world.translation)
    return model


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a reconstruct run folder (its sparse/0 and database.db)")
    parser.add_argument("images", type=Path, help="its image folder")
    parser.add_argument("ground_truth", type=Path, help="COLMAP model of the true cameras")
    parser.add_argument("--image", required=True, help="the image whose pose is turned")
    parser.add_argument("--degrees", type=float, default=73.0)
    args = parser.parse_args(argv)
    truth = pycolmap.Reconstruction(str(args.ground_truth))
    with tempfile.TemporaryDirectory() as scratch:
        verified = Path(scratch) / "verified.db"
        copy_verified_matches(args.run / "database.db", verified)
        for check in (MappingConfig().min_triangulated_share, None):
            config = dataclasses.replace(MappingConfig(), min_triangulated_share=check)
            folder = Path(tempfile.mkdtemp(dir=scratch))
            model = complete_model(turned_model(args.run / "sparse" / "0", args.image, args.degrees), verified,
                                   args.images, folder, config)
            registered = {model.image(i).name for i in model.reg_image_ids()}
            errors = {k: round(v, 4) for k, v in pose_errors(model, truth).summary().items()}
            print(json_text({"min_triangulated_share": check, "image_registered": args.image in registered,
                             **errors}))


if __name__ == "__main__":
    main()
