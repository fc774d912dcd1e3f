"""Learning curves of a training run: validation metrics and training losses versus step (PNG).

Validation of the run's weight average (if it keeps one) is drawn dashed next to the trained weights'.

    python -m pipelines.plot_training runs/small_v1/log.jsonl -o curves.png

Needs matplotlib (``pip install -e ".[train]"``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def read_log(path: Path) -> tuple[list[dict], list[dict]]:
    """Training records and validation records of a ``log.jsonl``."""
    train, validation = [], []
    for line in path.read_text().splitlines():
        record = json.loads(line)
        (validation if "validation" in record else train).append(record)
    return train, validation


def plot(log: Path, output: Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train, validation = read_log(log)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    if validation:
        steps = [r["step"] for r in validation]
        averaged = [r for r in validation if "validation_average" in r]
        for key in sorted(validation[0]["validation"]):
            if key.startswith("pck@"):
                line, = left.plot(steps, [r["validation"][key] for r in validation], marker="o",
                                  label=key.upper() + " px")
                if averaged:
                    left.plot([r["step"] for r in averaged], [r["validation_average"][key] for r in averaged],
                              marker="x", linestyle="--", color=line.get_color(),
                              label=key.upper() + " px, weight average")
    left.set(xlabel="step", ylabel="% of co-visible pixels", title="validation dense PCK", ylim=(0, 100))
    left.legend()
    left.grid(alpha=0.3)
    steps = [r["step"] for r in train]
    for key in ("total", "global", "refinement_8", "refinement_1", "certainty_1"):
        if train and key in train[0]:
            right.plot(steps, [r[key] for r in train], label=key)
    right.set(xlabel="step", ylabel="loss", yscale="log", title="training losses (0->1 direction)")
    right.legend()
    right.grid(alpha=0.3)
    fig.suptitle(title or str(log))
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--title")
    args = parser.parse_args(argv)
    print(plot(args.log, args.output, args.title))


if __name__ == "__main__":
    main()
