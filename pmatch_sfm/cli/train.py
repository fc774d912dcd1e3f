"""``pmatch-sfm train finetune`` and ``train pretrain``: the training stages, resumable."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..model.config import PRESETS
from .options import ConfigOption, add_command_config

TRAIN_ONLY_HELP = ("train only these submodules (e.g. refiners, refiners.2); the rest keeps its weights and BatchNorm "
                   "statistics (default: the whole model)")
SCHEDULE_OPTIONS = (
    ConfigOption("preset", choices=tuple(PRESETS)), ConfigOption("steps"), ConfigOption("batch_size"),
    ConfigOption("lr"), ConfigOption("homography.image_size", flag="image-size", parse=int, nargs=2,
                                     metavar=("H", "W"), help="training resolution (H W) of every pair"),
    ConfigOption("scene_fraction"), ConfigOption("real_fraction"),
    ConfigOption("real_data", help="real pairs to mix in: megadepth:ROOT:INFO[,INFO], scannet:ROOT:INDEX:INTRINSICS, "
                 "colmap:MODEL:IMAGES[:DEPTHS] or (pretrain) pairs:PAIRS_TXT:IMAGES"),
    ConfigOption("validate_every"), ConfigOption("checkpoint_every"), ConfigOption("workers"),
    ConfigOption("weight_average_decay"))
"""The options of both stages' configs."""
FINETUNE_OPTIONS = (*SCHEDULE_OPTIONS, ConfigOption("trainable", flag="train-only", parse=str, nargs="+",
                                                    metavar="MODULE", help=TRAIN_ONLY_HELP),
                    ConfigOption("batchnorm_statistics", flag="keep-batchnorm-statistics", const=False, help="keep the "
                                 "running statistics of every BatchNorm layer, trained ones too (only weights learn)"))


def add_parsers(stages: argparse._SubParsersAction) -> None:
    """``train finetune`` and ``train pretrain``."""
    from ..training.finetune import FinetuneConfig
    from ..training.pmim import PretrainConfig

    f = stages.add_parser("finetune", help="finetune with the paper's losses on synthetic pairs",
                          description="Finetune PMatch with the paper's losses on synthetic homography and "
                          "rendered-scene pairs. Re-running with the same folder resumes from its last.pth.")
    f.add_argument("--init", type=Path, help="pmatch-sfm checkpoint to start from (e.g. from `train transfer`)")
    _add_run_arguments(f, "finetune", FinetuneConfig, FINETUNE_OPTIONS)
    p = stages.add_parser("pretrain", help="paired masked image modelling (pMIM)",
                          description="pMIM pretraining on synthetic pairs (their ground truth is unused). "
                          "Re-running with the same folder resumes.")
    _add_run_arguments(p, "pretrain", PretrainConfig, SCHEDULE_OPTIONS)


def _add_run_arguments(p: argparse.ArgumentParser, stage: str, config_type: type,
                       options: tuple[ConfigOption, ...]) -> None:
    from ..training.loop import load_stage_config

    p.add_argument("--run-dir", type=Path, required=True, help="run folder (checkpoints and log.jsonl); resumed")
    add_command_config(p, config_type, options, lambda cls, args: load_stage_config(cls, stage, args.config),
                       f"shipped preset (cpu-small, gpu, paper: presets/{stage}-*.json) or a JSON or TOML file; "
                       "the options below override it")
    p.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--max-minutes", type=float, help="checkpoint and stop after this many minutes")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, config: Any) -> int:
    """Train one stage into ``--run-dir`` (resuming it) and name its best checkpoint."""
    from ..storage import check_output_folder

    check_output_folder(args.run_dir, "--run-dir")  # before the training data is made
    if args.stage == "finetune":
        from ..training.finetune import finetune
        best = finetune(args.run_dir, config, init=args.init, device=args.device, max_minutes=args.max_minutes)
    else:
        from ..training.pmim import pretrain
        best = pretrain(args.run_dir, config, device=args.device, max_minutes=args.max_minutes)
    report_best(best)
    return 0


def report_best(best: Path) -> None:
    """Name a run's ``best.pth``, or say that none exists yet (stopped before its first validation)."""
    if best.is_file():
        print(f"best checkpoint: {best}")
    else:
        print(f"no best checkpoint yet: the run stopped before its first validation; "
              f"run the same command again to resume from {best.with_name('last.pth')}")
