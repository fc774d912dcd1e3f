"""What a benchmark run compares, and on which suites: :class:`BenchmarkConfig`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .method_names import check_method_name

SUITES = ("real", "homography", "pose", "sfm", "speed")
"""The standard suites, in the order a run takes them (see :mod:`pmatch_sfm.benchmarks`)."""
DEFAULT_METHODS = ("pmatch", "sift", "aliked-lightglue", "disk-lightglue", "xfeat-lighterglue")
DEFAULT_OUTPUT = Path("benchmark_results")
"""Where a run writes ``benchmark.json`` and ``benchmark.md`` unless told otherwise."""


@dataclass(frozen=True)
class BenchmarkConfig:
    """Everything ``benchmark`` runs with.

    Attributes:
        suites: the suites to run, in the order given: any of real, homography, pose, sfm, speed.
        methods: the methods compared, every one on the same data: pmatch (the shipped weights),
            pmatch:<weights or checkpoint>, either with -propagation:, -subpixel:, -selection:
            suffixes, sift, aliked-lightglue, disk-lightglue, xfeat-lighterglue.
        quick: fewer pairs and scenes (every suite of every method in under 10 minutes).
        pose_pairs: pose suite: rendered pairs (the first ones of any count are the same).
        photos: homography suite: a folder of photos (e.g. HPatches images) instead of the
            benchmark photos.
        megadepth: also run MegaDepth pose: the dataset root and scene-info files (e.g. LoFTR's
            megadepth_test_1500_scene_info/*.npz).
        scannet: also run ScanNet pose: the root, a LoFTR index .npz (e.g.
            scannet_test_1500/test.npz) and the intrinsics .npz.
        adjust_keypoints: sfm suite: the merging's keypoint adjustment (as reconstruct's).
        threads: torch threads for every method.
    """

    suites: tuple[str, ...] = SUITES
    methods: tuple[str, ...] = DEFAULT_METHODS
    quick: bool = False
    pose_pairs: int = 40
    photos: str | None = None
    megadepth: tuple[str, ...] | None = None
    scannet: tuple[str, str, str] | None = None
    adjust_keypoints: bool = True
    threads: int = 2

    def __post_init__(self) -> None:
        unknown = [suite for suite in self.suites if suite not in SUITES]
        if unknown:
            raise ValueError(f"unknown suite(s) {', '.join(map(repr, unknown))}; the suites are {', '.join(SUITES)}")
        for name in self.methods:
            check_method_name(name)
        for field, values in (("suites", self.suites), ("methods", self.methods)):
            if len(set(values)) < len(values):
                raise ValueError(f"{field} names one twice: {' '.join(values)}")
        if not self.methods:
            raise ValueError("methods: give at least one method")
        if not (self.suites or self.megadepth or self.scannet):
            raise ValueError("nothing to run: give a suite, megadepth or scannet")
        if self.pose_pairs < 1:
            raise ValueError(f"pose_pairs must be at least 1, got {self.pose_pairs}")
        if self.threads < 1:
            raise ValueError(f"threads must be at least 1, got {self.threads}")
        if self.megadepth is not None and len(self.megadepth) < 2:
            raise ValueError("megadepth takes a dataset root and at least one scene-info file")
        if self.scannet is not None and len(self.scannet) != 3:
            raise ValueError("scannet takes a root, an index .npz and an intrinsics .npz")
