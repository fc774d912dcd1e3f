"""Match precision on grey copies of the benchmark's pairs against their colour originals.

The shipped weights were trained on colour images; a user's photos may be grey (or nearly so).
Every method matches each pair of the real suite (motorcycle, graf) and of the rendered pose
suite twice: as it is, and with both images turned to grey (OpenCV's luminance, copied to three
channels, which is what :func:`pmatch_sfm.images.load_image` makes of a grey file). The rows are
those of the suites of :mod:`pmatch_sfm.benchmarks`, with a ``-grey`` method for the grey copies.

    python -m scripts.experiments.benchmark_grey --output benchmark_results/grey_2026-12-21
    python -m scripts.experiments.benchmark_grey --methods pmatch sift --pose-pairs 20
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from pmatch_sfm.benchmarks.methods import Method, build_methods
from pmatch_sfm.benchmarks.pose import suite_pose
from pmatch_sfm.benchmarks.real import suite_real
from pmatch_sfm.benchmarks.report import environment, markdown
from pmatch_sfm.model.result import MatchResult
from pmatch_sfm.strict_json import write_json


def grey(image: np.ndarray) -> np.ndarray:
    """An ``(H, W, 3)`` RGB uint8 image as its luminance on three equal channels."""
    return np.repeat(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)


class Greyscale:
    """A method that matches the grey copies of the images it is given."""

    def __init__(self, method: Method):
        self.method, self.name = method, f"{method.name}-grey"
        if hasattr(method, "dense"):
            self.dense = self._dense
        self.threshold = getattr(method, "threshold", 0.05)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The method's matches of the grey copies, in pixels of the (same-sized) images."""
        return self.method.match(grey(image0), grey(image1))

    def _dense(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        return self.method.dense(grey(image0), grey(image1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=["pmatch", "sift"])
    parser.add_argument("--pose-pairs", type=int, default=40, help="rendered pose pairs")
    parser.add_argument("--output", type=Path, help="folder for benchmark.json and benchmark.md")
    args = parser.parse_args(argv)
    methods: dict[str, Method] = {}
    for name, method in build_methods(args.methods).items():
        methods |= {name: method, f"{name}-grey": Greyscale(method)}
    results = {"real": suite_real(methods), "pose": suite_pose(methods, False, args.pose_pairs)}
    text = markdown(results)
    print(text)
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        write_json(args.output / "benchmark.json", {"environment": environment(), "results": results})
        (args.output / "benchmark.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
