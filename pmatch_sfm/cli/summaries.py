"""The lines commands print about what they did."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..sfm.localize import QueryResult
from ..sfm.reconstruct import ReconstructionResult


def registration_line(result: ReconstructionResult) -> str:
    """How many images every model together registered, and in how many models (when more than one).

    Returns:
        E.g. ``6/6 images registered in 2 models (3 + 3; the largest is sparse/0)``.
    """
    line = f"{result.registered_images}/{result.images} images registered"
    if len(result.models) == 1:
        return line
    sizes = " + ".join(str(m.registered_images) for m in result.models)
    return f"{line} in {len(result.models)} models ({sizes}; the largest is sparse/0)"


def intrinsics_line(intrinsics: dict[str, Any]) -> str:
    """The summary line that says which intrinsics were given, refined and held fixed.

    Args:
        intrinsics: the ``intrinsics`` entry of ``summary.json``.

    Returns:
        One line, e.g. ``intrinsics: given, held fixed``.
    """
    origin = "given" if intrinsics["given"] else "initialised from EXIF or the image size"
    if not intrinsics["refined"]:
        return f"intrinsics: {origin}, held fixed"
    fixed = f", {', '.join(intrinsics['fixed'])} fixed" if intrinsics["fixed"] else ""
    return f"intrinsics: {origin}; refined: {', '.join(intrinsics['refined'])}{fixed}"


def reconstruction_lines(result: ReconstructionResult, output: Path) -> list[str]:
    """What ``reconstruct`` prints: the models, the pose errors (with a ground truth), intrinsics, times."""
    models = output / "sparse" / ("0" if len(result.models) == 1 else "")
    total = result.total
    lines = [f"{registration_line(result)}, {total.points} points, mean track length {total.mean_track_length:.2f}, "
             f"mean reprojection error {total.mean_reprojection_error:.2f} px -> {models}"]
    if result.ground_truth is not None:
        truth = result.ground_truth
        lines.append(f"  against the ground truth: median rotation error {truth['median_rotation_error_deg']:.3f} "
                     f"deg, pose AUC@5/10/20 {truth['auc@5']:.1f}/{truth['auc@10']:.1f}/{truth['auc@20']:.1f}")
    lines.append("  " + intrinsics_line(result.intrinsics))
    lines.append("  seconds per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in result.seconds.items()))
    lines.append(f"  summary: {output / 'summary.json'}")
    return lines


def localization_line(results: list[QueryResult], output: Path) -> str:
    """The summary line of ``localize``: how many queries have a pose, and how many had no known focal length.

    Args:
        results: one per query.
        output: the poses file written.

    Returns:
        One line, e.g. ``2/3 queries localized (1 with estimated intrinsics: no focal length given or in EXIF)
        -> out/poses.txt (log: out/poses.json)``.
    """
    localized = sum(r.qvec is not None for r in results)
    estimated = sum(r.intrinsics == "estimated" for r in results)
    note = f" ({estimated} with estimated intrinsics: no focal length given or in EXIF)" if estimated else ""
    return f"{localized}/{len(results)} queries localized{note} -> {output} (log: {output.with_suffix('.json')})"
