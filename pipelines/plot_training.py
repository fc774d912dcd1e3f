"""Learning curves of a training run: validation metrics and training losses versus step (PNG).

Validation of the run's weight average (if it keeps one) is drawn dashed next to the trained weights'.
A run started with ``train finetune --init`` from another run's checkpoint can be drawn after the
part of that parent run it continues (``--parent RUN STEP``, repeated for a longer lineage, oldest
first); a vertical line marks where each run starts.

    python -m pipelines.plot_training runs/small_v1/log.jsonl -o curves.png
    python -m pipelines.plot_training runs/small_hr/log.jsonl --parent runs/small_v1 12250 -o curves.png
    python -m pipelines.plot_training runs/small_3d/log.jsonl --parent runs/small_v1 12250 \
        --parent runs/small_hr 2600 -o curves.png

Needs matplotlib (``pip install -e ".[train]"``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from pipelines.figures import offscreen_pyplot, save_figure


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
        start, end: lineage steps at which the run began (0 for the first run) and where the
            lineage leaves it (the step a later run continued from, or its last logged step).
        train, validation: its records up to ``end``.
        image_size: its training (and validation) resolution ``(H, W)``, if its ``last.pth`` says.
    """

    run: str
    start: int
    end: int
    train: list[dict]
    validation: list[dict]
    image_size: tuple[int, int] | None = None

    @property
    def wall_hours(self) -> float:
        """Training time from ``start`` to ``end`` by the logged seconds per step (each record
        covers the steps since the previous one; the last rate covers the steps after it)."""
        if not self.train:
            return 0.0
        before = [self.start] + [r["step"] for r in self.train[:-1]]
        seconds = sum(r["seconds_per_step"] * (r["step"] - b) for b, r in zip(before, self.train, strict=True))
        return (seconds + self.train[-1]["seconds_per_step"] * (self.end - self.train[-1]["step"])) / 3600


def _trained_image_size(run_dir: Path) -> tuple[int, int] | None:
    """Training resolution stored in a run folder's ``last.pth`` (``None`` without one)."""
    last = run_dir / "last.pth"
    if not last.is_file():
        return None
    import torch

    size = torch.load(last, map_location="cpu", weights_only=True)["train_config"]["homography"]["image_size"]
    return tuple(size)


def read_lineage(log: Path, parents: Sequence[tuple[Path, int]] = ()) -> list[Segment]:
    """The segments of the lineage of the run that wrote ``log``.

    ``parents``: ``(run folder, step)`` pairs, oldest first. The first run is that folder's run up
    to ``step`` of its own log; each next run (the next parent, finally the run of ``log``) was
    initialised (``train finetune --init``) from the previous one's weights at that step.
    """
    def segment(log: Path, start: int) -> Segment:
        train, validation = read_log(log)
        train = [{**r, "step": r["step"] + start} for r in train]
        validation = [{**r, "step": r["step"] + start} for r in validation]
        end = max((r["step"] for r in train + validation), default=start)
        return Segment(log.parent.name, start, end, train, validation, _trained_image_size(log.parent))

    segments: list[Segment] = []
    start = 0
    for parent_dir, step in parents:
        whole = segment(parent_dir / "log.jsonl", start)
        logged = whole.end - start
        if not 0 < step <= logged:
            raise ValueError(f"{parent_dir} logged steps up to {logged}; the step of the checkpoint the next run "
                             f"started from must be in 1..{logged}, got {step}")
        end = start + step
        segments.append(replace(whole, end=end, train=[r for r in whole.train if r["step"] <= end],
                                validation=[r for r in whole.validation if r["step"] <= end]))
        start = end
    return segments + [segment(log, start)]


PLOTTED_LOSSES = ("total", "global", "refinement_8", "refinement_1", "certainty_1")


def plot(segments: list[Segment], output: Path, title: str | None = None) -> Path:
    """Validation PCK (left) and training losses (right) of a lineage, one line per metric and run."""
    plt = offscreen_pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labelled: set[str] = set()

    def label(text: str) -> str | None:
        """``text`` the first time, so that each line style has one legend entry."""
        if text in labelled:
            return None
        labelled.add(text)
        return text

    for segment in segments:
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
            size = f" at {'x'.join(map(str, segment.image_size))}" if segment.image_size else ""
            left.annotate(f"{segment.run}{size}", (segment.start, 2), rotation=90, fontsize=8, color="grey",
                          ha="right")
    left.set(xlabel="step", ylabel="% of co-visible pixels", title="validation dense PCK", ylim=(0, 100))
    left.legend(fontsize=8)
    left.grid(alpha=0.3)
    right.set(xlabel="step", ylabel="loss", yscale="log", title="training losses (0->1 direction)")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    fig.suptitle(title or " -> ".join(segment.run for segment in segments))
    return save_figure(fig, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    add_parent_argument(parser)
    parser.add_argument("--title")
    args = parser.parse_args(argv)
    print(plot(read_lineage(args.log, parent_argument(parser, args)), args.output, args.title))


def add_parent_argument(parser: argparse.ArgumentParser) -> None:
    """``--parent RUN STEP``, repeatable, oldest first: the runs and steps a run's lineage continues."""
    parser.add_argument("--parent", nargs=2, action="append", default=[], metavar=("RUN", "STEP"),
                        help="run folder and step of the checkpoint the next run was initialised from (--init); "
                             "repeat it for a longer lineage, oldest run first")


def parent_argument(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[tuple[Path, int]]:
    """The parsed ``--parent`` pairs, oldest first; a step that is not an integer is a usage error."""
    parents = []
    for run, step in args.parent:
        if not step.isdigit():
            parser.error(f"--parent RUN STEP: STEP must be a step number, got {step!r}")
        parents.append((Path(run), int(step)))
    return parents


if __name__ == "__main__":
    main()
