"""``pmatch-sfm reconstruct``: a COLMAP sparse model of a folder of photos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..sfm.image_set import CAMERA_MODES
from ..sfm.mapping import MAPPERS, MappingConfig, parse_intrinsics_groups
from ..sfm.reconstruct import MATCHERS, PAIRING_METHODS, PairingConfig, ReconstructConfig
from .common import matching_options, model_options
from .options import ConfigOption, add_command_config
from .summaries import reconstruction_lines


def pairs_choice(text: str) -> dict[str, str | None]:
    """``--pairs``: a pairing method, or else the path of a pairs file."""
    return {"method": text, "pairs_file": None} if text in PAIRING_METHODS else {"pairs_file": text}


BUDGET_HELP = ("keypoints per image, the strongest and well spread, whose matches the mapper registers the images "
               "with; every other match is triangulated afterwards with the poses fixed; off: the mapper sees every "
               f"match (default: {MappingConfig().budget.spelling()})")
OPTIONS = (
    ConfigOption("matcher", choices=MATCHERS), *model_options(), ConfigOption("max_image_pixels", metavar="PIXELS|off"),
    ConfigOption("pairing", flag="pairs", parse=pairs_choice, metavar="METHOD|FILE",
                 help=f"{', '.join(PAIRING_METHODS)} (auto: exhaustive up to a limit, else retrieval), or a pairs "
                 "file (one 'name0 name1' per line; tab-separated where a name has spaces) "
                 f"(default: {PairingConfig.method})"),
    ConfigOption("pairing.window"), ConfigOption("pairing.loop_closure"), ConfigOption("pairing.top_k"),
    ConfigOption("pairing.screening", flag="screen-pairs", switch=True),
    *(ConfigOption(f"pairing.screening.{name}", flag=f"screen-{name.replace('_', '-')}")
      for name in ("working_size", "num_matches", "min_inliers")),
    *matching_options(),
    ConfigOption("merge.cell_size"), ConfigOption("merge.radius"), ConfigOption("merge.max_keypoints"),
    ConfigOption("merge.adjustment", flag="adjust-keypoints", switch=True),
    ConfigOption("camera.mode", flag="camera-mode", choices=CAMERA_MODES),
    ConfigOption("camera.model", flag="camera-model"), ConfigOption("camera.params", flag="camera-params"),
    ConfigOption("ransac_max_error", metavar="PX"), ConfigOption("min_inliers"), ConfigOption("min_inlier_share"),
    ConfigOption("mapping.mapper", choices=MAPPERS),
    ConfigOption("mapping.budget", flag="mapping-budget", metavar="PER_IMAGE|off", help=BUDGET_HELP),
    ConfigOption("mapping.max_reprojection_error", metavar="PX"), ConfigOption("mapping.final_adjustment"),
    ConfigOption("mapping.refine_intrinsics", parse=parse_intrinsics_groups, metavar="GROUPS|all|none"),
    ConfigOption("mapping.min_triangulated_share", metavar="SHARE|off"))
"""The config fields ``reconstruct`` takes as options."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``reconstruct`` subcommand."""
    p = subparsers.add_parser("reconstruct", help="COLMAP sparse model of a folder of photos",
                              description="Images -> pairs -> PMatch matches -> merged tracks -> COLMAP database "
                              "-> mapping. Rerunning with the same output folder resumes.")
    p.add_argument("images", type=Path, help="folder of images (searched recursively)")
    p.add_argument("-o", "--output", type=Path, required=True, help="run folder")
    add_command_config(p, ReconstructConfig, OPTIONS)
    p.add_argument("--ground-truth", type=Path, help="COLMAP model of the true cameras, to report pose errors")
    p.add_argument("--overwrite", action="store_true", default=None, help="recompute every stage, matches included")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, config: ReconstructConfig) -> int:
    """Run ``reconstruct`` and print its summary lines."""
    from ..sfm.reconstruct import MatchedShard, ReconstructionError, reconstruct

    try:
        result = reconstruct(args.images, args.output, config, ground_truth=args.ground_truth,
                             overwrite=bool(args.overwrite))
    except ReconstructionError as error:
        print(f"pmatch-sfm reconstruct: {error}", file=sys.stderr)
        return 1
    if isinstance(result, MatchedShard):
        return 0
    print("\n".join(reconstruction_lines(result, args.output)))
    return 0
