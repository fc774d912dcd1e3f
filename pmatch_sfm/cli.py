"""The ``pmatch-sfm`` command line; each subcommand parses arguments and calls one function."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from . import __version__
from .model.checkpoint import CheckpointMismatchError


def _add_match(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("match", help="dense matching of one image pair, with pictures",
                              description="Match IMAGE0 with IMAGE1: writes matches.h5, "
                              "matches.png, certainty.png, warped.png and summary.json.")
    p.add_argument("image0", type=Path)
    p.add_argument("image1", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--weights", help="shipped weights name or checkpoint path (default: shipped default)")
    p.add_argument("--num", type=int, default=5000, help="number of sampled matches (default 5000)")
    p.add_argument("--threshold", type=float, default=0.05, help="minimum certainty (default 0.05)")
    p.add_argument("--working-size", type=int, help="long side of the working resolution (default: the model's)")
    p.add_argument("--upsample-size", type=int, help="long side of an extra stride-1 refinement pass")
    p.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--homography", type=Path,
                   help="ground-truth 3x3 homography (text) from IMAGE0 to IMAGE1 pixels, to report accuracy")
    p.set_defaults(run=_run_match)


def _run_match(args: argparse.Namespace) -> int:
    from .matching.pair import load_model, match_pair

    model = load_model(args.weights, args.device)
    summary = match_pair(args.image0, args.image1, args.output, model, num=args.num,
                         threshold=args.threshold, working_size=args.working_size,
                         upsample_size=args.upsample_size, seed=args.seed, homography=args.homography)
    print(f"{summary.num_matches} matches (mean certainty {summary.mean_certainty:.2f}) "
          f"in {summary.seconds:.2f} s -> {summary.matches}")
    if summary.homography_precision is not None:
        within = ", ".join(f"{v:.1f}% {k}" for k, v in summary.homography_precision.items())
        print(f"  against the ground-truth homography: median error "
              f"{summary.homography_median_error:.2f} px; {within}")
    for picture in summary.pictures:
        print(f"  picture: {picture}")
    return 0


def _add_schedule_arguments(p: argparse.ArgumentParser, stage: str) -> None:
    p.add_argument("--run-dir", type=Path, required=True, help="run folder (checkpoints and log.jsonl); resumed")
    p.add_argument("--config", help=f"shipped preset (cpu-small, gpu, paper: presets/{stage}-*.json) or a JSON "
                   "file; the options below override it")
    p.add_argument("--preset", help="architecture of a fresh model (small or official)")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), help="training resolution")
    p.add_argument("--scene-fraction", type=float, help="share of rendered 3-D scene pairs among synthetic ones")
    p.add_argument("--real-data",
                   help="real pairs to mix in: megadepth:ROOT:INFO[,INFO], scannet:ROOT:INDEX:INTRINSICS, "
                        "colmap:MODEL:IMAGES[:DEPTHS] or (pretrain) pairs:PAIRS_TXT:IMAGES")
    p.add_argument("--real-fraction", type=float, help="share of real pairs")
    p.add_argument("--validate-every", type=int)
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--workers", type=int, help="data-loading processes")
    p.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--max-minutes", type=float, help="checkpoint and stop after this many minutes")


def _stage_config(cls: type, stage: str, args: argparse.Namespace):
    """The preset or file config of ``--config`` with the explicitly given options applied."""
    import dataclasses

    from .training.loop import load_stage_config

    config = load_stage_config(cls, stage, args.config)
    changes = {name: getattr(args, name) for name in
               ("preset", "steps", "batch_size", "lr", "scene_fraction", "real_data", "real_fraction",
                "validate_every", "checkpoint_every", "workers") if getattr(args, name) is not None}
    if args.image_size:
        changes["homography"] = dataclasses.replace(config.homography, image_size=tuple(args.image_size))
    return dataclasses.replace(config, **changes)


def _add_train(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train PMatch: pMIM pretraining, transfer, finetuning")
    stages = p.add_subparsers(dest="stage", required=True)
    f = stages.add_parser("finetune", help="finetune with the paper's losses on synthetic pairs",
                          description="Finetune PMatch with the paper's losses on synthetic homography and "
                          "rendered-scene pairs. Re-running with the same folder resumes from its last.pth.")
    _add_schedule_arguments(f, "finetune")
    f.add_argument("--init", type=Path, help="pmatch-sfm checkpoint to start from (e.g. from `train transfer`)")
    f.set_defaults(run=_run_finetune)
    pre = stages.add_parser("pretrain", help="paired masked image modelling (pMIM)",
                            description="pMIM pretraining on synthetic pairs (their ground truth is unused). "
                            "Re-running with the same folder resumes.")
    _add_schedule_arguments(pre, "pretrain")
    pre.set_defaults(run=_run_pretrain)
    t = stages.add_parser("transfer", help="initialise a matcher from a pMIM checkpoint",
                          description="Write a matcher checkpoint initialised from a pMIM best.pth/last.pth.")
    t.add_argument("pmim", type=Path, help="pMIM checkpoint")
    t.add_argument("-o", "--output", type=Path, required=True, help="matcher checkpoint to write")
    t.add_argument("--encoder-only", action="store_true",
                   help="transfer encoder and transformers only (not the stride-8/4 refiners)")
    t.set_defaults(run=_run_transfer)


def _run_finetune(args: argparse.Namespace) -> int:
    from .training.finetune import FinetuneConfig, finetune

    config = _stage_config(FinetuneConfig, "finetune", args)
    best = finetune(args.run_dir, config, init=args.init, device=args.device, max_minutes=args.max_minutes)
    print(f"best checkpoint: {best}")
    return 0


def _run_pretrain(args: argparse.Namespace) -> int:
    from .training.pmim import PretrainConfig, pretrain

    config = _stage_config(PretrainConfig, "pretrain", args)
    best = pretrain(args.run_dir, config, device=args.device, max_minutes=args.max_minutes)
    print(f"best checkpoint: {best}")
    return 0


def _run_transfer(args: argparse.Namespace) -> int:
    from .model.checkpoint import read_checkpoint
    from .training.pmim import load_pmim, transfer_to_matcher

    state = read_checkpoint(args.pmim)
    matcher = transfer_to_matcher(load_pmim(state.get("model", state)), include_refiners=not args.encoder_only)
    matcher.save_checkpoint(args.output, metadata={"transferred_from": str(args.pmim),
                                                   "include_refiners": not args.encoder_only})
    print(f"matcher initialised from {args.pmim} -> {args.output}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pmatch-sfm", description="PMatch dense matching for COLMAP SfM")
    parser.add_argument("--version", action="version", version=f"pmatch-sfm {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_match(subparsers)
    _add_train(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.run(args)
    except (FileNotFoundError, ValueError, KeyError, CheckpointMismatchError) as error:
        print(f"pmatch-sfm {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
