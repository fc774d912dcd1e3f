"""Whether matching two pairs at once, one CPU thread each, beats one pair at a time on every thread.

The first ``--pairs`` pairs of the bundled scene are matched by
:class:`pmatch_sfm.matching.dense.PMatchPairMatcher` at its default settings (feature cache off, so
every pair costs the same) in two ways, alternately ``--rounds`` times:

* ``sequential``: one pair after the other, torch's intra-op threads set to ``--threads``;
* ``concurrent``: ``--threads`` Python threads each match every ``--threads``-th pair, with one
  intra-op thread (torch releases the interpreter lock inside its operations, so the network of one
  pair and the photometric steps of another can overlap).

The two ways take turns going first. Prints one JSON line per round (seconds per pair of each
way), then the medians.

    python -m scripts.experiments.pair_threads --pairs 16 --rounds 4
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import torch

from pipelines.profile_pair import EXAMPLE_PAIR as SCENE
from pmatch_sfm.matching.dense import DenseMatchingConfig, PMatchPairMatcher
from pmatch_sfm.matching.types import Pair
from pmatch_sfm.model.pmatch import load_model
from pmatch_sfm.sfm.pairs import exhaustive_pairs
from pmatch_sfm.strict_json import json_text


def scene_pairs(count: int) -> list[Pair]:
    """The first ``count`` exhaustive pairs of the bundled scene's images."""
    return exhaustive_pairs(sorted(p.name for p in SCENE.glob("*.jpg")))[:count]


def match_all(matcher: PMatchPairMatcher, pairs: Sequence[Pair]) -> None:
    """Match ``pairs`` one at a time (results dropped)."""
    for pair in pairs:
        matcher([pair])


def sequential_seconds(matchers: Sequence[PMatchPairMatcher], pairs: Sequence[Pair], threads: int) -> float:
    """Seconds per pair, one pair at a time on ``threads`` intra-op threads."""
    torch.set_num_threads(threads)
    start = time.perf_counter()
    match_all(matchers[0], pairs)
    return (time.perf_counter() - start) / len(pairs)


def concurrent_seconds(matchers: Sequence[PMatchPairMatcher], pairs: Sequence[Pair]) -> float:
    """Seconds per pair, one Python thread per matcher, each on one intra-op thread (a failure in
    a thread is raised here)."""
    torch.set_num_threads(1)
    start = time.perf_counter()
    with ThreadPoolExecutor(max_workers=len(matchers)) as pool:
        futures = [pool.submit(match_all, matcher, pairs[k::len(matchers)]) for k, matcher in enumerate(matchers)]
        for future in futures:
            future.result()
    return (time.perf_counter() - start) / len(pairs)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=16, help="pairs of the bundled scene per round")
    parser.add_argument("--rounds", type=int, default=4, help="alternations of the two ways")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads (and concurrent pairs)")
    args = parser.parse_args(argv)
    pairs = scene_pairs(args.pairs)
    model = load_model(None, "cpu")
    config = DenseMatchingConfig(feature_cache_mb=0)
    matchers = [PMatchPairMatcher(model, SCENE, config) for _ in range(args.threads)]
    match_all(matchers[0], pairs[:1])  # warm-up
    seconds: dict[str, list[float]] = {"sequential": [], "concurrent": []}
    ways = {"sequential": lambda: sequential_seconds(matchers, pairs, args.threads),
            "concurrent": lambda: concurrent_seconds(matchers, pairs)}
    for round_ in range(args.rounds):
        for way in (("sequential", "concurrent") if round_ % 2 == 0 else ("concurrent", "sequential")):
            seconds[way].append(ways[way]())
        print(json_text({"round": round_, **{way: round(values[-1], 3) for way, values in seconds.items()}}))
    print(json_text({"median_seconds_per_pair": {way: round(statistics.median(v), 3) for way, v in seconds.items()},
                     "pairs": len(pairs), "threads": args.threads}))


if __name__ == "__main__":
    main()
