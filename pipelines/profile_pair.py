"""Where the time of one pair goes as ``reconstruct`` matches it, stage by stage, with FLOPs.

The pair runs through the steps of :class:`pmatch_sfm.matching.dense.PMatchPairMatcher` with the
shipped weights and the default :class:`~pmatch_sfm.matching.dense.DenseMatchingConfig`: image
loading (decoding and downscaling), conversion and resizing to the working size, the network
(encoder, pMIM attention T, matching attention L, similarity and embeddings, decoder, each
refiner) on both directions, the upsample pass, then sampling, propagation, sub-pixel
refinement, selection and the HDF5 write. Each stage is timed on its own (forward hooks for the
network's modules), the median over ``--repeats`` runs after a warm-up; the table gives seconds
and share of the pair's total.

The network's FLOPs (matrix products and convolutions, ``torch.utils.flop_counter``) over its
seconds give the rate it reaches, compared with the rate of a large float32 matrix product on
the same threads, which is about the most this CPU does: the distance to the machine's limit.

    python -m pipelines.profile_pair                                  # the bundled coffee pair
    python -m pipelines.profile_pair --pair A.jpg B.jpg --repeats 5 --output profile.json
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from pmatch_sfm.images import images_to_batch
from pmatch_sfm.matching import dense
from pmatch_sfm.matching.dense import DenseMatchingConfig, PMatchPairMatcher, sample_pair_matches
from pmatch_sfm.matching.h5 import write_pair_matches
from pmatch_sfm.model.pmatch import PMatch, load_model
from pmatch_sfm.strict_json import write_json

EXAMPLE_PAIR = Path(__file__).resolve().parents[1] / "examples" / "scene" / "images"
NETWORK_MODULES = {"encoder": "encoder", "T (pMIM attention)": "pmim_transformer",
                   "L (matching attention)": "matching_transformer", "refiner 8": "refiners.8",
                   "refiner 4": "refiners.4", "refiner 2": "refiners.2", "refiner 1": "refiners.1"}
"""Table rows of the network -> its submodule, timed by forward hooks."""
NETWORK_STAGES = {*NETWORK_MODULES, "similarity and embeddings", "decoder D", "resizing", "upsample pass",
                  "network and upsample pass"}
"""The stages that :meth:`PMatch.match` runs (the FLOPs are counted over them)."""
SAMPLING_STEPS = {"sample_matches": "sampling", "propagate_matches": "propagation",
                  "refine_and_correlate": "sub-pixel refinement", "select_matches": "selection"}
"""The steps of :func:`pmatch_sfm.matching.dense.sample_pair_matches` -> their table rows."""


class StageClock:
    """Exclusive seconds per named stage, summed over the calls within one run.

    A stage entered inside another is taken out of the outer one's time, except inside the
    stages of ``absorbing``, which keep everything they call (the upsample pass's resizing and
    stride-1 refiner count as the upsample pass).
    """

    def __init__(self, absorbing: tuple[str, ...] = ("upsample pass",)) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.absorbing = absorbing
        self._open: list[list] = []  # [name, start, seconds of the stages inside]

    def enter(self, name: str) -> None:
        """Start timing ``name``."""
        if any(outer in self.absorbing for outer, *_ in self._open):
            name = ""  # counted by the absorbing stage
        self._open.append([name, time.perf_counter(), 0.0])

    def leave(self) -> None:
        """Stop timing the innermost open stage."""
        name, start, inner = self._open.pop()
        elapsed = time.perf_counter() - start
        if not name:
            return
        self.seconds[name] += elapsed - inner
        if self._open:
            self._open[-1][2] += elapsed

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as ``name``."""
        self.enter(name)
        try:
            yield
        finally:
            self.leave()

    def hook(self, module: torch.nn.Module, name: str) -> None:
        """Time every forward call of ``module`` as ``name``."""
        module.register_forward_pre_hook(lambda *_: self.enter(name))
        module.register_forward_hook(lambda *_: self.leave())

    def wrap(self, owner: object, attribute: str, name: str) -> None:
        """Time every call of the method ``owner.attribute`` as ``name``."""
        method = getattr(owner, attribute)

        def timed(*args, **kwargs):
            with self.stage(name):
                return method(*args, **kwargs)
        setattr(owner, attribute, timed)


def instrument(model: PMatch, clock: StageClock) -> None:
    """Time the stages on ``clock``: the network's modules by hooks, its methods and the sampling steps by wrapping."""
    for name, module in NETWORK_MODULES.items():
        clock.hook(model.get_submodule(module), name)
    clock.wrap(model.global_matcher, "similarity", "similarity and embeddings")
    clock.wrap(model.global_matcher, "embeddings", "similarity and embeddings")
    clock.hook(model.global_matcher, "decoder D")  # the global matcher's forward: D, positional embedding
    clock.wrap(model, "_resize_pair", "resizing")
    clock.wrap(model, "_upsample_pass", "upsample pass")
    for function, name in SAMPLING_STEPS.items():  # sample_pair_matches looks them up in its module
        clock.wrap(dense, function, name)


def profile_run(model: PMatch, matcher: PMatchPairMatcher, names: tuple[str, str], config: DenseMatchingConfig,
                clock: StageClock, scratch: Path) -> None:
    """One pair through every step, as the pair matcher runs it, timed on ``clock``."""
    with clock.stage("image loading"):
        (image0, size0), (image1, size1) = (matcher._load(n) for n in names)
    with clock.stage("to tensors"):
        batch0, batch1 = images_to_batch(image0), images_to_batch(image1)
    with clock.stage("network and upsample pass"), torch.inference_mode():
        result = model.match(batch0, batch1, symmetric=True, working_size=config.working_size,
                             upsample_size=config.upsample_size)
    matches = sample_pair_matches(result, image0, image1, config, seed=0)
    with clock.stage("writing"):
        write_pair_matches(scratch / "matches.h5", *names, matches, size0, size1, overwrite=True)


def table(seconds: dict[str, float]) -> list[dict[str, float | str]]:
    """Rows ``stage, seconds, share`` (of the pair's total), and the total.

    ``network, other`` is what the network's own stages leave of :meth:`PMatch.match`
    (normalisation, interpolation, the result's layout).
    """
    total = sum(seconds.values())
    rows = [{"stage": "network, other" if name == "network and upsample pass" else name, "seconds": value,
             "share": value / total} for name, value in seconds.items()]
    return rows + [{"stage": "total", "seconds": total, "share": 1.0}]


def matmul_gflops(threads: int, size: int = 2048, repeats: int = 5) -> float:
    """GFLOP/s of a ``size`` x ``size`` float32 matrix product on ``threads`` threads (best of ``repeats``)."""
    torch.set_num_threads(threads)
    a, b = torch.rand(size, size), torch.rand(size, size)
    torch.mm(a, b)
    best = min(_seconds(lambda: torch.mm(a, b)) for _ in range(repeats))
    return 2 * size**3 / best / 1e9


def _seconds(work: Callable[[], object]) -> float:
    start = time.perf_counter()
    work()
    return time.perf_counter() - start


def network_gflops(model: PMatch, matcher: PMatchPairMatcher, names: tuple[str, str],
                   config: DenseMatchingConfig) -> float:
    """GFLOPs of one pair's network and upsample pass."""
    (image0, _), (image1, _) = (matcher._load(n) for n in names)
    counter = FlopCounterMode(display=False)
    with counter, torch.inference_mode():
        model.match(image0, image1, symmetric=True, working_size=config.working_size,
                    upsample_size=config.upsample_size)
    return counter.get_total_flops() / 1e9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pair", nargs=2, type=Path,
                        default=[EXAMPLE_PAIR / "view_00.jpg", EXAMPLE_PAIR / "view_01.jpg"],
                        help="the two images (default: two 480x640 views of the bundled scene)")
    parser.add_argument("--weights", help="weights (default: the shipped ones)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs after one warm-up; the median is kept")
    parser.add_argument("--output", type=Path, help="also write the table as JSON here")
    args = parser.parse_args(argv)
    threads = torch.get_num_threads()
    model, config = load_model(args.weights, "cpu"), DenseMatchingConfig()
    root = args.pair[0].parent
    names = (args.pair[0].name, str(args.pair[1].relative_to(root)) if args.pair[1].is_relative_to(root)
             else str(args.pair[1].resolve()))
    matcher = PMatchPairMatcher(model, root, config)
    clocks = []
    with tempfile.TemporaryDirectory() as scratch:
        profile_run(model, matcher, names, config, StageClock(), Path(scratch))  # warm-up, untimed hooks
        instrument(model, clock := StageClock())
        for _ in range(args.repeats):
            clock.seconds.clear()
            profile_run(model, matcher, names, config, clock, Path(scratch))
            clocks.append(dict(clock.seconds))
    median = {name: statistics.median(c[name] for c in clocks) for name in clocks[0]}
    rows = table(median)
    gflops = network_gflops(model, matcher, names, config)
    network_seconds = sum(value for name, value in median.items() if name in NETWORK_STAGES)
    peak = matmul_gflops(threads)
    print(f"one pair, {names[0]} and {names[1]}, {threads} threads, median of {args.repeats} runs")
    print("| stage | seconds | share |\n|---|---|---|")
    for row in rows:
        print(f"| {row['stage']} | {row['seconds']:.3f} | {100 * row['share']:.1f}% |")
    print(f"network: {gflops:.1f} GFLOPs per pair in {network_seconds:.2f} s = {gflops / network_seconds:.1f} "
          f"GFLOP/s; a 2048^2 float32 matrix product reaches {peak:.1f} GFLOP/s on these threads "
          f"({100 * gflops / network_seconds / peak:.0f}% of it)")
    if args.output:
        write_json(args.output, {"pair": [str(p) for p in args.pair], "threads": threads, "repeats": args.repeats,
                                 "stages": rows, "network_gflops": gflops, "matmul_gflops_per_s": peak})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
