"""Learning curves of a training run: validation metrics and training losses versus step (PNG).

Validation of the run's weight average (if it keeps one) is drawn dashed next to the trained weights'.
A run started with ``train finetune --init`` from another run's checkpoint can be drawn after the
part of that parent run it continues (``--parent LOG STEP``); a vertical line marks where it starts.

    python -m pipelines.plot_training runs/small_v1/log.jsonl -o curves.png
    python -m pipelines.plot_training runs/small_hr/log.jsonl --parent runs/small_v1/log.jsonl 12250 -o curves.png

Needs matplotlib (``pip install -e ".[train]"``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path


def read_log(path: Path) -> tuple[list[dict], list[dict]]:
    """Training records and validation records of a ``log.jsonl``."""
    train, validation = [], []
    for line in path.read_text().splitlines():
        record = json.loads(line)
        (validation if "validation" in record else train).append(record)
    return train, validation


@dataclass(frozen=True)
class Segment:
    """The log records of one run of a lineage; their ``step`` counts from the lineage's start.

    Attributes:
        run: the run's folder name.
        start: lineage step at which the run began (0 for the first run).
        train, validation: its records, at most up to the step a later run continued from.
    """

    run: str
    start: int
    train: list[dict]
    validation: list[dict]

    @property
    def wall_hours(self) -> float:
        """Training time of the segment from its records' seconds per step."""
        before = [self.start] + [r["step"] for r in self.train[:-1]]
        return sum(r["seconds_per_step"] * (r["step"] - b) for b, r in zip(before, self.train, strict=True)) / 3600


def read_lineage(log: Path, parent: tuple[Path, int] | None = None) -> list[Segment]:
    """The segments of a run's lineage: ``parent = (parent log, step)`` names the log of the run
    whose checkpoint at ``step`` the run was initialised from (``train finetune --init``)."""
    if parent is None:
        return [Segment(log.parent.name, 0, *read_log(log))]
    parent_log, step = parent
    train, validation = read_log(parent_log)
    if not any(r["step"] == step for r in validation):
        raise ValueError(f"{parent_log} has no validation at step {step}: give the step of the checkpoint "
                         "the run was initialised from (best.pth records it as 'step')")
    own_train, own_validation = read_log(log)

    def shifted(records: list[dict]) -> list[dict]:
        return [{**r, "step": r["step"] + step} for r in records]
    return [Segment(parent_log.parent.name, 0, [r for r in train if r["step"] <= step],
                    [r for r in validation if r["step"] <= step]),
            Segment(log.parent.name, step, shifted(own_train), shifted(own_validation))]


PLOTTED_LOSSES = ("total", "global", "refinement_8", "refinement_1", "certainty_1")


def plot(segments: list[Segment], output: Path, title: str | None = None) -> Path:
    """Validation PCK (left) and training losses (right) of a lineage, one line per metric and run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, segment in enumerate(segments):
        def label(text: str, first: bool = index == 0) -> str | None:  # one legend entry per line style
            return text if first else None
        validation, train = segment.validation, segment.train
        if validation:
            steps = [r["step"] for r in validation]
            averaged = [r for r in validation if "validation_average" in r]
            keys = [key for key in sorted(validation[0]["validation"]) if key.startswith("pck@")]
            for key, colour in zip(keys, colours, strict=False):
                left.plot(steps, [r["validation"][key] for r in validation], marker="o", color=colour,
                          label=label(f"{key.upper()} px"))
                if averaged:
                    left.plot([r["step"] for r in averaged], [r["validation_average"][key] for r in averaged],
                              marker="x", linestyle="--", color=colour,
                              label=label(f"{key.upper()} px, weight average"))
        for key, colour in zip(PLOTTED_LOSSES, colours, strict=False):
            if train and key in train[0]:
                right.plot([r["step"] for r in train], [r[key] for r in train], color=colour, label=label(key))
        if segment.start:
            for axis in (left, right):
                axis.axvline(segment.start, color="grey", linestyle=":")
            left.annotate(f"{segment.run} from here", (segment.start, 2), rotation=90, fontsize=8,
                          color="grey", ha="right")
    left.set(xlabel="step", ylabel="% of co-visible pixels", title="validation dense PCK", ylim=(0, 100))
    left.legend(fontsize=8)
    left.grid(alpha=0.3)
    right.set(xlabel="step", ylabel="loss", yscale="log", title="training losses (0->1 direction)")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    fig.suptitle(title or " -> ".join(segment.run for segment in segments))
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--parent", nargs=2, metavar=("LOG", "STEP"),
                        help="log of the run this one was initialised from, and the step of that checkpoint")
    parser.add_argument("--title")
    args = parser.parse_args(argv)
    parent = (Path(args.parent[0]), int(args.parent[1])) if args.parent else None
    print(plot(read_lineage(args.log, parent), args.output, args.title))


if __name__ == "__main__":
    main()
