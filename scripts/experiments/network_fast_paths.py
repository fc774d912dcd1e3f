"""What the network's exact fast paths save: paired timings of ``PMatch.match`` with and without them.

Three rewrites compute the same function as the plain network:

* ``fold``: in eval mode a refiner's last 1x1 conv and its output conv run as one map
  (:func:`pmatch_sfm.model.refiner.run_blocks`);
* ``channels_last``: a refiner's input is concatenated in the layout its convolutions read
  (:func:`pmatch_sfm.model.refiner.concatenate_channels_last`);
* ``slices``: the coarse softmaxes run on cache-sized slices of the logits
  (:data:`pmatch_sfm.model.global_matcher.SOFTMAX_SLICE_ELEMENTS`).

One 480x640 pair of the bundled scene is matched as ``reconstruct`` does (both directions, the
upsample pass), with all of them and with none, alternately, ``--repeats`` times in one process:
each pair of runs is a few seconds apart, so a host whose speed drifts over minutes (a shared
CPU) still gives a fair ratio. Prints the median seconds of each and the median of the paired
ratios, with the largest difference between the two results' warps.

    python -m scripts.experiments.network_fast_paths --repeats 10
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import torch

from pipelines.profile_pair import EXAMPLE_PAIR as SCENE
from pmatch_sfm.images import load_image
from pmatch_sfm.model import global_matcher, refiner
from pmatch_sfm.model.pmatch import PMatch, load_model
from pmatch_sfm.model.result import MatchResult
from pmatch_sfm.strict_json import json_text


def plain_blocks(blocks: list[refiner.DepthwiseBlock], head: torch.nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """The refiner's blocks one after the other, then its output conv (nothing folded into it)."""
    for block in blocks:
        x = block(x)
    return head(x)


@contextmanager
def plain_network() -> Iterator[None]:
    """The network without the three fast paths, restored on exit."""
    saved = refiner.run_blocks, refiner.concatenate_channels_last, global_matcher.SOFTMAX_SLICE_ELEMENTS
    refiner.run_blocks, refiner.concatenate_channels_last = plain_blocks, lambda parts: torch.cat(parts, dim=1)
    global_matcher.SOFTMAX_SLICE_ELEMENTS = 2**62
    try:
        yield
    finally:
        refiner.run_blocks, refiner.concatenate_channels_last, global_matcher.SOFTMAX_SLICE_ELEMENTS = saved


def timed_match(model: PMatch, images: tuple, plain: bool) -> tuple[float, MatchResult]:
    """Seconds of one ``match`` of the pair, and its result."""
    with torch.inference_mode(), (plain_network() if plain else nullcontext()):
        start = time.perf_counter()
        result = model.match(*images, symmetric=True)
        return time.perf_counter() - start, result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pair", nargs=2, type=Path, default=[SCENE / "view_00.jpg", SCENE / "view_01.jpg"])
    parser.add_argument("--repeats", type=int, default=10, help="paired runs after one warm-up of each")
    args = parser.parse_args(argv)
    model = load_model(None, "cpu")
    images = tuple(load_image(path) for path in args.pair)
    _, fast_result = timed_match(model, images, plain=False)
    _, plain_result = timed_match(model, images, plain=True)
    seconds: dict[str, list[float]] = {"plain": [], "fast": []}
    for repeat in range(args.repeats):
        order = ("plain", "fast") if repeat % 2 == 0 else ("fast", "plain")
        for name in order:
            seconds[name].append(timed_match(model, images, plain=name == "plain")[0])
    ratios = [p / f for p, f in zip(seconds["plain"], seconds["fast"], strict=True)]
    difference = max(float((a - b).abs().max()) for a, b in ((fast_result.warp0to1, plain_result.warp0to1),
                                                             (fast_result.warp1to0, plain_result.warp1to0)))
    print(json_text({"median_seconds": {k: round(statistics.median(v), 3) for k, v in seconds.items()},
                     "range_seconds": {k: [round(min(v), 3), round(max(v), 3)] for k, v in seconds.items()},
                     "median_plain_over_fast": round(statistics.median(ratios), 3),
                     "repeats": args.repeats, "threads": torch.get_num_threads(),
                     "max_warp_difference": difference}))


if __name__ == "__main__":
    main()
