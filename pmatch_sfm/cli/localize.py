"""``pmatch-sfm localize``: camera poses of new photos against a COLMAP model."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..sfm.cameras import parse_camera
from ..sfm.localize import LocalizeConfig, QueryResult
from ..sfm.poses import parse_recall_thresholds, recall_thresholds_spelling
from .common import matching_options, model_options
from .options import ConfigOption, add_command_config, argument_type
from .summaries import localization_line

OPTIONS = (ConfigOption("top_k"), ConfigOption("match_radius", metavar="PX"),
           ConfigOption("ransac_max_error", metavar="PX"), ConfigOption("min_inliers"),
           ConfigOption("min_inlier_ratio"), ConfigOption("min_coverage"),
           ConfigOption("max_reprojection_error", metavar="PX"), ConfigOption("covisibility_clustering"),
           *matching_options(), *model_options())
"""The config fields ``localize`` takes as options."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``localize`` subcommand."""
    p = subparsers.add_parser("localize", help="camera poses of new photos against a COLMAP model",
                              description="Retrieve model images per query, match densely, tie the matches to "
                              "the model's 3-D points and estimate each query's pose (LO-RANSAC + refinement).")
    p.add_argument("--model", type=Path, required=True, help="COLMAP model folder (e.g. out/sparse/0)")
    p.add_argument("--images", type=Path, required=True, help="folder of the model's images")
    p.add_argument("--queries", type=Path, required=True, help="folder of query images (searched recursively)")
    p.add_argument("-o", "--output", type=Path, required=True, help="poses file (name qw qx qy qz tx ty tz)")
    p.add_argument("--intrinsics", type=Path, help="query cameras: lines 'name MODEL W H params...' (hloc format)")
    p.add_argument("--camera", type=argument_type(lambda text: parse_camera(text, "--camera"), "camera"),
                   metavar="'MODEL W H params...'",
                   help="one camera for every query (default: from EXIF; without an EXIF focal length, the focal "
                   "length and distortion are estimated with the pose)")
    p.add_argument("--register", type=Path, help="write a copy of the model with the localized queries added")
    p.add_argument("--ground-truth", type=Path, help="true query poses (same format) to print recall and errors")
    p.add_argument("--thresholds", type=argument_type(parse_recall_thresholds, "thresholds"),
                   metavar="'METRES,DEGREES ...'",
                   help=f"recall thresholds (default '{recall_thresholds_spelling()}')")
    add_command_config(p, LocalizeConfig, OPTIONS)
    p.set_defaults(run=run)


def run(args: argparse.Namespace, config: LocalizeConfig) -> int:
    """Run ``localize``; exit code 1 when no query was localized."""
    from ..sfm.localize import localize_queries

    def report(results: list[QueryResult]) -> None:
        print(localization_line(results, args.output))
    thresholds = {} if args.thresholds is None else {"thresholds": args.thresholds}
    done = localize_queries(args.model, args.images, args.queries, args.output, config, intrinsics=args.intrinsics,
                            camera=args.camera, register=args.register, ground_truth=args.ground_truth,
                            on_localized=report, **thresholds)
    if done.registered:
        print(f"  model with the queries: {done.registered}")
    if done.metrics is not None:
        print("  " + ", ".join(f"{k} {v:.3g}" for k, v in done.metrics.items()))
    return 0 if done.localized else 1
