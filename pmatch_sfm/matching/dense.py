"""Matching a list of image pairs into an HDF5 cache that resumes.

:func:`match_pairs` runs any pair matcher (PMatch through :class:`PMatchPairMatcher`, or a test
oracle) over the pairs that are not stored yet, writing each pair as soon as it is done, so an
interrupted run continues where it stopped. Pairs can be split over processes with ``shard``
(one output file per shard, then :func:`merge_match_files`).
"""

from __future__ import annotations

import functools
import logging
import os
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import torch
from tqdm import tqdm

from ..images import load_image
from ..model.pmatch import PMatch, Pyramid
from ..model.result import MatchResult, SparseMatches
from ..model.sampling import (
    DEFAULT_MAX_CYCLE_ERROR,
    DEFAULT_NUM_MATCHES,
    DEFAULT_THRESHOLD,
    check_max_cycle_error,
    sample_matches,
)
from ..storage import WRITE_MARGIN, require_free_space
from .feature_cache import FeatureCache, cache_friendly_order
from .h5 import (
    UnreadableFileError,
    copy_readable_pairs,
    file_fingerprint,
    find_pair,
    pair_key,
    stored_pairs,
    valid_arrays,
    write_group,
)
from .propagation import PropagationConfig, propagate_matches
from .selection import SelectionConfig, select_matches
from .subpixel import SubpixelConfig, matches_affine, refine_and_correlate
from .types import Pair, PairMatches

logger = logging.getLogger(__name__)

PairMatcher = Callable[[Sequence[Pair]], list[PairMatches]]
"""Matches a batch of pairs of image names; one :class:`PairMatches` per pair, in order."""


@dataclass(frozen=True)
class DenseMatchingConfig:
    """How PMatch is run on each pair.

    Attributes:
        num_matches: matches kept per pair (sampled from both directions; with ``selection``,
            more are sampled and this many kept).
        threshold: minimum certainty of a sampled match.
        max_cycle_error: forward-backward check of the sampled matches, in pixels of the matching
            grid (the working resolution, or the upsample pass's; ``None``: off); see
            :func:`pmatch_sfm.model.sampling.sample_matches`.
        working_size: long side of the working resolution (``None``: the model's).
        upsample_size: long side of an extra stride-1 refinement pass (``None``: the model's
            default, see :meth:`PMatch.match`; ``0``: none).
        max_load_side: images with a longer side are downscaled right after decoding, so memory
            stays bounded for huge photos; keypoints are scaled back to the original pixels.
        batch_size: pairs per forward pass (consecutive pairs of equal image sizes are batched).
        feature_cache_mb: memory for the encoder's pyramids of recently matched images, which
            the other pairs of these images reuse, in MB (0: none).
        propagation: sampled matches take a neighbouring pixel's warp where its patch fits
            better, which mends depth edges (:mod:`pmatch_sfm.matching.propagation`; ``None``: off).
        subpixel: photometric refinement of the sampled matches in the loaded images, after the
            propagation (:mod:`pmatch_sfm.matching.subpixel`; ``None``: off).
        selection: sample more matches than ``num_matches`` and keep, within each region of
            image 0, those whose patches correlate best, after the refinement
            (:mod:`pmatch_sfm.matching.selection`; ``None``: sample ``num_matches``).
    """

    num_matches: int = DEFAULT_NUM_MATCHES
    threshold: float = DEFAULT_THRESHOLD
    max_cycle_error: float | None = DEFAULT_MAX_CYCLE_ERROR
    working_size: int | None = None
    upsample_size: int | None = None
    max_load_side: int = 1600
    batch_size: int = 1
    feature_cache_mb: float = 256.0
    propagation: PropagationConfig | None = field(default_factory=PropagationConfig)
    subpixel: SubpixelConfig | None = field(default_factory=SubpixelConfig)
    selection: SelectionConfig | None = field(default_factory=SelectionConfig)

    def __post_init__(self) -> None:
        if self.num_matches < 1:
            raise ValueError(f"num_matches must be at least 1, got {self.num_matches}")
        if not 0 <= self.threshold < 1:
            raise ValueError(f"threshold must be in [0, 1), got {self.threshold}")
        check_max_cycle_error(self.max_cycle_error)
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {self.batch_size}")
        if self.max_load_side < 64:
            raise ValueError(f"max_load_side must be at least 64, got {self.max_load_side}")
        if not 0 <= self.feature_cache_mb < float("inf"):
            raise ValueError(f"feature_cache_mb must be 0 (no cache) or a positive size, got {self.feature_cache_mb}")

    def result_settings(self) -> dict[str, Any]:
        """The settings that decide the matches (all but the memory for cached features), as a dict."""
        settings = asdict(self)
        del settings["feature_cache_mb"]
        return settings


def sample_pair_matches(result: MatchResult, image0: np.ndarray, image1: np.ndarray,
                        config: DenseMatchingConfig, seed: int) -> SparseMatches:
    """The matches kept of one pair's dense result: sampled, propagated, refined, selected.

    Args:
        result: a single-pair symmetric :class:`MatchResult`.
        image0: the ``(H, W, 3)`` RGB image 0 as matched (of size ``result.size0``).
        image1: image 1 likewise.
        config: the sampling (``num_matches``, ``threshold``, ``max_cycle_error``) and the
            photometric steps (``propagation``, ``subpixel``, ``selection``).
        seed: the sampling seed.

    Returns:
        At most ``config.num_matches`` :class:`SparseMatches` in COLMAP pixels of ``image0`` and
        ``image1``, and never more than the matching grids of both directions hold (a larger
        ``num_matches`` is capped there, with a warning).
    """
    num = capped_num_matches(config.num_matches, grid_points(result))
    sampled = num if config.selection is None else config.selection.candidates(num)
    matches = sample_matches(result, sampled, threshold=config.threshold, max_cycle_error=config.max_cycle_error,
                             seed=seed)
    if config.propagation is not None:
        matches = propagate_matches(image0, image1, matches, result, config.propagation)
    correlation = None
    if config.subpixel is not None:
        matches, correlation = refine_and_correlate(image0, image1, matches, result, config.subpixel)
    if config.selection is not None:
        matches = select_matches(image0, image1, matches, result, num, config.selection,
                                 correlation if refinement_correlates_as_selection(config) else None)
    return matches


def refinement_correlates_as_selection(config: DenseMatchingConfig) -> bool:
    """Whether the sub-pixel refinement's correlations are those the selection would compute.

    They are when both compare the same patches (radius and smoothing) shaped by the same affine
    maps: the propagation's, which it gives every match, or else the dense warp's Jacobian over
    the span the selection uses (:func:`.subpixel.matches_affine`'s default,
    ``SubpixelConfig.jacobian_span``).
    """
    subpixel, selection = config.subpixel, config.selection
    if subpixel is None or selection is None:
        return False
    if (subpixel.radius, subpixel.sigma) != (selection.radius, selection.sigma):
        return False
    return config.propagation is not None or subpixel.jacobian_span == SubpixelConfig.jacobian_span


def grid_points(result: MatchResult) -> int:
    """The points of the matching grids of a single-pair ``result`` (both directions, if it has both)."""
    return sum(c.shape[-2] * c.shape[-1] for c in (result.certainty0to1, result.certainty1to0) if c is not None)


@functools.cache
def capped_num_matches(requested: int, available: int) -> int:
    """``requested`` matches, capped at the ``available`` grid points (warned once per pair of values).

    Args:
        requested: the matches asked for.
        available: the grid points that can give one (see :func:`grid_points`).

    Returns:
        ``min(requested, available)``.
    """
    if requested > available:
        logger.warning("num_matches %d is more than the %d points of the matching grids give; %d are sampled",
                       requested, available, available)
    return min(requested, available)


def pair_seed(name0: str, name1: str) -> int:
    """Sampling seed of a pair: a hash of its names, so results do not depend on order or sharding."""
    return zlib.crc32(pair_key(name0, name1).encode("utf-8"))


class PMatchPairMatcher:
    """PMatch as a :data:`PairMatcher` over images of ``image_root`` (names relative to it).

    Each image's encoder pyramid is kept in a :class:`FeatureCache` of ``config.feature_cache_mb``
    for the next pairs it is in, so the images must not change while the matcher is in use.
    """

    def __init__(self, model: PMatch, image_root: Path, config: DenseMatchingConfig = DenseMatchingConfig()):
        self.model, self.image_root, self.config = model, Path(image_root), config
        self.features = FeatureCache(int(config.feature_cache_mb * 2**20))

    def _load(self, name: str) -> tuple[np.ndarray, tuple[int, int]]:
        """The image, downscaled to ``max_load_side`` if larger, and its original ``(H, W)``."""
        # Images of an image set or a model, whose size was checked when the set was read.
        image = load_image(self.image_root / name, max_pixels=None)
        size = image.shape[:2]
        scale = self.config.max_load_side / max(size)
        if scale < 1:
            new_wh = (max(1, round(size[1] * scale)), max(1, round(size[0] * scale)))
            image = cv2.resize(image, new_wh, interpolation=cv2.INTER_AREA)
        return image, size

    def __call__(self, pairs: Sequence[Pair]) -> list[PairMatches]:
        """Matches of ``pairs``, run ``batch_size`` pairs at a time."""
        size = self.config.batch_size
        return [m for start in range(0, len(pairs), size) for m in self._batch(pairs[start:start + size])]

    def _pyramid(self, name: str, image: np.ndarray) -> Pyramid:
        """The encoder's pyramid of the image ``name``, from the cache or computed now."""
        return self.features.get(name, lambda: self.model.encode_for_matching(image, self.config.working_size))

    def _match(self, pairs: Sequence[Pair], images0: list[np.ndarray], images1: list[np.ndarray]) -> MatchResult:
        """The dense result of pairs whose images share one size per side, in one forward pass."""
        pyramids0 = concatenate_pyramids([self._pyramid(a, i) for (a, _), i in zip(pairs, images0, strict=True)])
        pyramids1 = concatenate_pyramids([self._pyramid(b, i) for (_, b), i in zip(pairs, images1, strict=True)])
        return self.model.match(images0, images1, symmetric=True, working_size=self.config.working_size,
                                upsample_size=self.config.upsample_size, pyramids=(pyramids0, pyramids1))

    def _batch(self, pairs: Sequence[Pair]) -> list[PairMatches]:
        loaded = [(self._load(a), self._load(b)) for a, b in pairs]
        shapes = {(first[0].shape, second[0].shape) for first, second in loaded}
        with torch.inference_mode():
            if len(shapes) == 1:
                result = self._match(pairs, [f[0] for f, _ in loaded], [s[0] for _, s in loaded])
                results = [result[i] for i in range(len(pairs))]
            else:
                results = [self._match([pair], [f[0]], [s[0]]) for pair, (f, s) in zip(pairs, loaded, strict=True)]
        out = []
        for (name0, name1), (first, second), result in zip(pairs, loaded, results, strict=True):
            sparse = sample_pair_matches(result, first[0], second[0], self.config, pair_seed(name0, name1))
            scale0, scale1 = _scale(first[0].shape[:2], first[1]), _scale(second[0].shape[:2], second[1])
            affine = matches_affine(result, sparse).numpy()
            out.append(PairMatches(name0, name1, sparse.keypoints0.numpy() * scale0,
                                   sparse.keypoints1.numpy() * scale1, sparse.scores.numpy().astype(np.float32),
                                   affine * scale1[:, None] / scale0[None, :]))
        return out


def concatenate_pyramids(pyramids: Sequence[Pyramid]) -> Pyramid:
    """One pyramid of the batches of ``pyramids`` (equal shapes per stride), in order."""
    if len(pyramids) == 1:
        return pyramids[0]
    return {stride: torch.cat([p[stride] for p in pyramids]) for stride in pyramids[0]}


def _scale(loaded_hw: tuple[int, int], original_hw: tuple[int, int]) -> np.ndarray:
    """``(2,)`` float32 ``(x, y)`` factors from a resized copy's pixels to the original's.

    COLMAP coordinates scale with the size; a local affine map ``J`` between two resized copies
    becomes ``diag(scale1) J diag(scale0)^-1`` between the originals.
    """
    return np.array([original_hw[1] / loaded_hw[1], original_hw[0] / loaded_hw[0]], np.float32)


def shard_of(pairs: Sequence[Pair], rank: int, world_size: int) -> list[Pair]:
    """The pairs of shard ``rank`` of ``world_size`` (every ``world_size``-th pair)."""
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"shard {rank} of {world_size} does not exist")
    return list(pairs[rank::world_size])


CACHE_BLOCK = 8
"""Images per block of :func:`cache_friendly_order` when matching: three blocks of pyramids at
the shipped weights' working size (8 MB an image) fit the default feature cache."""

KEPT_SETTINGS = 2
"""Match files of other settings kept next to the current one (so switching back reuses them);
older ones are deleted, which bounds the disk use to ``KEPT_SETTINGS + 1`` match files."""


def settings_file(path: Path, fingerprint: str | None) -> Path:
    """Where the match file ``path`` made with other settings (``fingerprint``) is kept.

    Args:
        path: the current match file, e.g. ``matches.h5``.
        fingerprint: the settings of the kept file (``None``: unknown).

    Returns:
        ``matches-<fingerprint>.h5`` next to ``path``.
    """
    return path.with_name(f"{path.stem}-{fingerprint or 'unknown'}{path.suffix}")


def _keep_for_other_settings(path: Path, fingerprint: str | None) -> None:
    """Move ``path`` to its :func:`settings_file`, deleting all but the newest kept files."""
    kept = settings_file(path, fingerprint)
    os.replace(path, kept)
    kept.touch()
    others = sorted(path.parent.glob(f"{path.stem}-*{path.suffix}"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in others[KEPT_SETTINGS:]:
        old.unlink()
        logger.info("deleted %s (matches of older settings; at most %d are kept)", old, KEPT_SETTINGS)
    logger.info("%s was made with other matching settings; kept as %s", path, kept)


def _recover(path: Path, error: OSError) -> None:
    """Set a damaged match file aside as ``<name>.corrupt`` and rebuild ``path`` from what can be read."""
    aside = path.with_name(path.name + ".corrupt")
    os.replace(path, aside)
    copied = copy_readable_pairs(aside, path)
    logger.warning("%s; set aside as %s, %d readable pairs kept, the others are matched again", error, aside, copied)


def _switch_settings(path: Path, fingerprint: str) -> None:
    """Make ``path`` the match file of ``fingerprint``: keep the current one, reuse a kept one."""
    if path.exists():
        try:
            stored = file_fingerprint(path)
        except UnreadableFileError as error:
            _recover(path, error)
            stored = file_fingerprint(path)
        if stored == fingerprint:
            return
        _keep_for_other_settings(path, stored)
    kept = settings_file(path, fingerprint)
    if kept.exists():
        os.replace(kept, path)
        logger.info("reusing the matches of these settings from %s", kept)


def _open_cache(path: Path, overwrite: bool, fingerprint: str | None,
                sizes: dict[str, tuple[int, int]] | None, digests: dict[str, str] | None) -> set[str]:
    """Keys already done in ``path`` for these settings and images; removes the invalid groups.

    A file made with other settings (``fingerprint``) is kept aside for when they come back
    (:data:`KEPT_SETTINGS`); a damaged one is set aside and rebuilt from its readable pairs.
    """
    if overwrite:
        path.unlink(missing_ok=True)
        if fingerprint is not None:
            settings_file(path, fingerprint).unlink(missing_ok=True)
    if fingerprint is not None:
        _switch_settings(path, fingerprint)
    try:
        valid, invalid = stored_pairs(path, sizes, digests)
    except UnreadableFileError as error:
        _recover(path, error)
        valid, invalid = stored_pairs(path, sizes, digests)
    if invalid:
        logger.warning("%s: %d partial, corrupt or outdated pairs will be matched again", path, len(invalid))
        with h5py.File(path, "a") as f:
            for key in invalid:
                del f[key]
    if fingerprint is not None:
        with h5py.File(path, "a") as f:
            f.attrs["fingerprint"] = fingerprint
    return valid


def pending_pairs(pairs: Sequence[Pair], path: Path, fingerprint: str | None,
                  sizes: dict[str, tuple[int, int]] | None = None, digests: dict[str, str] | None = None) -> int:
    """How many of ``pairs`` :func:`match_pairs` would match, reading ``path`` without changing it.

    Args:
        pairs: ``(name0, name1)`` image names.
        path: the match file.
        fingerprint: the matcher's settings (a file of other settings holds nothing).
        sizes: image name -> ``(H, W)``, as for :func:`match_pairs`.
        digests: image name -> content hash, as for :func:`match_pairs`.

    Returns:
        The number of pairs missing, invalid or unreadable (a pair stored the other way round
        counts as stored).
    """
    try:
        if path.exists() and fingerprint is not None and file_fingerprint(path) != fingerprint:
            return len(pairs)
        valid, _ = stored_pairs(path, sizes, digests)
    except UnreadableFileError:
        return len(pairs)
    return sum(find_pair(*pair, valid) is None for pair in pairs)


def _write_batch(output: Path, batch: Sequence[Pair], results: Sequence[PairMatches],
                 sizes: dict[str, tuple[int, int]], digests: dict[str, str] | None, seconds: float) -> None:
    """Write the matches of one batch (``seconds`` of matching, shared equally), checking the disk first."""
    arrays = sum(m.keypoints0.nbytes + m.keypoints1.nbytes + m.scores.nbytes
                 + (m.affine.nbytes if m.affine is not None else 0) for m in results)
    require_free_space(output.parent, 2 * arrays + WRITE_MARGIN, f"the matches in {output}")
    with h5py.File(output, "a") as f:
        for pair, matches in zip(batch, results, strict=True):
            write_group(f, pair[0], pair[1], matches.keypoints0, matches.keypoints1, matches.scores,
                        sizes[pair[0]], sizes[pair[1]], affine=matches.affine,
                        digests=(digests[pair[0]], digests[pair[1]]) if digests is not None else None,
                        seconds=seconds / len(batch), overwrite=True)


def match_pairs(pairs: Sequence[Pair], output: Path, matcher: PairMatcher, *,
                sizes: dict[str, tuple[int, int]], digests: dict[str, str] | None = None, batch_size: int = 1,
                overwrite: bool = False, fingerprint: str | None = None, progress: bool = True,
                order_block: int | None = CACHE_BLOCK) -> Path:
    """Match every pair not yet in ``output`` (an HDF5 file, layout in :mod:`.h5`).

    Args:
        pairs: ``(name0, name1)`` image names.
        output: the HDF5 cache; valid pairs in it, either way round, are skipped, partial or
            damaged ones redone. Each pair records the seconds the matcher took for it
            (attribute ``seconds``).
        matcher: called with batches of up to ``batch_size`` pairs.
        sizes: ``(H, W)`` of every image, stored with the pairs (a stored pair of images whose size
            changed since is matched again).
        digests: content hash of every image, stored with the pairs (a stored pair of an image
            replaced since is matched again); ``None``: not checked.
        batch_size: pairs per call of ``matcher``.
        overwrite: discard the cache and match everything again.
        fingerprint: the settings of the matcher; a cache made with other settings is kept aside
            and one made with these settings earlier is reused.
        progress: show a progress bar.
        order_block: the pairs to match run in :func:`cache_friendly_order` of this block
            (``None``: in the order given).

    Returns:
        ``output``.

    Raises:
        DiskFullError: the disk has no room for the next batch (the pairs written so far stay).
    """
    output.parent.mkdir(parents=True, exist_ok=True)
    done = _open_cache(output, overwrite, fingerprint, sizes, digests)
    todo = [pair for pair in pairs if find_pair(*pair, done) is None]
    if order_block is not None:
        todo = cache_friendly_order(todo, order_block)
    if len(todo) < len(pairs):
        logger.info("%s: %d of %d pairs already matched", output.name, len(pairs) - len(todo), len(pairs))
    with tqdm(total=len(todo), desc="matching", unit="pair", disable=not progress) as bar:
        for start in range(0, len(todo), batch_size):
            batch = todo[start:start + batch_size]
            began = time.perf_counter()
            results = matcher(batch)
            seconds = time.perf_counter() - began
            if len(results) != len(batch):
                raise RuntimeError(f"the matcher returned {len(results)} results for {len(batch)} pairs")
            _write_batch(output, batch, results, sizes, digests, seconds)
            bar.update(len(batch))
    return output


def read_matches(path: Path, pairs: Sequence[Pair]) -> list[PairMatches]:
    """The stored matches of ``pairs``, in order.

    Args:
        path: the match file.
        pairs: ``(name0, name1)`` image names.

    Returns:
        One :class:`PairMatches` per pair, in the pair's order (a pair stored the other way round
        is :meth:`PairMatches.reversed`).

    Raises:
        KeyError: naming the first pair missing, or failing its checksum.
    """
    out = []
    with h5py.File(path, "r") as f:
        for name0, name1 in pairs:
            key, flipped = find_pair(name0, name1, f) or (None, False)
            arrays = valid_arrays(f[key]) if key is not None else None
            if arrays is None:
                raise KeyError(f"{path} has no valid matches for {name0} - {name1}; run the matching stage")
            out.append(PairMatches(name1, name0, **arrays).reversed() if flipped
                       else PairMatches(name0, name1, **arrays))
    return out


def merge_match_files(shards: Sequence[Path], output: Path, fingerprint: str | None = None) -> Path:
    """Copy the pairs of several shard files into ``output`` (pairs already there are kept).

    With ``fingerprint``, shards made with other settings are an error.
    """
    for shard in shards:
        if fingerprint is not None and file_fingerprint(shard) != fingerprint:
            raise ValueError(f"{shard} was made with other matching settings than {output}")
    done = _open_cache(output, False, fingerprint, None, None)
    with h5py.File(output, "a") as out:
        for shard in shards:
            valid, _ = stored_pairs(shard)
            with h5py.File(shard, "r") as f:
                for key in sorted(valid - done):
                    f.copy(f[key], out, name=key)
                    done.add(key)
    return output
