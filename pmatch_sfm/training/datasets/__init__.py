"""Readers for real datasets: MegaDepth and ScanNet (LoFTR/DKM layouts) and a user's COLMAP model.

Every reader returns training pairs in the layout of the synthetic data engine (``image0``,
``image1``, ``warp0to1``, ``warp1to0``, ``valid0``, ``valid1``, ``plane0``, ``plane1``) at one
fixed ``size``: images are scaled to cover it and centre-cropped (never stretched) and the
intrinsics follow. Dense ground truth comes from depth maps (a pixel is valid when its depth,
moved into the other view, agrees with the depth there within 5%), computed at the pixel centres
of every model stride (keys with an ``@{s}`` suffix) so that no coarse warp is interpolated across
a depth edge. Real data carries no plane labels: plane ids come from the depth-based co-planarity
rule of the supplement (:func:`coplanarity.plane_segments`), for the homography loss.

Conventions: ``T_0to1`` maps view-0 camera coordinates to view-1's (4x4); pixel coordinates have
the top-left pixel centre at (0.5, 0.5).
"""

from __future__ import annotations

from pathlib import Path

from torch.utils.data import Dataset

from .colmap import ColmapPairs, read_colmap_array, write_colmap_array
from .depth_pairs import View, camera_points, cover_and_crop, depth_at_cell_centres, pair_sample, warp_from_depth
from .image_pairs import ImagePairList
from .megadepth import MegaDepthPairs, megadepth_pose_pairs
from .scannet import ScanNetPairs, scannet_pose_pairs

__all__ = ["DATASET_SPECS", "ColmapPairs", "ImagePairList", "MegaDepthPairs", "ScanNetPairs", "View",
           "camera_points", "cover_and_crop", "depth_at_cell_centres", "megadepth_pose_pairs", "open_dataset",
           "pair_sample", "read_colmap_array", "scannet_pose_pairs", "warp_from_depth", "write_colmap_array"]


DATASET_SPECS = ("megadepth:ROOT:INFO[,INFO...]", "scannet:ROOT:INDEX:INTRINSICS", "colmap:MODEL:IMAGES[:DEPTHS]",
                 "pairs:PAIRS_TXT:IMAGES")


def open_dataset(spec: str, size: tuple[int, int]) -> Dataset:
    """A real dataset from a spec string, one of :data:`DATASET_SPECS`."""
    kind, _, rest = spec.partition(":")
    parts = rest.split(":") if rest else []
    try:
        if kind == "megadepth" and len(parts) == 2:
            return MegaDepthPairs(Path(parts[0]), [Path(p) for p in parts[1].split(",")], size)
        if kind == "scannet" and len(parts) == 3:
            return ScanNetPairs(Path(parts[0]), Path(parts[1]), Path(parts[2]), size)
        if kind == "colmap" and len(parts) in (2, 3):
            return ColmapPairs(Path(parts[0]), Path(parts[1]), size, Path(parts[2]) if len(parts) == 3 else None)
        if kind == "pairs" and len(parts) == 2:
            return ImagePairList(Path(parts[0]), Path(parts[1]), size)
    except IndexError as error:  # pragma: no cover - defensive
        raise ValueError(f"bad dataset spec {spec!r}") from error
    raise ValueError(f"bad dataset spec {spec!r}; use one of {list(DATASET_SPECS)}")
