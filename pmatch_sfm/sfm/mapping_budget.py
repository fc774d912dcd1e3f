"""A mapping budget: a bounded, well-spread, strongest subset of a dense database's matches.

Dense matching gives every image tens of thousands of keypoints; incremental mapping re-runs
bundle adjustment over all their tracks at every registration, so its cost grows with the
matches, not with what the poses need. This module keeps at most ``per_image`` keypoints per
image and writes a copy of the database whose verified matches are only those between kept
keypoints. The mapper registers the images on that copy; every match is triangulated afterwards
with the poses fixed (:func:`pmatch_sfm.sfm.mapping.run_mapping`).

Keypoints are kept as tracks grown from seeds: the keypoints matched in the most pairs, taken
cell by cell over a grid of each image, each grown along its matches into a track of at most one
keypoint per image. So the images agree on what they keep and the mapper gets multi-view tracks
to register new images with, which picking each image's strongest keypoints on its own does not
give. Connected components of the matches are no tracks here: dense matches chain them into
components that span every image.
"""

from __future__ import annotations

import shutil
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap


@dataclass(frozen=True)
class MappingBudget:
    """How much of the matches the mapper sees.

    Attributes:
        per_image: the most keypoints an image keeps (so the mapper's problem grows with the
            number of images, not with the matches).
        grid: the image is split into ``grid x grid`` cells; each cell gives its best seed
            before any cell gives its second, so the kept keypoints cover the whole image.
        per_pair: at most this many matches per pair, those whose keypoints are matched in the
            most pairs (``None``: no cap beyond ``per_image``).
    """

    per_image: int = 500
    grid: int = 8
    per_pair: int | None = None

    @classmethod
    def parse(cls, text: str) -> MappingBudget:
        """The budget of a spelling: the keypoints per image (e.g. ``500``)."""
        try:
            return cls(per_image=int(text))
        except ValueError:
            raise ValueError(f"expected a positive number of keypoints per image or 'off', got {text!r}") from None

    def spelling(self) -> str:
        """The spelling that :meth:`parse` reads back (the keypoints per image)."""
        return str(self.per_image)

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
        keypoints: keypoints of the full database with at least one verified match.
        picked_keypoints: those the mapper sees.
        matches: verified inlier matches of the full database.
        picked_matches: those the mapper sees.
        max_observations_per_image: the most picked keypoints in one image.
    """

    keypoints: int
    picked_keypoints: int
    matches: int
    picked_matches: int
    max_observations_per_image: int


def pick_matches(keypoints: list[np.ndarray], sizes: list[tuple[int, int]], pair_images: np.ndarray,
                 pair_matches: list[np.ndarray], budget: MappingBudget) -> tuple[list[np.ndarray], BudgetReport]:
    """The matches of each pair the mapper keeps: those between kept keypoints (module docstring).

    Args:
        keypoints: per image ``(K_i, 2)`` keypoints, pixels (x, y).
        sizes: per image ``(height, width)``.
        pair_images: ``(P, 2)`` indices into ``keypoints`` of each pair's two images.
        pair_matches: per pair ``(M_p, 2)`` keypoint indices into its two images.
        budget: how many keypoints each image keeps.

    Returns:
        Per pair, a ``(M_p,)`` boolean mask of the matches the mapper keeps; and the counts.
    """
    counts = [len(k) for k in keypoints]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    node_image = np.repeat(np.arange(len(keypoints)), counts)
    edges = np.concatenate([np.stack([offsets[i] + m[:, 0], offsets[j] + m[:, 1]], 1)
                            for (i, j), m in zip(pair_images, pair_matches, strict=True)]
                           + [np.zeros((0, 2), np.int64)]).astype(np.int64)
    degree = np.bincount(edges.ravel(), minlength=int(offsets[-1]))
    nodes = np.flatnonzero(degree)
    image = node_image[nodes]
    points = np.concatenate(keypoints)[nodes] if len(nodes) else np.zeros((0, 2))
    size = np.array(sizes, np.float64).reshape(-1, 2)[image]
    col = np.clip((points[:, 0] / size[:, 1] * budget.grid).astype(np.int64), 0, budget.grid - 1)
    row = np.clip((points[:, 1] / size[:, 0] * budget.grid).astype(np.int64), 0, budget.grid - 1)
    cell = (image * budget.grid + row) * budget.grid + col
    # Within a cell: the keypoint matched in most pairs first; then every cell's best, every
    # cell's second best, ... Seeds are taken in that order across all images.
    place = _rank_within(image, (_rank_within(cell, (-degree[nodes],)), -degree[nodes]))
    kept = _grow_from_seeds(nodes[np.lexsort((-degree[nodes], place))], edges, node_image, len(keypoints),
                            budget.per_image)
    masks = []
    for (i, j), m in zip(pair_images, pair_matches, strict=True):
        ends = offsets[i] + m[:, 0], offsets[j] + m[:, 1]
        keep = kept[ends[0]] & kept[ends[1]]
        if budget.per_pair is not None and keep.sum() > budget.per_pair:
            strength = np.where(keep, degree[ends[0]] + degree[ends[1]], -1)
            keep[np.argsort(-strength, kind="stable")[budget.per_pair:]] = False
        masks.append(keep)
    used = np.unique(np.concatenate([np.concatenate([offsets[i] + m[k, 0], offsets[j] + m[k, 1]])
                                     for (i, j), m, k in zip(pair_images, pair_matches, masks, strict=True)]
                                    + [np.zeros(0, np.int64)]))
    report = BudgetReport(
        keypoints=len(nodes), picked_keypoints=len(used),
        matches=int(sum(len(m) for m in pair_matches)), picked_matches=int(sum(k.sum() for k in masks)),
        max_observations_per_image=int(np.bincount(node_image[used], minlength=len(counts)).max(initial=0)))
    return masks, report


def _grow_from_seeds(seeds: np.ndarray, edges: np.ndarray, node_image: np.ndarray, num_images: int,
                     per_image: int) -> np.ndarray:
    """Grow a track from each seed, in seed order, through images that still have room.

    A track is grown breadth-first along the matches and takes at most one keypoint per image
    (so it cannot chain across a whole component); a keypoint already in a track, or in an image
    without room, is not taken. Tracks of a single keypoint are dropped. So no image keeps more
    than ``per_image`` keypoints, and every kept keypoint is matched to a kept one.

    Returns:
        ``(num_nodes,)`` bool: the kept nodes.
    """
    both = np.concatenate([edges, edges[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    starts = np.searchsorted(both[:, 0], np.arange(len(node_image) + 1)).tolist()
    partners, image_of = both[:, 1], node_image.tolist()
    kept = np.zeros(len(node_image), bool)
    room = [per_image] * num_images
    images_with_room = num_images
    for seed in seeds.tolist():
        if images_with_room == 0:
            break
        if kept[seed] or room[image_of[seed]] == 0:
            continue
        members, images, frontier = [seed], {image_of[seed]}, deque([seed])
        while frontier:
            node = frontier.popleft()
            for partner in partners[starts[node]:starts[node + 1]].tolist():
                image = image_of[partner]
                if image not in images and room[image] > 0 and not kept[partner]:
                    images.add(image)
                    members.append(partner)
                    frontier.append(partner)
        if len(members) < 2:
            continue
        kept[members] = True
        for image in images:
            room[image] -= 1
            images_with_room -= room[image] == 0
    return kept


def _rank_within(group: np.ndarray, keys: tuple[np.ndarray, ...]) -> np.ndarray:
    """Each element's 0-based rank inside its ``group``, ordered by ``keys`` (first key first)."""
    order = np.lexsort(tuple(reversed(keys)) + (group,))
    sorted_group = group[order]
    starts = np.flatnonzero(np.r_[True, sorted_group[1:] != sorted_group[:-1]])
    rank_sorted = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    rank = np.empty_like(rank_sorted)
    rank[order] = rank_sorted
    return rank


def copy_verified_matches(database: Path, output: Path) -> None:
    """Copy ``database`` to ``output`` (replaced if it exists) without its raw matches.

    Mapping and triangulation read only the verified two-view geometries; the raw matches of a
    dense database are about as many and only cost loading time.
    """
    output = Path(output)
    output.unlink(missing_ok=True)
    shutil.copyfile(database, output)
    with pycolmap.Database.open(str(output)) as db:
        db.clear_matches()


def write_budget_database(database: Path, output: Path, budget: MappingBudget) -> BudgetReport:
    """Copy ``database`` to ``output`` with only the picked verified matches (:func:`pick_matches`).

    Cameras, images and keypoints are copied unchanged (image ids and keypoint indices are the
    same in both files, so a model mapped on the copy triangulates against the original). The
    raw matches are left out: mapping reads only the verified ones.

    Args:
        database: a verified COLMAP database.
        output: the copy to write (replaced if it exists).
        budget: how many keypoints each image keeps.

    Returns:
        Counts of what was kept.
    """
    copy_verified_matches(database, output)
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
        masks, report = pick_matches(keypoints, sizes, pair_images, matches, budget)
        for (a, b), geometry, m, keep in zip(id_pairs, geometries, matches, masks, strict=True):
            geometry.inlier_matches = m[keep].astype(np.uint32)
            db.update_two_view_geometry(a, b, geometry)
    return report
