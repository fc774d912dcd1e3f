"""Per-image encoder features kept across the pairs an image is in, bounded in memory.

PMatch's encoder sees one image at a time (the attention that follows sees both), so the pyramid
an image gets at the working resolution is the same in every pair it is in. :class:`FeatureCache`
keeps the most recently used pyramids within a byte budget; :func:`cache_friendly_order` puts
pairs in an order whose images stay in a small cache.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

from ..model.pmatch import Pyramid
from .types import Pair


def pyramid_bytes(pyramid: Pyramid) -> int:
    """Bytes held by the tensors of ``pyramid``."""
    return sum(t.numel() * t.element_size() for t in pyramid.values())


class FeatureCache:
    """Least-recently-used store of feature pyramids, at most ``max_bytes`` in all.

    A pyramid larger than the whole budget is computed and returned but not kept; ``max_bytes``
    0 keeps nothing.
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes < 0:
            raise ValueError(f"the cache's size must be 0 (off) or positive, got {max_bytes} bytes")
        self.max_bytes = max_bytes
        self.nbytes = 0
        self.hits = self.misses = 0
        self._entries: OrderedDict[Hashable, tuple[Pyramid, int]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: Hashable, compute: Callable[[], Pyramid]) -> Pyramid:
        """The pyramid stored under ``key``, or ``compute()``'s, kept for next time if it fits."""
        if key in self._entries:
            self._entries.move_to_end(key)
            self.hits += 1
            return self._entries[key][0]
        self.misses += 1
        pyramid = compute()
        size = pyramid_bytes(pyramid)
        if size <= self.max_bytes:
            while self.nbytes + size > self.max_bytes:
                _, (_, evicted) = self._entries.popitem(last=False)
                self.nbytes -= evicted
            self._entries[key] = (pyramid, size)
            self.nbytes += size
        return pyramid

    def clear(self) -> None:
        """Drop every pyramid (the hit and miss counts stay)."""
        self._entries.clear()
        self.nbytes = 0


def cache_friendly_order(pairs: Sequence[Pair], block: int) -> list[Pair]:
    """``pairs`` reordered tile by tile, so that a cache of ``3 * block`` images serves them.

    Images are numbered by first appearance and cut into blocks of ``block`` images; the pairs
    run by tile (the blocks of their two images), then by image. Within a row of tiles one block
    stays while the other changes, so a least-recently-used cache of three blocks loads each
    image about once per row of tiles it is in (exhaustive pairs of ``n`` images: about
    ``n / (2 * block)`` times on average instead of ``n / 2``).

    Args:
        pairs: ``(name0, name1)`` pairs; each keeps its own orientation.
        block: images per block, at least 1.

    Returns:
        The same pairs, reordered.
    """
    if block < 1:
        raise ValueError(f"block must be at least 1 image, got {block}")
    index: dict[str, int] = {}
    for pair in pairs:
        for name in pair:
            index.setdefault(name, len(index))

    def key(pair: Pair) -> tuple[int, int, int, int]:
        low, high = sorted(index[name] for name in pair)
        return low // block, high // block, low, high
    return sorted(pairs, key=key)
