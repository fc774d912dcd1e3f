"""Pose files (``name qw qx qy qz tx ty tz``, world-to-camera) and the recall of poses against the truth."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

from ..metrics import camera_centre, rotation_angle_deg

RECALL_THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
"""(metres, degrees) pairs of the localization recall, as in the Aachen / Cambridge benchmarks."""


Pose = tuple[np.ndarray, np.ndarray]



class PoseRecord(Protocol):
    """A localized (``qvec`` and ``tvec`` set) or failed (``None``) query."""

    name: str
    qvec: list[float] | None
    tvec: list[float] | None


def write_poses(path: Path, results: Sequence[PoseRecord]) -> Path:
    """The localized queries as ``name qw qx qy qz tx ty tz`` lines (failed queries are left out)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [" ".join([r.name] + [f"{v:.9g}" for v in r.qvec + r.tvec]) for r in results if r.qvec is not None]
    path.write_text("".join(line + "\n" for line in lines))
    return path


def read_poses(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Name -> world-to-camera ``(R, t)`` of a poses file.

    Args:
        path: lines ``name qw qx qy qz tx ty tz``; a name may hold spaces (the last seven fields
            are the pose).

    Returns:
        The poses by query name.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming a line that is not a pose.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"poses file not found: {path}")
    poses = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        fields = line.strip().rsplit(maxsplit=7)
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != 8:
            raise ValueError(f"{path}:{number}: expected 'name qw qx qy qz tx ty tz'")
        w, x, y, z, *t = (float(v) for v in fields[1:])
        rotation = pycolmap.Rotation3d(np.array([x, y, z, w]) / np.linalg.norm([x, y, z, w])).matrix()
        poses[fields[0]] = (rotation, np.array(t))
    return poses


def parse_recall_thresholds(text: str) -> list[tuple[float, float]]:
    """Recall thresholds written as ``'metres,degrees metres,degrees ...'``.

    Args:
        text: the thresholds, e.g. ``"0.25,2 0.5,5 5,10"``.

    Returns:
        ``(metres, degrees)`` pairs, in order.

    Raises:
        ValueError: an item is not two comma-separated finite, non-negative numbers.
    """
    thresholds = []
    for item in text.split():
        try:
            metres, degrees = (float(v) for v in item.split(","))
            if not (0 <= metres < np.inf and 0 <= degrees < np.inf):  # also refuses NaN
                raise ValueError
        except ValueError:
            raise ValueError(f"recall thresholds are 'metres,degrees' items of finite, non-negative numbers, "
                             f"got {item!r}") from None
        thresholds.append((metres, degrees))
    if not thresholds:
        raise ValueError("no recall thresholds given; write them as 'metres,degrees ...', e.g. '0.25,2 5,10'")
    return thresholds


def recall_thresholds_spelling(thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS) -> str:
    """The text :func:`parse_recall_thresholds` reads back as ``thresholds``."""
    return " ".join(f"{metres:g},{degrees:g}" for metres, degrees in thresholds)


def evaluate_poses(estimated: dict[str, Pose], truth: dict[str, Pose],
                   thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS) -> dict[str, float]:
    """Recall (%) of queries within each (distance, degrees) threshold, and median errors.

    Queries of ``truth`` without an estimate count as failures (infinite error).
    """
    if not truth:
        raise ValueError("no ground-truth poses to evaluate against")
    position, angle = [], []
    for name, (r_true, t_true) in truth.items():
        if name not in estimated:
            position.append(np.inf)
            angle.append(np.inf)
            continue
        r, t = estimated[name]
        position.append(float(np.linalg.norm(camera_centre(r, t) - camera_centre(r_true, t_true))))
        angle.append(rotation_angle_deg(r @ r_true.T))
    position, angle = np.array(position), np.array(angle)
    out = {f"recall@{d:g}m,{a:g}deg": float(100 * np.mean((position <= d) & (angle <= a))) for d, a in thresholds}
    return out | {"median_position_error": float(np.median(position)),
                  "median_rotation_error_deg": float(np.median(angle)),
                  "queries": len(truth), "localized": int(np.isfinite(position).sum())}
