"""``pmatch-sfm train transfer``, ``widen`` and ``validate``: checkpoints in, checkpoints or scores out."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..model.config import PRESETS


def add_parsers(stages: argparse._SubParsersAction) -> None:
    """``train transfer``, ``train widen`` and ``train validate``."""
    t = stages.add_parser("transfer", help="initialise a matcher from a pMIM checkpoint",
                          description="Write a matcher checkpoint initialised from a pMIM best.pth/last.pth.")
    t.add_argument("pmim", type=Path, help="pMIM checkpoint")
    t.add_argument("-o", "--output", type=Path, required=True, help="matcher checkpoint to write")
    t.add_argument("--encoder-only", action="store_true", default=None,
                   help="transfer encoder and transformers only (not the stride-8/4 refiners)")
    t.set_defaults(run=run_transfer)
    w = stages.add_parser("widen", help="grow weights into a layout with more correlation windows",
                          description="Write a checkpoint of the refiner layout --preset (e.g. small-corr2) that "
                          "computes the same matches as WEIGHTS: the new channels start without effect and "
                          "train from there with `train finetune --init`.")
    w.add_argument("weights", help="shipped weights name or checkpoint (a trainer's last.pth: its trained weights)")
    w.add_argument("--preset", required=True, help=f"the layout to grow into ({', '.join(PRESETS)})")
    w.add_argument("-o", "--output", type=Path, required=True, help="checkpoint to write")
    w.set_defaults(run=run_widen)
    v = stages.add_parser("validate", help="dense PCK of weights on a finetuning config's validation pairs",
                          description="Dense PCK@1/3/5 px and end-point error of weights on the fixed "
                          "validation pairs that `train finetune` validates on, at the config's image size "
                          "(one JSON line per weights).")
    v.add_argument("weights", nargs="+",
                   help="shipped weights name or checkpoint (a trainer's last.pth: its trained weights)")
    v.add_argument("--config", help="finetuning preset, JSON or TOML file whose validation pairs to use (default: "
                                    "the config each checkpoint was trained with)")
    v.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), help="validate at this size instead")
    v.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    v.set_defaults(run=run_validate)


def run_transfer(args: argparse.Namespace) -> int:
    """Write the matcher initialised from a pMIM checkpoint."""
    from ..model.checkpoint import read_checkpoint
    from ..training.pmim import load_pmim, transfer_to_matcher

    include_refiners = not args.encoder_only
    state = read_checkpoint(args.pmim)
    matcher = transfer_to_matcher(load_pmim(state.get("model", state)), include_refiners=include_refiners)
    matcher.save_checkpoint(args.output, metadata={"transferred_from": str(args.pmim),
                                                   "include_refiners": include_refiners})
    print(f"matcher initialised from {args.pmim} -> {args.output}")
    return 0


def run_widen(args: argparse.Namespace) -> int:
    """Write the weights grown into the ``--preset`` layout."""
    from ..model.config import get_preset
    from ..model.widening import widen
    from ..training.finetune import load_matcher
    from ..weights import resolve_weights

    wide = widen(load_matcher(resolve_weights(args.weights)), get_preset(args.preset))
    wide.save_checkpoint(args.output, metadata={**wide.metadata, "widened_into": args.preset})
    print(f"{args.weights} grown into {args.preset} -> {args.output}")
    return 0


def run_validate(args: argparse.Namespace) -> int:
    """Print one JSON line of validation metrics per weights."""
    from ..training.finetune import validate_weights

    for line in validate_weights(args.weights, args.config, args.image_size and tuple(args.image_size), args.device):
        print(line)
    return 0
