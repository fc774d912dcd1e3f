"""``pmatch-sfm export-mvs``: an undistorted dense workspace, dense correspondences and a PLY."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..sfm.export import ExportConfig
from .common import model_options
from .options import ConfigOption, add_command_config

OPTIONS = (ConfigOption("pairs_per_image"), *model_options())
"""The config fields ``export-mvs`` takes as options."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``export-mvs`` subcommand."""
    p = subparsers.add_parser("export-mvs", help="undistorted dense workspace, dense correspondences and a PLY",
                              description="Write an undistorted COLMAP workspace (for patch-match stereo or "
                              "OpenMVS), a coloured PLY of the sparse points, and PMatch's dense "
                              "correspondences for each image's best partners.")
    p.add_argument("source", type=Path, metavar="RUN",
                   help="a reconstruct run folder (its sparse/0 is used) or a COLMAP model folder")
    p.add_argument("-o", "--output", type=Path, required=True, help="workspace folder")
    p.add_argument("--images", type=Path, help="the model's images (default: the run's images from summary.json)")
    add_command_config(p, ExportConfig, OPTIONS)
    p.set_defaults(run=run)


def run(args: argparse.Namespace, config: ExportConfig) -> int:
    """Run ``export-mvs`` and say what it wrote."""
    from ..sfm.export import export_workspace

    summary = export_workspace(args.source, args.output, args.images, config)
    print(f"workspace for {summary['images']} images -> {args.output} (PLY: {summary['ply']})")
    if "dense_pairs" in summary:
        print(f"  dense correspondences of {summary['dense_pairs']} pairs: {summary['dense_correspondences']}")
    return 0
