"""Merging per-pair dense matches into per-image keypoints shared by every pair.

A dense matcher returns, for each pair, matches at positions of its own choosing: the same 3-D
point seen in pairs (A, B) and (A, C) lands at slightly different positions of A. COLMAP builds
tracks from keypoint *indices*, so without merging no track is longer than two views and
mapping fails. Per image:

1. every observation of the image (from all its pairs, both sides) falls into a square cell of
   ``cell_size`` pixels;
2. each occupied cell becomes one keypoint, placed at the score-weighted average of its
   observations (snapping to the cell centre would cost pose accuracy; the merging's effect is
   measured by ``python -m pipelines.benchmark_merging``);
3. only the ``max_keypoints`` cells with the largest total score are kept;
4. each observation is re-assigned to the nearest kept keypoint within ``radius`` pixels (its
   own cell's or a neighbour's); observations with none are dropped;
5. per pair, matches between the same keypoints are fused and the rest made one-to-one, keeping
   the highest score first;
6. where the pairs carry the local affine maps of their dense warps, the keypoints are moved so
   that the raw matches behind the kept ones agree with them (:mod:`.keypoint_adjustment`).

Coordinates are pixels of the original images, COLMAP convention (top-left pixel centre at
(0.5, 0.5)).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ..configuration import check_positive
from ..matching.h5 import image_key, pair_key
from ..matching.types import Pair, PairMatches
from .keypoint_adjustment import AdjustmentConfig, WarpLinks, adjust_keypoints


@dataclass(frozen=True)
class MergeConfig:
    """Parameters of :func:`merge_matches` (pixels of the original images).

    Attributes:
        cell_size: side of the merging cells; larger cells give longer tracks but mix nearby
            points into one keypoint.
        radius: how far an observation may be from the keypoint it is re-assigned to.
        max_keypoints: cap on keypoints per image (those with the largest total score stay).
        min_score: observations of matches scored below this are ignored.
        adjustment: how keypoints are moved to agree with the pairs' local warps;
            ``None`` keeps the merged positions.
    """

    cell_size: float = 2.0
    radius: float = 2.0
    max_keypoints: int = 30000
    min_score: float = 0.0
    adjustment: AdjustmentConfig | None = AdjustmentConfig()

    def __post_init__(self) -> None:
        check_positive("cell_size", self.cell_size, "pixels")
        check_positive("radius", self.radius, "pixels")
        if self.max_keypoints < 1:
            raise ValueError(f"max_keypoints must be at least 1, got {self.max_keypoints}")


@dataclass(frozen=True)
class MergedMatches:
    """Per-image keypoints and per-pair index matches, ready for a COLMAP database.

    Attributes:
        keypoints: image name -> ``(K, 2)`` float32 keypoints.
        scores: image name -> ``(K,)`` float32 total score of the observations merged into each.
        matches: ``(name0, name1)`` -> ``(M, 2)`` uint32 indices into the two images' keypoints.
        match_scores: ``(name0, name1)`` -> ``(M,)`` float32 score of each match.
    """

    keypoints: dict[str, np.ndarray]
    scores: dict[str, np.ndarray]
    matches: dict[Pair, np.ndarray]
    match_scores: dict[Pair, np.ndarray]


def _cell_keys(cells: np.ndarray) -> np.ndarray:
    """One int64 per integer cell ``(N, 2)`` (columns and rows up to +-2^31)."""
    return (cells[:, 0].astype(np.int64) << 32) + (cells[:, 1].astype(np.int64) & 0xFFFFFFFF)


def cluster_observations(points: np.ndarray, scores: np.ndarray,
                         config: MergeConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge the observations of one image into keypoints (steps 1-4 of the module docstring).

    Args:
        points: ``(N, 2)`` observation positions.
        scores: ``(N,)`` positive weights.
        config: the cell size, radius and keypoint limit.

    Returns:
        ``keypoints (K, 2)`` float32, ``keypoint_scores (K,)`` float32 and ``assignment (N,)``
        int64: the keypoint of each observation, -1 when it was dropped.
    """
    if len(points) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)
    cells = np.floor(points / config.cell_size).astype(np.int64)
    unique_keys, cell_of = np.unique(_cell_keys(cells), return_inverse=True)
    weight = np.bincount(cell_of, weights=scores, minlength=len(unique_keys))
    centres = np.stack([np.bincount(cell_of, weights=scores * points[:, d], minlength=len(unique_keys))
                        for d in range(2)], axis=1) / weight[:, None]
    keep = np.argsort(-weight, kind="stable")[:config.max_keypoints]
    keep.sort()  # keypoints ordered by cell key: deterministic, spatially coherent
    kept_keys, centres, weight = unique_keys[keep], centres[keep], weight[keep]

    # Nearest kept keypoint among the 3 x 3 neighbouring cells, within the radius. A cell larger
    # than the radius cannot hide a closer keypoint beyond the neighbours.
    reach = int(np.ceil(config.radius / config.cell_size))
    best = np.full(len(points), -1, np.int64)
    best_distance = np.full(len(points), config.radius)
    for dx in range(-reach, reach + 1):
        for dy in range(-reach, reach + 1):
            keys = _cell_keys(cells + np.array([dx, dy]))
            slot = np.searchsorted(kept_keys, keys).clip(max=len(kept_keys) - 1)
            found = kept_keys[slot] == keys
            distance = np.where(found, np.linalg.norm(points - centres[slot], axis=1), np.inf)
            closer = distance <= best_distance
            best[closer], best_distance[closer] = slot[closer], distance[closer]
    return centres.astype(np.float32), weight.astype(np.float32), best


def one_to_one(index0: np.ndarray, index1: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index matches ``(M, 2)`` uint32 and scores ``(M,)`` with every keypoint used at most once.

    Matches between the same two keypoints are fused (their scores add up); then the greedy
    assignment by decreasing score: a match is kept when neither of its keypoints is taken by a
    better one (ties: the earlier match wins). Computed in rounds: every match that is the best
    remaining one of both its keypoints is kept (greedy would keep it too), the matches it
    conflicts with are dropped, and the rest goes to the next round.
    """
    valid = (index0 >= 0) & (index1 >= 0)
    index0, index1, scores = index0[valid], index1[valid], scores[valid]
    if index0.size == 0:
        return np.zeros((0, 2), np.uint32), np.zeros(0, np.float32)
    pairs, inverse = np.unique(np.stack([index0, index1], 1), axis=0, return_inverse=True)
    fused = np.bincount(inverse.ravel(), weights=scores, minlength=len(pairs))
    order = np.argsort(-fused, kind="stable")
    pairs, fused = pairs[order], fused[order]
    kept = []
    while len(pairs):
        best0 = np.zeros(len(pairs), bool)
        best0[np.unique(pairs[:, 0], return_index=True)[1]] = True
        best1 = np.zeros(len(pairs), bool)
        best1[np.unique(pairs[:, 1], return_index=True)[1]] = True
        chosen = best0 & best1  # the first (best) remaining match of both keypoints
        kept.append((pairs[chosen], fused[chosen]))
        free = ~np.isin(pairs[:, 0], pairs[chosen, 0]) & ~np.isin(pairs[:, 1], pairs[chosen, 1])
        pairs, fused = pairs[free], fused[free]
    matches = np.concatenate([k[0] for k in kept])
    match_scores = np.concatenate([k[1] for k in kept])
    order = np.argsort(-match_scores, kind="stable")
    return matches[order].astype(np.uint32), match_scores[order].astype(np.float32)


def merge_matches(pairs: Iterable[PairMatches], config: MergeConfig = MergeConfig()) -> MergedMatches:
    """Per-image keypoints shared by all pairs, and one-to-one index matches per pair.

    Images appear in the result when at least one of their pairs has a match. A pair given twice
    (in either order) is an error, as the two sets of matches could not both be written to a
    COLMAP database.
    """
    pair_list = list(pairs)
    seen: set[frozenset[str]] = set()
    for pair in pair_list:
        key = frozenset((pair.name0, pair.name1))
        if key in seen:
            raise ValueError(f"the pair {pair.name0} - {pair.name1} is given twice; merge its matches first")
        seen.add(key)

    # Gather, per image, every observation: (pair number, side, match number).
    observations: dict[str, list[tuple[np.ndarray, np.ndarray, int, int]]] = {}
    for number, pair in enumerate(pair_list):
        strong = pair.scores >= config.min_score
        for side, (name, points) in enumerate(((pair.name0, pair.keypoints0), (pair.name1, pair.keypoints1))):
            rows = np.nonzero(strong)[0]
            observations.setdefault(name, []).append((points[rows].astype(np.float64),
                                                      pair.scores[rows].astype(np.float64), number * 2 + side, rows))
    keypoints, keypoint_scores, bounds = {}, {}, {}
    assigned = [np.full(len(p.scores), -1, np.int64) for p in pair_list for _ in range(2)]
    for name, chunks in observations.items():
        points = np.concatenate([c[0] for c in chunks])
        if len(points):
            bounds[name] = (points.min(0), points.max(0))
        scores = np.concatenate([c[1] for c in chunks])
        kpts, weights, assignment = cluster_observations(points, np.maximum(scores, 1e-6), config)
        keypoints[name], keypoint_scores[name] = kpts, weights
        start = 0
        for _, _, slot, rows in chunks:
            assigned[slot][rows] = assignment[start:start + len(rows)]
            start += len(rows)

    matches, match_scores = {}, {}
    for number, pair in enumerate(pair_list):
        index_matches, scores = one_to_one(assigned[2 * number], assigned[2 * number + 1], pair.scores)
        if len(index_matches):
            matches[(pair.name0, pair.name1)] = index_matches
            match_scores[(pair.name0, pair.name1)] = scores
    if config.adjustment is not None:
        keypoints = _adjusted(keypoints, bounds, pair_list, assigned, matches, config.adjustment)
    return MergedMatches(keypoints, keypoint_scores, matches, match_scores)


def _adjusted(keypoints: dict[str, np.ndarray], bounds: dict[str, tuple[np.ndarray, np.ndarray]],
              pair_list: list[PairMatches], assigned: list[np.ndarray], matches: dict[Pair, np.ndarray],
              config: AdjustmentConfig) -> dict[str, np.ndarray]:
    """``keypoints`` moved to agree with the local warps of the pairs that have them (step 6).

    The links are the raw matches whose two keypoints form one of the kept index matches. A
    keypoint never leaves the bounding box of its image's observations (``bounds``, min and max
    corner): near the border, the warps could otherwise push it out of the image.
    """
    names = list(keypoints)
    start = dict(zip(names, np.cumsum([0] + [len(keypoints[n]) for n in names])[:-1].tolist(), strict=True))
    links = []
    for number, pair in enumerate(pair_list):
        kept = matches.get((pair.name0, pair.name1))
        if pair.affine is None or kept is None:
            continue
        index0, index1 = assigned[2 * number], assigned[2 * number + 1]
        size1 = len(keypoints[pair.name1])
        kept_keys = np.sort(kept[:, 0].astype(np.int64) * size1 + kept[:, 1])
        keys = index0 * size1 + index1
        slot = np.searchsorted(kept_keys, keys).clip(max=len(kept_keys) - 1)
        rows = np.nonzero((index0 >= 0) & (index1 >= 0) & (kept_keys[slot] == keys))[0]
        links.append((index0[rows] + start[pair.name0], index1[rows] + start[pair.name1],
                      pair.keypoints0[rows], pair.keypoints1[rows], pair.affine[rows],
                      np.maximum(pair.scores[rows], 1e-6)))
    if not links:
        return keypoints
    stacked = WarpLinks(*(np.concatenate(parts) for parts in zip(*links, strict=True)))
    adjusted = adjust_keypoints(np.concatenate([keypoints[n] for n in names]), stacked, config)
    out = {}
    for name in names:
        moved = adjusted[start[name]:start[name] + len(keypoints[name])]
        out[name] = np.clip(moved, *bounds[name]).astype(np.float32) if len(moved) else moved
    return out


def write_tracks(path: Path, merged: MergedMatches) -> None:
    """``tracks.h5``: groups ``keypoints/<name>`` ``(K, 2)`` and ``matches/<pair key>`` ``(M, 2)``."""
    tmp = path.with_suffix(".tmp")
    with h5py.File(tmp, "w") as f:
        for name, points in merged.keypoints.items():
            f.create_dataset(f"keypoints/{image_key(name)}", data=points)
        for (a, b), matches in merged.matches.items():
            dataset = f.create_dataset(f"matches/{pair_key(a, b)}", data=matches)
            dataset.attrs.update({"name0": a, "name1": b})
    os.replace(tmp, path)


def read_tracks(path: Path, names: list[str]) -> MergedMatches:
    """Inverse of :func:`write_tracks` for the images ``names``."""
    keypoints, matches = {}, {}
    with h5py.File(path, "r") as f:
        for name in names:
            key = f"keypoints/{image_key(name)}"
            if key in f:
                keypoints[name] = f[key][()]
        for dataset in f["matches"].values() if "matches" in f else []:
            matches[(dataset.attrs["name0"], dataset.attrs["name1"])] = dataset[()]
    return MergedMatches(keypoints, {}, matches, {})
