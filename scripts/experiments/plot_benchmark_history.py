"""Where training stalls on a benchmark: one metric of saved benchmark runs versus training step (PNG).

Each ``--point STEP BENCHMARK_JSON METHOD LABEL`` is one set of weights: the lineage step it was
trained to (the model card's validation tables give them), the ``benchmark.json`` that
``pmatch-sfm benchmark`` wrote for it, and the method name it ran under there (``pmatch``
for the weights shipped at the time, ``pmatch:candidate.pth`` for a candidate). Drawn for the
Middlebury motorcycle: the share of sampled matches within 1 and 3 px, the dense PCK@3 of the
warp, and where the run recorded them, the 3 px share near and away from depth edges; dotted
lines are the accuracy targets of the shipped weights (model card), and COLMAP SIFT's shares
where a benchmark ran it too.

    python -m scripts.experiments.plot_benchmark_history -o stall.png \\
        --point 12750 OLDER_RUN/benchmark.json pmatch small-v0.9 \\
        --point 13950 benchmark_results/v0.10_2026-12-15/benchmark.json pmatch small-v0.10

Needs matplotlib (``pip install -e ".[train]"``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from pipelines.figures import offscreen_pyplot, save_figure

PAIR = "motorcycle"
TARGETS = {"@3px": 90.0, "@1px": 60.0}  # the accuracy targets, % of the sampled matches
SERIES = {  # benchmark.json key -> legend text
    "@1px": "sampled matches within 1 px",
    "@3px": "sampled matches within 3 px",
    "dense_pck3px": "dense warp PCK@3",
    "@3px_near_edges": "within 3 px, near depth edges",
    "@3px_off_edges": "within 3 px, away from depth edges",
}


@dataclass(frozen=True)
class Point:
    """The motorcycle results of one set of weights at one lineage step.

    Attributes:
        step: lineage step the weights were trained to.
        label: their name in the plot.
        values: ``SERIES`` keys the benchmark recorded -> percent.
        sift: the same keys for COLMAP SIFT in that benchmark run (empty if it did not run).
    """

    step: int
    label: str
    values: dict[str, float]
    sift: dict[str, float]


def read_point(step: int, benchmark_json: Path, method: str, label: str) -> Point:
    """The motorcycle row of ``method`` in a ``benchmark.json`` (and SIFT's, if it ran).

    Raises ``ValueError`` naming the methods present when ``method`` has no motorcycle row.
    """
    rows = [row for row in json.loads(benchmark_json.read_text())["results"].get("real", [])
            if row["pair"] == PAIR]
    by_method = {row["method"]: {key: row[key] for key in SERIES if key in row} for row in rows}
    if method not in by_method:
        raise ValueError(f"{benchmark_json} has no {PAIR} result for {method!r}; it has {sorted(by_method)}")
    return Point(step, label, by_method[method], by_method.get("sift", {}))


def plot(points: list[Point], output: Path, title: str | None = None) -> Path:
    """The ``SERIES`` of ``points`` (in step order) against step, with targets and SIFT's shares."""
    plt = offscreen_pyplot()
    points = sorted(points, key=lambda p: p.step)
    fig, axis = plt.subplots(figsize=(11, 4.8))
    colours = dict(zip(SERIES, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for key, text in SERIES.items():
        drawn = [p for p in points if key in p.values]
        if drawn:
            axis.plot([p.step for p in drawn], [p.values[key] for p in drawn], marker="o", color=colours[key],
                      label=text, linestyle="-" if key in TARGETS else "--")
    for key, target in TARGETS.items():
        axis.axhline(target, color=colours[key], linestyle=":", linewidth=1)
        axis.annotate(f"target {target:.0f}%", (points[-1].step, target + 0.8), fontsize=8, color=colours[key],
                      ha="right")
    sift = next((p.sift for p in reversed(points) if p.sift), {})
    for key in TARGETS:
        if key in sift:
            axis.plot([points[-1].step], [sift[key]], marker="*", markersize=11, color=colours[key], linestyle="",
                      label=f"COLMAP SIFT {SERIES[key].replace('sampled matches ', '')}")
    for p in points:
        axis.annotate(p.label, (p.step, 2), rotation=90, fontsize=7, color="grey", ha="center")
    axis.set(xlabel="training step of the lineage", ylabel="%", ylim=(0, 100),
             title=title or f"{PAIR}: benchmark precision versus training")
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    axis.grid(alpha=0.3)
    return save_figure(fig, output)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--point", nargs=4, action="append", required=True,
                        metavar=("STEP", "BENCHMARK_JSON", "METHOD", "LABEL"),
                        help="one set of weights; repeat for each")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--title")
    args = parser.parse_args(argv)
    points = []
    for step, path, method, label in args.point:
        if not step.isdigit():
            parser.error(f"--point: STEP must be a step number, got {step!r}")
        try:
            points.append(read_point(int(step), Path(path), method, label))
        except (OSError, ValueError, KeyError) as error:
            parser.error(f"--point {path}: {error}")
    print(plot(points, args.output, args.title))


if __name__ == "__main__":
    main()
