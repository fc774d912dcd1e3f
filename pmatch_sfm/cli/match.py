"""``pmatch-sfm match``: dense matching of one image pair, with pictures."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from ..matching.dense import DenseMatchingConfig
from ..model.spec import ModelSpec
from .common import matching_options, model_options
from .options import ConfigOption, add_command_config


@dataclass(frozen=True)
class PairMatchConfig:
    """Everything ``match`` runs with.

    Attributes:
        matching: how the pair is matched (the images are used at their full size).
        model: the PMatch weights and device.
        seed: the sampling seed (the same seed gives the same matches).
    """

    matching: DenseMatchingConfig = field(default_factory=DenseMatchingConfig)
    model: ModelSpec = field(default_factory=ModelSpec)
    seed: int = 0


OPTIONS = (*matching_options(pair_sets=False), *model_options(), ConfigOption("seed"))
"""The config fields ``match`` takes as options."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``match`` subcommand."""
    p = subparsers.add_parser("match", help="dense matching of one image pair, with pictures",
                              description="Match IMAGE0 with IMAGE1: writes matches.h5, "
                              "matches.png, certainty.png, warped.png and summary.json.")
    p.add_argument("image0", type=Path)
    p.add_argument("image1", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--homography", type=Path,
                   help="ground-truth 3x3 homography (text) from IMAGE0 to IMAGE1 pixels, to report accuracy")
    add_command_config(p, PairMatchConfig, OPTIONS)
    p.set_defaults(run=run)


def run(args: argparse.Namespace, config: PairMatchConfig) -> int:
    """Match the pair and print what was written."""
    from ..matching.pair import check_pair_output, match_pair
    from ..storage import check_output_folder

    check_pair_output(args.output, args.image0, args.image1, args.homography)  # before the weights load
    check_output_folder(args.output)
    summary = match_pair(args.image0, args.image1, args.output, config.model.load(), config.matching,
                         seed=config.seed, homography=args.homography)
    print(f"{summary.num_matches} matches (mean certainty {summary.mean_certainty:.2f}) "
          f"in {summary.seconds:.2f} s -> {summary.matches}")
    if summary.homography_median_error is not None:
        within = ", ".join(f"{v:.1f}% {k}" for k, v in summary.homography_precision.items())
        print(f"  against the ground-truth homography: median error {summary.homography_median_error:.2f} px; "
              f"{within}")
    elif summary.homography_precision is not None:
        print("  against the ground-truth homography: no match to score")
    for picture in summary.pictures:
        print(f"  picture: {picture}")
    return 0
