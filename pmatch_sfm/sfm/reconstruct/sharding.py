"""Matching split over the processes of a ``torchrun`` job; rank 0 merges the shards."""

from __future__ import annotations

import os
from pathlib import Path

from ...matching.dense import PairMatcher, match_pairs, merge_match_files, shard_of
from ..image_set import ImageSet
from .config import ReconstructConfig


def distributed() -> tuple[int, int]:
    """``(rank, world_size)`` under torchrun, ``(0, 1)`` otherwise."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def barrier() -> None:
    """Wait for every rank of the torchrun job (gloo process group, created on first use)."""
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    dist.barrier()


def sharded_matching(pairs, output: Path, matcher: PairMatcher, images: ImageSet, config: ReconstructConfig,
                      rank: int, world_size: int, fingerprint: str, overwrite: bool) -> None:
    """Under torchrun: each rank matches its shard; rank 0 merges the shards into matches.h5."""
    shard_path = output / f"matches.rank{rank}.h5"
    match_pairs(shard_of(pairs, rank, world_size), shard_path, matcher, sizes=images.sizes, digests=images.digests,
                batch_size=config.matching.batch_size, overwrite=overwrite, fingerprint=fingerprint,
                progress=rank == 0)
    barrier()
    if rank == 0:
        merge_match_files([output / f"matches.rank{r}.h5" for r in range(world_size)], output / "matches.h5",
                          fingerprint)
