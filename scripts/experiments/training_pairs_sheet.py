"""A picture sheet of training pairs: both views, co-visibility and plane ids, as a finetuning config draws them.

    python -m scripts.experiments.training_pairs_sheet --config cpu-small-occlusion -o docs/images/training_pairs.jpg

Each row is one pair drawn exactly as training draws it (same seeds, photometric changes on):
view 0, view 1, view 0's co-visible pixels (dark: seen only by view 0) and its plane ids
(grey: curved surfaces, which the homography loss leaves out). ``--scenes-only`` shows rendered
scene pairs only.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from pmatch_sfm.training.finetune import FinetuneConfig, SyntheticPairs
from pmatch_sfm.training.loop import load_stage_config


def tile(sample: dict, width: int) -> np.ndarray:
    """One row of the sheet: ``(h, 4 * width, 3)`` uint8 RGB."""
    def rgb(key: str) -> np.ndarray:
        return (sample[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    image0, image1 = rgb("image0"), rgb("image1")
    valid = sample["valid0"].numpy()
    covisible = (image0 * np.where(valid, 1.0, 0.25)[..., None]).astype(np.uint8)
    plane = sample["plane0"].numpy()
    palette = np.random.default_rng(0).integers(40, 255, (int(plane.max(initial=0)) + 2, 3)).astype(np.uint8)
    planes = np.where((plane >= 0)[..., None], palette[np.maximum(plane, 0)], np.uint8(128))
    planes[~valid] //= 3
    row = np.concatenate([image0, image1, covisible, planes], axis=1)
    return cv2.resize(row, (4 * width, round(row.shape[0] * 4 * width / row.shape[1])), interpolation=cv2.INTER_AREA)


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="cpu-small-occlusion", help="a finetuning preset or JSON file")
    parser.add_argument("-o", "--output", type=Path, required=True, help="the sheet, .jpg or .png")
    parser.add_argument("--rows", type=int, default=8)
    parser.add_argument("--first", type=int, default=0, help="index of the first pair")
    parser.add_argument("--scenes-only", action="store_true", help="rendered scene pairs only")
    parser.add_argument("--width", type=int, default=256, help="width of each picture in the sheet")
    args = parser.parse_args()
    config = load_stage_config(FinetuneConfig, "finetune", args.config)
    if args.scenes_only:
        config = replace(config, scene_fraction=1.0)
    pairs = SyntheticPairs.for_training(config)
    rows = [tile(pairs[args.first + index], args.width) for index in range(args.rows)]
    args.output.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.output), cv2.cvtColor(np.concatenate(rows), cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
