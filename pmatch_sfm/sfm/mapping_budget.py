"""A mapping budget: the strongest, well-spread subset of a dense database's tracks.

Dense matching gives every image tens of thousands of keypoints; incremental mapping re-runs
bundle adjustment over all their tracks at every registration, so its cost grows with the
matches, not with what the poses need. This module picks, per image, at most
``per_image`` observations of the longest tracks, spread over a grid of the image, and writes a
copy of the database whose verified matches are only those of the picked tracks. The mapper
registers the images on that copy; the remaining tracks are triangulated afterwards with the
poses fixed (:func:`pmatch_sfm.sfm.mapping.run_mapping`).

Tracks are the connected components of the verified inlier matches (image, keypoint index)
nodes; a track's length is the number of distinct images it touches.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap


@dataclass(frozen=True)
class MappingBudget:
    """How much of the tracks the mapper sees.

    Attributes:
        per_image: observations each image contributes to the picked tracks (an image also keeps
            the observations of tracks picked by other images, so it can hold more).
        grid: the image is split into ``grid x grid`` cells; each cell gives its best track
            before any cell gives its second, so the picked tracks cover the whole image.
        per_pair: at most this many matches per pair, those of the longest tracks
            (``None``: no cap beyond ``per_image``).
    """

    per_image: int = 2000
    grid: int = 8
    per_pair: int | None = None

    def __post_init__(self) -> None:
        if self.per_image < 1:
            raise ValueError(f"per_image must be at least 1, got {self.per_image}")
        if self.grid < 1:
            raise ValueError(f"grid must be at least 1, got {self.grid}")
        if self.per_pair is not None and self.per_pair < 1:
            raise ValueError(f"per_pair must be at least 1 or None, got {self.per_pair}")


@dataclass(frozen=True)
class BudgetReport:
    """What the budget kept, for the run summary.

    Attributes:
        tracks: tracks of the full database (components with at least two observations).
        picked_tracks: tracks the mapper sees.
        matches: verified inlier matches of the full database.
        picked_matches: those the mapper sees.
        max_observations_per_image: the most picked observations in one image.
    """

    tracks: int
    picked_tracks: int
    matches: int
    picked_matches: int
    max_observations_per_image: int


def connected_components(num_nodes: int, edges: np.ndarray) -> np.ndarray:
    """Component label of each node: the smallest node index of its component.

    Args:
        num_nodes: nodes are ``0 .. num_nodes - 1``.
        edges: ``(E, 2)`` integer node pairs.

    Returns:
        ``(num_nodes,)`` int64 labels; an isolated node is its own label.

    Example:
        >>> connected_components(5, np.array([[0, 1], [3, 1], [2, 4]])).tolist()
        [0, 0, 2, 0, 2]
    """
    parent = np.arange(num_nodes, dtype=np.int64)
    u, v = edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64)
    while True:
        root_u, root_v = parent[u], parent[v]
        differ = root_u != root_v
        if not differ.any():
            return parent
        # Hook the larger root under the smaller one, then compress every path to its root.
        low, high = np.minimum(root_u[differ], root_v[differ]), np.maximum(root_u[differ], root_v[differ])
        np.minimum.at(parent, high, low)
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped


def pick_tracks(keypoints: list[np.ndarray], sizes: list[tuple[int, int]], pair_images: np.ndarray,
                pair_matches: list[np.ndarray], budget: MappingBudget) -> tuple[list[np.ndarray], BudgetReport]:
    """The matches of each pair that belong to the picked tracks.

    Args:
        keypoints: per image ``(K_i, 2)`` keypoints, pixels (x, y).
        sizes: per image ``(height, width)``.
        pair_images: ``(P, 2)`` indices into ``keypoints`` of each pair's two images.
        pair_matches: per pair ``(M_p, 2)`` keypoint indices into its two images.
        budget: how many observations each image contributes.

    Returns:
        Per pair, a ``(M_p,)`` boolean mask of the matches the mapper keeps; and the counts.
    """
    counts = [len(k) for k in keypoints]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    node_image = np.repeat(np.arange(len(keypoints)), counts)
    edges = np.concatenate([np.stack([offsets[i] + m[:, 0], offsets[j] + m[:, 1]], 1)
                            for (i, j), m in zip(pair_images, pair_matches, strict=True)]
                           + [np.zeros((0, 2), np.int64)]).astype(np.int64)
    labels = connected_components(int(offsets[-1]), edges)
    nodes = np.unique(edges)
    track, image = labels[nodes], node_image[nodes]
    distinct = np.unique(np.stack([track, image], 1), axis=0)
    track_ids, track_lengths = np.unique(distinct[:, 0], return_counts=True)
    length = track_lengths[np.searchsorted(track_ids, track)]
    degree = np.bincount(edges.ravel(), minlength=len(labels))[nodes]
    points = np.concatenate(keypoints)[nodes] if len(nodes) else np.zeros((0, 2))
    size = np.array(sizes, np.float64).reshape(-1, 2)[image]
    col = np.clip((points[:, 0] / size[:, 1] * budget.grid).astype(np.int64), 0, budget.grid - 1)
    row = np.clip((points[:, 1] / size[:, 0] * budget.grid).astype(np.int64), 0, budget.grid - 1)
    cell = (image * budget.grid + row) * budget.grid + col
    # Within a cell: longest track first, then the keypoint matched in most pairs.
    rank = _rank_within(cell, (-length, -degree))
    # Within an image: every cell's best, then every cell's second best, ...
    place = _rank_within(image, (rank, -length, -degree))
    picked = np.zeros(len(labels), bool)
    picked[track[place < budget.per_image]] = True
    masks = []
    for (i, _), m in zip(pair_images, pair_matches, strict=True):
        pair_track = labels[offsets[i] + m[:, 0]]
        keep = picked[pair_track]
        if budget.per_pair is not None and keep.sum() > budget.per_pair:
            pair_length = np.where(keep, track_lengths[np.searchsorted(track_ids, pair_track)], 0)
            keep[np.argsort(-pair_length, kind="stable")[budget.per_pair:]] = False
        masks.append(keep)
    kept_nodes = np.unique(np.concatenate([np.stack([offsets[i] + m[k, 0], offsets[j] + m[k, 1]])
                                           for (i, j), m, k in zip(pair_images, pair_matches, masks, strict=True)]
                                          + [np.zeros((2, 0), np.int64)], 1))
    report = BudgetReport(
        tracks=len(track_ids), picked_tracks=int(picked[track_ids].sum()),
        matches=int(sum(len(m) for m in pair_matches)), picked_matches=int(sum(k.sum() for k in masks)),
        max_observations_per_image=int(np.bincount(node_image[kept_nodes], minlength=len(counts)).max(initial=0)))
    return masks, report


def _rank_within(group: np.ndarray, keys: tuple[np.ndarray, ...]) -> np.ndarray:
    """Each element's 0-based rank inside its ``group``, ordered by ``keys`` (first key first)."""
    order = np.lexsort(tuple(reversed(keys)) + (group,))
    sorted_group = group[order]
    starts = np.flatnonzero(np.r_[True, sorted_group[1:] != sorted_group[:-1]])
    rank_sorted = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    rank = np.empty_like(rank_sorted)
    rank[order] = rank_sorted
    return rank


def write_budget_database(database: Path, output: Path, budget: MappingBudget) -> BudgetReport:
    """Copy ``database`` to ``output`` with only the picked tracks' verified matches.

    Cameras, images and keypoints are copied unchanged (image ids and keypoint indices are the
    same in both files, so a model mapped on the copy triangulates against the original). The
    raw matches are left out: mapping reads only the verified ones.

    Args:
        database: a verified COLMAP database.
        output: the copy to write (replaced if it exists).
        budget: how many observations each image contributes.

    Returns:
        Counts of what was kept.
    """
    output = Path(output)
    output.unlink(missing_ok=True)
    shutil.copyfile(database, output)
    with pycolmap.Database.open(str(output)) as db:
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        images = sorted(db.read_all_images(), key=lambda image: image.image_id)
        index_of = {image.image_id: index for index, image in enumerate(images)}
        keypoints = [db.read_keypoints(image.image_id)[:, :2] for image in images]
        sizes = [(cameras[image.camera_id].height, cameras[image.camera_id].width) for image in images]
        pair_ids, geometries = db.read_two_view_geometries()
        id_pairs = [pycolmap.pair_id_to_image_pair(pair_id) for pair_id in pair_ids]
        pair_images = np.array([[index_of[a], index_of[b]] for a, b in id_pairs], np.int64).reshape(-1, 2)
        matches = [np.asarray(g.inlier_matches, np.int64).reshape(-1, 2) for g in geometries]
        masks, report = pick_tracks(keypoints, sizes, pair_images, matches, budget)
        db.clear_matches()
        for (a, b), geometry, m, keep in zip(id_pairs, geometries, matches, masks, strict=True):
            geometry.inlier_matches = m[keep].astype(np.uint32)
            db.update_two_view_geometry(a, b, geometry)
    return report
