"""How the merging of dense matches into tracks affects SfM, with a ground-truth matcher.

A rendered scene (the example scene's recipe with other textures: scikit-image photos of the
benchmark split) is matched by an oracle that samples co-visible pixels with their true matches,
Gaussian noise on both sides and a share of random outliers, so that the only variable is the
merging. For each merging setting the whole pipeline runs (database, verification, incremental
mapping) and reports registered images, points, mean track length, mean reprojection error and
the pose errors against the true cameras.

Each cell size runs with and without the keypoint adjustment to the oracle's true local warps
(:mod:`pmatch_sfm.sfm.keypoint_adjustment`).

    python -m pipelines.benchmark_merging                  # cells 1, 2, 4, 8 px
    python -m pipelines.benchmark_merging --cells 2 4 --noise 0.5 --output merging.json
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import tempfile
from pathlib import Path

import numpy as np

from pmatch_sfm.matching.dense import pair_seed
from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.sfm.keypoint_adjustment import AdjustmentConfig
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct
from pmatch_sfm.sfm.tracks import MergeConfig
from pmatch_sfm.strict_json import write_json
from pmatch_sfm.synthetic.colmap_scenes import oracle_matches, orbit_cameras, render_views, write_scene
from pmatch_sfm.synthetic.rendering import sample_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0], help="cell sizes (px)")
    parser.add_argument("--views", type=int, default=10)
    parser.add_argument("--matches", type=int, default=2000, help="oracle matches per pair")
    parser.add_argument("--noise", type=float, default=0.3, help="oracle noise per side (px)")
    parser.add_argument("--outliers", type=float, default=0.1, help="share of random matches")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--output", type=Path, help="JSON file for the results")
    args = parser.parse_args()

    from skimage import data
    photos = [data.rocket(), data.chelsea(), data.coffee()]
    scene = sample_scene(photos, np.random.default_rng(args.seed), "boxes")
    views = render_views(scene, orbit_cameras(args.views, (480, 640), arc_deg=80, elevation_wobble_deg=8))
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        image_dir, truth = write_scene(views, Path(scratch) / "scene")
        by_name = dict(zip(sorted(p.name for p in image_dir.iterdir()), views, strict=True))

        def oracle(pairs):
            out = []
            for a, b in pairs:
                rng = np.random.default_rng([pair_seed(a, b), args.seed])
                out.append(PairMatches(a, b, *oracle_matches(by_name[a], by_name[b], args.matches, rng,
                                                             noise_px=args.noise, outlier_fraction=args.outliers)))
            return out
        matches = Path(scratch) / "matches"
        for cell, adjusted in itertools.product(args.cells, (False, True)):
            adjustment = AdjustmentConfig(max_shift=cell) if adjusted else None
            merge = MergeConfig(cell_size=cell, radius=cell, adjustment=adjustment)
            config = dataclasses.replace(ReconstructConfig(), merge=merge)
            summary = reconstruct(image_dir, matches, config, ground_truth=truth, matcher=oracle).to_dict()
            truth_errors, largest = summary["ground_truth"], summary["models"][0]
            rows.append({"cell_px": cell, "adjusted": adjusted,
                         "registered": f"{largest['registered_images']}/{summary['images']}",
                         "points": largest["points"], "track_length": largest["mean_track_length"],
                         "reprojection_px": largest["mean_reprojection_error"],
                         "median_rotation_deg": round(truth_errors["median_rotation_error_deg"], 4),
                         "median_relative_deg": round(truth_errors["median_relative_error_deg"], 4),
                         "auc@5": round(truth_errors["auc@5"], 2)})
    header = list(rows[0])
    print(f"{args.views} views, {args.matches} oracle matches per pair, noise {args.noise} px, "
          f"outliers {args.outliers:.0%}")
    print("| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(str(row[h]) for h in header) + " |")
    if args.output:
        write_json(args.output, {"args": vars(args) | {"output": str(args.output)}, "rows": rows})


if __name__ == "__main__":
    main()
