"""Copy a training run's best model into the package as shipped weights, with its curves.

Writes ``pmatch_sfm/weights/<file>`` (model and config only, no optimizer state), with metadata
on the run (steps, wall time from the log, hardware, data sources, validation) and
``pmatch_sfm/weights/<stem>_curves.png`` (needs matplotlib). The model card is written by hand
from these numbers. ``--output PATH`` writes a candidate elsewhere instead, with the same settings
and metadata, to benchmark it before it replaces anything in the package
(``pmatch-sfm benchmark --methods pmatch pmatch:PATH``).

The weights' default matching resolution (``working_size``, the long side) is the long side they
were trained at unless ``--working-size`` says otherwise. Which is best changes as training goes
on: early weights lost most of their accuracy above the training resolution, later ones gain from
a somewhat larger one (`benchmark_results/working_size_*`, summed up in the model card).
``--upsample-size`` makes ``match`` re-run the finest refiner at a larger long side by default.
Choose both with ``python -m pipelines.benchmark_working_size`` on the checkpoint before shipping.

A run started with ``train finetune --init`` from another run's checkpoint continues that run's
training: ``--parent RUN STEP`` (repeatable, oldest first) counts the parent's steps, time and
validation up to ``STEP`` in the metadata and draws them in the curves.

    python -m scripts.release.ship_weights runs/small_v1 --name small-v0.8 --working-size 384 --upsample-size 640
    python -m scripts.release.ship_weights runs/small_hr --parent runs/small_v1 12250 --name small-v0.10 \
        --upsample-size 768
    python -m scripts.release.ship_weights runs/small_photos --parent runs/small_v1 12250 --parent runs/small_hr 1700 \
        --name photos-candidate --upsample-size 768 --output candidate.pth
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
from collections.abc import Sequence
from pathlib import Path

import torch

from pipelines.plot_training import add_parent_argument, parent_argument, plot, read_lineage
from pmatch_sfm import PMatch
from pmatch_sfm import weights as shipped
from pmatch_sfm.strict_json import json_text


def ship(run_dir: Path, name: str, checkpoint: str = "best.pth", working_size: int | None = None,
         upsample_size: int | None = None, parents: Sequence[tuple[Path, int]] = (),
         output: Path | None = None) -> Path:
    """Write the shipped weights ``name`` from ``run_dir/checkpoint``; returns their path.

    ``working_size``: default long side of their matching resolution (default: the entry's in
    :data:`pmatch_sfm.weights.SHIPPED`, else the training one);
    ``upsample_size``: default long side of the stride-1 refinement pass after it (default: the
    entry's, else none);
    ``parents``: ``(run folder, step)`` of the checkpoints the run's lineage continues, oldest
    first (see :func:`pipelines.plot_training.read_lineage`);
    ``output``: write a candidate there (and its curves beside it) instead of into the package;
    ``name`` then only labels it.

    The photo lists come from the checkpoint, which records what its run trained on; they are
    ``None`` for checkpoints written before it did (the model card names them).
    """
    if output is None and name not in shipped.SHIPPED:
        raise KeyError(f"{name!r} is not in pmatch_sfm.weights.SHIPPED {sorted(shipped.SHIPPED)}")
    model = PMatch.from_checkpoint(run_dir / checkpoint)
    trained_size = model.metadata["train_config"]["homography"]["image_size"]
    entry = shipped.SHIPPED.get(name)
    model.config = dataclasses.replace(
        model.config, working_size=working_size or (entry.working_size if entry else max(trained_size)),
        upsample_size=upsample_size or (entry.upsample_size if entry else None))
    segments = read_lineage(run_dir / "log.jsonl", parents)
    step = model.metadata.get("step")
    metadata = {
        "name": name,
        "source": f"{run_dir.name}/{checkpoint}",
        "lineage": [{"run": s.run, "from_step": s.start, "to_step": s.end,
                     "image_size": list(s.image_size) if s.image_size else None} for s in segments],
        "step": None if step is None else segments[-1].start + step,
        "validation": model.metadata.get("validation"),
        "weights": model.metadata.get("weights", "trained"),  # or "average": the run's weight average
        "weight_average_decay": model.metadata.get("weight_average_decay"),
        "train_config": model.metadata.get("train_config"),
        "working_size": model.config.working_size,
        "upsample_size": model.config.upsample_size,
        "logged_steps": segments[-1].end,
        "train_wall_hours": sum(s.wall_hours for s in segments),
        "hardware": f"{platform.machine()} CPU, {torch.get_num_threads()} threads",
        "training_photos": model.metadata.get("training_photos"),
        "validation_photos": model.metadata.get("validation_photos"),
        "validation_history": [{"step": r["step"], "run": s.run, **r["validation"],
                                **({"average": r["validation_average"]} if "validation_average" in r else {})}
                               for s in segments for r in s.validation],
    }
    path = model.eval().save_checkpoint(output or shipped.WEIGHTS_DIR / shipped.SHIPPED[name].file, metadata=metadata)
    plot(segments, path.with_name(path.stem + "_curves.png"),
         title=f"pmatch {name}: " + " -> ".join(s.run for s in segments))
    print(json_text({k: v for k, v in metadata.items() if k not in ("train_config", "training_photos")}, indent=2))
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--name", required=True)
    parser.add_argument("--checkpoint", default="best.pth")
    parser.add_argument("--working-size", type=int, help="default matching long side (default: the training one)")
    parser.add_argument("--upsample-size", type=int, help="default long side of the refinement pass (default: none)")
    parser.add_argument("--output", type=Path, help="write a candidate to this file instead of into the package")
    add_parent_argument(parser)
    args = parser.parse_args(argv)
    print(ship(args.run_dir, args.name, args.checkpoint, args.working_size, args.upsample_size,
               parent_argument(parser, args), args.output))


if __name__ == "__main__":
    main()
