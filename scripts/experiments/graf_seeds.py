"""How much graf1 -> graf3's corner error moves with the sampling seed alone.

The real suite's graf number (:func:`pmatch_sfm.benchmarks.real.suite_real`) is the corner error
of one OpenCV RANSAC homography fitted to PMatch's matches at the default settings. Here the same
pair is matched with ``--seeds`` sampling seeds (0, 1, ...), everything else fixed, and each
seed's corner error and precision within 1 / 3 px are printed (JSON lines), then the median,
mean and largest corner error.

    python -m scripts.experiments.graf_seeds --seeds 12
"""

from __future__ import annotations

import argparse
import statistics

import torch

from pmatch_sfm.benchmarks.data import graf_pair
from pmatch_sfm.benchmarks.methods import PMatchMethod
from pmatch_sfm.metrics import corner_error, estimate_homography, homography_errors, precision_at
from pmatch_sfm.strict_json import json_text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=12, help="sampling seeds 0 .. N-1")
    parser.add_argument("--weights", help="shipped name or checkpoint (default: the default weights)")
    args = parser.parse_args(argv)
    image0, image1, homography = graf_pair()
    errors = []
    for seed in range(args.seeds):
        method = PMatchMethod(args.weights, seed=seed)
        torch.manual_seed(0)  # as the benchmarks run each method
        keypoints0, keypoints1, _ = method.match(image0, image1)
        errors.append(corner_error(homography, estimate_homography(keypoints0, keypoints1), image0.shape[:2]))
        precision = precision_at(homography_errors(homography, keypoints0, keypoints1))
        print(json_text({"seed": seed, "corner_error_px": round(errors[-1], 3),
                         **{k: round(v, 2) for k, v in precision.items()}}))
    print(json_text({"median_corner_error_px": round(statistics.median(errors), 3),
                     "mean_corner_error_px": round(statistics.mean(errors), 3),
                     "max_corner_error_px": round(max(errors), 3), "seeds": args.seeds}))


if __name__ == "__main__":
    main()
