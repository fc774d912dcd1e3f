"""The run's summary (``summary.json``) and pictures, once the models are mapped."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import pycolmap

from ... import visualize
from ...configuration import to_dict
from ...matching.screening import dropped_reasons
from ...matching.types import Pair
from ...strict_json import write_json
from ..evaluate import pose_errors
from ..image_set import ImageSet
from ..mapping import INTRINSICS, read_budget_report, read_model
from ..pictures import top_view_picture, track_length_picture
from .config import ReconstructConfig
from .stages import read_screening


@dataclass(frozen=True)
class ModelStats:
    """Size and quality of one sparse model, or of every model of a run together.

    Attributes:
        registered_images: images with a pose.
        points: 3-D points.
        mean_track_length: observations per point.
        mean_reprojection_error: pixels, over every observation.
        observations: 2-D observations of the points.
    """

    registered_images: int
    points: int
    mean_track_length: float
    mean_reprojection_error: float
    observations: int

    @classmethod
    def of(cls, model: pycolmap.Reconstruction) -> ModelStats:
        """The statistics of one model (rounded as ``summary.json`` holds them)."""
        return cls(model.num_reg_images(), model.num_points3D(), round(float(model.compute_mean_track_length()), 3),
                   round(float(model.compute_mean_reprojection_error()), 4), model.compute_num_observations())

    @classmethod
    def combined(cls, per_model: Sequence[ModelStats]) -> ModelStats:
        """The statistics of every model together (each image is registered in at most one).

        Registered images, points and observations are summed; the mean track length and
        reprojection error are taken over all the models' observations.
        """
        points, observations = sum(s.points for s in per_model), sum(s.observations for s in per_model)
        error = sum(s.mean_reprojection_error * s.observations for s in per_model)
        return cls(sum(s.registered_images for s in per_model), points,
                   round(observations / points, 3) if points else 0.0,
                   round(error / observations, 4) if observations else 0.0, observations)


@dataclass(frozen=True)
class ReconstructionResult:
    """What :func:`~pmatch_sfm.sfm.reconstruct.reconstruct` made; :meth:`to_dict` is ``summary.json``.

    Attributes:
        matcher: ``pmatch`` or ``sift``.
        image_root: the image folder (absolute).
        images: usable images.
        skipped_images: name -> why it was left out.
        pairs: pairs matched.
        verified_pairs: pairs with enough verified inliers for mapping.
        total: the statistics of every model together.
        models: those of each model, largest (``sparse/0``) first.
        unregistered: images in no model.
        intrinsics: ``given`` (bool), ``refined`` and ``fixed`` (groups of intrinsics); see
            :func:`intrinsics_summary`.
        config: the run's settings as plain data.
        image_digests: name -> content hash of each image.
        seconds: wall time per stage (0 for a stage done earlier).
        screening: candidate pairs and why pairs were dropped, when screening ran.
        mapping_budget: what the mapper saw, with a budget (:class:`~pmatch_sfm.sfm.mapping_budget.BudgetReport`).
        ground_truth: pose errors against the ground-truth model, when one was given.
        pictures: the pictures written.
    """

    matcher: str
    image_root: str
    images: int
    skipped_images: dict[str, str]
    pairs: int
    verified_pairs: int
    total: ModelStats
    models: tuple[ModelStats, ...]
    unregistered: list[str]
    intrinsics: dict[str, Any]
    config: dict[str, Any]
    image_digests: dict[str, str]
    seconds: dict[str, float]
    screening: dict[str, Any] | None = None
    mapping_budget: dict[str, Any] | None = None
    ground_truth: dict[str, Any] | None = None
    pictures: list[str] = field(default_factory=list)

    @property
    def registered_images(self) -> int:
        """Images registered in any model."""
        return self.total.registered_images

    def to_dict(self) -> dict[str, Any]:
        """The ``summary.json`` content: the totals at the top level, absent entries left out."""
        summary: dict[str, Any] = {
            "matcher": self.matcher, "image_root": self.image_root, "images": self.images,
            "skipped_images": self.skipped_images, "pairs": self.pairs, "verified_pairs": self.verified_pairs,
            **asdict(self.total), "models": [asdict(m) for m in self.models], "unregistered": self.unregistered,
            "intrinsics": self.intrinsics, "config": self.config, "image_digests": self.image_digests}
        for name in ("screening", "mapping_budget", "ground_truth"):
            if getattr(self, name) is not None:
                summary[name] = getattr(self, name)
        if self.pictures:
            summary["pictures"] = self.pictures
        summary["seconds"] = self.seconds
        return summary


@dataclass(frozen=True)
class MatchedShard:
    """What a ``torchrun`` rank other than 0 returns: its part ends with its shard of the matches."""

    rank: int
    path: Path


def intrinsics_summary(config: ReconstructConfig) -> dict[str, Any]:
    """What the adjustments did to the intrinsics, for ``summary.json``.

    Args:
        config: the run's settings.

    Returns:
        ``given``: whether the intrinsics were given (``--camera-params``), else they were
        initialised from EXIF or the image size; ``refined`` and ``fixed``: the groups of
        :data:`~pmatch_sfm.sfm.mapping.INTRINSICS` the adjustments changed and kept.
    """
    given = bool(config.camera.params)
    refined = config.mapping.refined_intrinsics(known=given)
    return {"given": given, "refined": list(refined), "fixed": [g for g in INTRINSICS if g not in refined]}


def write_report(output: Path, images: ImageSet, pairs: Sequence[Pair], verified: int,
                 models: list[pycolmap.Reconstruction], seconds: dict[str, float], config: ReconstructConfig,
                 ground_truth: Path | None) -> ReconstructionResult:
    """Write ``summary.json`` and the pictures of the largest model; returns the result."""
    start = time.perf_counter()
    best, per_model = models[0], tuple(ModelStats.of(m) for m in models)
    screening = read_screening(output)
    budget = read_budget_report(output / "sparse")
    pictures = []
    if best.num_reg_images():
        busiest = max(best.reg_image_ids(), key=lambda i: best.image(i).num_points3D)
        folder = output / "pictures"
        pictures = [
            str(visualize.save_rgb(folder / "track_lengths.jpg", track_length_picture(best, images.root, busiest))),
            str(visualize.save_rgb(folder / "top_view.jpg", top_view_picture(best))),
        ]
    seconds["report"] = round(time.perf_counter() - start, 3)
    result = ReconstructionResult(
        matcher=config.matcher, image_root=str(images.root.resolve()), images=len(images.names),
        skipped_images=images.skipped, pairs=len(pairs), verified_pairs=verified,
        total=ModelStats.combined(per_model), models=per_model,
        unregistered=sorted(set(images.names) - {m.image(i).name for m in models for i in m.reg_image_ids()}),
        intrinsics=intrinsics_summary(config), config=to_dict(config), image_digests=images.digests,
        seconds=seconds,
        screening={"candidate_pairs": len(screening), "dropped": dropped_reasons(r for _, r in screening)}
        if screening else None,
        mapping_budget=asdict(budget) if budget is not None else None,
        ground_truth=pose_errors(best, read_model(ground_truth)).summary() if ground_truth is not None else None,
        pictures=pictures)
    write_json(output / "summary.json", result.to_dict(), default=str)
    return result
