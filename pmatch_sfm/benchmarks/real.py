"""The ``real`` suite: two real pairs with ground truth.

* Middlebury motorcycle (disparity ground truth): matches, precision at 1/3/5 px, the share of
  matches near depth edges and the 3 px precision near and away from them;
* graf1 -> graf3 (homography ground truth): precision, and the corner error of an OpenCV RANSAC
  homography.

Dense methods also report the dense PCK over the pixels with ground truth and the share of
pixels above the sampling threshold.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..metrics import (
    corner_error,
    disparity_errors,
    distance_to_depth_edges,
    estimate_homography,
    homography_errors,
    precision_at,
    values_at_pixels,
)
from .data import graf_pair, motorcycle
from .methods import Method, timed_match

DEPTH_EDGE_BAND_PX = 16.0
"""Motorcycle matches closer than this (pixels) to a disparity jump of more than 2 px are reported
apart: PMatch's wrong matches lie mostly within this band (model card, depth-edge section)."""

Truth = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``(keypoints0, keypoints1) -> (errors, valid)``: the pixel error of each match where it is known."""


def dense_extras(method: Method, image0: np.ndarray, image1: np.ndarray, truth: Truth) -> dict[str, float]:
    """Dense PCK over the ground-truth pixels of image 0 and the share of confident pixels (dense methods only)."""
    if not hasattr(method, "dense"):
        return {}
    result = method.dense(image0, image1)
    source, target = result.pixels("0to1")
    source, target = source.reshape(-1, 2).numpy(), target[0].reshape(-1, 2).numpy()
    errors, valid = truth(source, target)
    certainty = result.certainty0to1[0].reshape(-1).numpy()
    threshold = getattr(method, "threshold", 0.05)
    return {f"dense_pck{k[1:]}": v for k, v in precision_at(errors[valid]).items()} | {
        "confident_share": float(100 * np.mean(certainty >= threshold))}


def precision_by_depth_edges(errors: np.ndarray, edge_distance: np.ndarray) -> dict[str, float]:
    """Share of matches within :data:`DEPTH_EDGE_BAND_PX` of a depth edge, the 3 px precision of those and of the rest.

    ``errors`` and ``edge_distance`` (to the nearest depth edge) are ``(N,)`` pixels.
    """
    near = edge_distance < DEPTH_EDGE_BAND_PX
    return {"near_depth_edges_%": float(100 * near.mean()) if near.size else float("nan"),
            "@3px_near_edges": precision_at(errors[near], (3.0,))["@3px"],
            "@3px_off_edges": precision_at(errors[~near], (3.0,))["@3px"]}


def suite_real(methods: dict[str, Method]) -> list[dict]:
    """One row per method and pair: the motorcycle's, then graf1 -> graf3's."""
    left, right, disparity = motorcycle()
    edge_distance = distance_to_depth_edges(disparity)
    image0, image1, homography = graf_pair()

    def stereo_truth(k0: np.ndarray, k1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return disparity_errors(disparity, k0, k1)

    def plane_truth(k0: np.ndarray, k1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return homography_errors(homography, k0, k1), np.ones(len(k0), bool)

    rows = []
    for name, method in methods.items():
        row = {"method": name, "pair": "motorcycle"}
        if (out := timed_match(method, left, right)) is not None:
            errors, valid = stereo_truth(out.keypoints0, out.keypoints1)
            row |= {"matches": int(valid.sum()), **precision_at(errors[valid]), "seconds": round(out.seconds, 2)}
            row |= precision_by_depth_edges(errors[valid], values_at_pixels(edge_distance, out.keypoints0[valid]))
            row |= dense_extras(method, left, right, stereo_truth)
        rows.append(row)
        row = {"method": name, "pair": "graf1-graf3"}
        if (out := timed_match(method, image0, image1)) is not None:
            estimate = estimate_homography(out.keypoints0, out.keypoints1)
            row |= {"matches": len(out.keypoints0),
                    **precision_at(homography_errors(homography, out.keypoints0, out.keypoints1)),
                    "corner_error_px": round(corner_error(homography, estimate, image0.shape[:2]), 3),
                    "seconds": round(out.seconds, 2)}
            row |= dense_extras(method, image0, image1, plane_truth)
        rows.append(row)
    return rows
