"""Moving merged keypoints so that every pair's matches agree with that pair's dense warp.

Merging (:mod:`.tracks`) puts each keypoint at the average of the observations that fall into
its cell, which come from different pairs and are different surface points: the keypoints of a
match are then up to a cell apart from a true correspondence (a mean reprojection error near
0.9 px with 2 px cells, against 0.2-0.3 px for SIFT). A dense matcher knows more than the match
itself: the local affine map ``J`` of its warp (how a small step from ``a`` in image A moves its
match ``b`` in image B). Each raw match ``m`` of pair (A, B), merged into keypoints ``i`` of A and
``j`` of B, therefore says that

    k_j - b_m = J_m (k_i - a_m)

and the keypoints ``k`` are found by weighted least squares over all raw matches at once, plus a
weak prior ``prior_weight * support * |k - c|^2`` towards the merged position ``c``, where
``support`` is the total weight of the keypoint's matches (a point can slide along the surface
without breaking any match: the prior picks the nearest such point). The matches are
down-weighted by their residual (Huber, ``huber_px``) over a few rounds so that wrong matches do
not pull keypoints. A keypoint that would move more than ``max_shift`` pixels stays where merging
put it; this is decided after the joint solve, so its partners keep the shifts they got.

The normal equations are sparse and positive definite; they are solved by conjugate gradients
with a 2 x 2 block-Jacobi preconditioner, matrix-free, in NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AdjustmentConfig:
    """Parameters of :func:`adjust_keypoints`.

    Attributes:
        prior_weight: weight of the pull towards the merged position, relative to the matches of
            the keypoint (small: the matches decide wherever they constrain the position).
        huber_px: residual beyond which a match's weight falls as ``huber_px / residual``.
        rounds: reweighting rounds (1: plain least squares).
        iterations: conjugate-gradient iterations per round.
        max_shift: keypoints that would move farther than this (pixels) stay put.
    """

    prior_weight: float = 0.01
    huber_px: float = 0.5
    rounds: int = 3
    iterations: int = 50
    max_shift: float = 2.0

    def __post_init__(self) -> None:
        for name in ("prior_weight", "huber_px", "max_shift"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AdjustmentConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("rounds", "iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"AdjustmentConfig.{name} must be at least 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class WarpLinks:
    """Raw matches between merged keypoints, with their local warps (``M`` links in all).

    Indices are into the stacked keypoints of all images.

    Attributes:
        source: ``(M,)`` keypoint of the match's first image.
        target: ``(M,)`` keypoint of its second image.
        source_points, target_points: ``(M, 2)`` the raw match positions ``a`` and ``b``.
        affine: ``(M, 2, 2)`` local affine map of the warp first -> second image at ``a``.
        weights: ``(M,)`` positive match weights.
    """

    source: np.ndarray
    target: np.ndarray
    source_points: np.ndarray
    target_points: np.ndarray
    affine: np.ndarray
    weights: np.ndarray


def _scatter(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """``(size, D)`` sums of the rows of ``values (M, D)`` by ``index (M,)``."""
    return np.stack([np.bincount(index, weights=values[:, d], minlength=size)
                     for d in range(values.shape[1])], axis=1)


def _apply_affine(affine: np.ndarray, vectors: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``J @ v`` (or ``J^T @ v``) for stacks ``(M, 2, 2)`` and ``(M, 2)``."""
    return np.einsum("mba,mb->ma" if transpose else "mab,mb->ma", affine, vectors)


def _link_residuals(shift: np.ndarray, links: WarpLinks, offsets: np.ndarray) -> np.ndarray:
    """``(M, 2)`` residuals ``(s_j - J s_i) + e`` of the links for keypoint shifts ``(K, 2)``."""
    return shift[links.target] - _apply_affine(links.affine, shift[links.source]) + offsets


def adjust_keypoints(keypoints: np.ndarray, links: WarpLinks,
                     config: AdjustmentConfig = AdjustmentConfig()) -> np.ndarray:
    """Keypoints ``(K, 2)`` moved to agree with the local warps of their links (module docstring).

    Args:
        keypoints: ``(K, 2)`` merged positions (pixels; any convention, used as given).
        links: raw matches between them, with indices into ``keypoints``.
        config: see :class:`AdjustmentConfig`.

    Returns:
        ``(K, 2)`` float32 adjusted positions; keypoints without links are unchanged.
    """
    size = len(keypoints)
    if len(links.weights) == 0:
        return keypoints.astype(np.float32)
    centres = keypoints.astype(np.float64)
    affine = links.affine.astype(np.float64)
    # Residual at zero shift: where the merged keypoints break each raw match.
    offsets = ((centres[links.target] - links.target_points)
               - _apply_affine(affine, centres[links.source] - links.source_points))
    links = WarpLinks(links.source, links.target, links.source_points, links.target_points, affine,
                      links.weights.astype(np.float64))
    support = (np.bincount(links.source, weights=links.weights, minlength=size)
               + np.bincount(links.target, weights=links.weights, minlength=size))
    prior = config.prior_weight * np.maximum(support, 1e-9)

    weights = links.weights
    shift = np.zeros((size, 2))
    for round_ in range(config.rounds):
        if round_:
            residual = np.linalg.norm(_link_residuals(shift, links, offsets), axis=1)
            weights = links.weights * np.minimum(1.0, config.huber_px / np.maximum(residual, 1e-12))
        shift = _solve(links, weights, offsets, prior, size, config.iterations)
    shift[np.linalg.norm(shift, axis=1) > config.max_shift] = 0.0
    return (centres + shift).astype(np.float32)


def _solve(links: WarpLinks, weights: np.ndarray, offsets: np.ndarray, prior: np.ndarray, size: int,
           iterations: int) -> np.ndarray:
    """Shifts ``(K, 2)`` minimising ``sum w |s_j - J s_i + e|^2 + sum prior |s|^2`` (PCG)."""
    def normal(shift: np.ndarray) -> np.ndarray:
        weighted = weights[:, None] * (shift[links.target] - _apply_affine(links.affine, shift[links.source]))
        return (prior[:, None] * shift + _scatter(links.target, weighted, size)
                - _scatter(links.source, _apply_affine(links.affine, weighted, transpose=True), size))

    weighted_offsets = weights[:, None] * offsets
    rhs = (_scatter(links.source, _apply_affine(links.affine, weighted_offsets, transpose=True), size)
           - _scatter(links.target, weighted_offsets, size))
    # Block-Jacobi preconditioner: the 2 x 2 diagonal blocks of the normal matrix, inverted.
    gram = np.einsum("mba,mbc->mac", links.affine, links.affine) * weights[:, None, None]
    blocks = (_scatter(links.source, gram.reshape(-1, 4), size).reshape(-1, 2, 2)
              + (prior + np.bincount(links.target, weights=weights, minlength=size))[:, None, None] * np.eye(2))
    inverse = np.linalg.inv(blocks)

    shift = np.zeros((size, 2))
    residual = rhs.copy()
    tolerance = 1e-12 * float(np.sum(rhs * rhs))
    if tolerance == 0.0:  # every link already agrees (or has no weight): nothing moves
        return shift
    preconditioned = np.einsum("kab,kb->ka", inverse, residual)
    direction = preconditioned.copy()
    rho = float(np.sum(residual * preconditioned))
    for _ in range(iterations):
        image = normal(direction)
        curvature = float(np.sum(direction * image))
        if curvature <= 0.0:
            break
        step = rho / curvature
        shift += step * direction
        residual -= step * image
        if float(np.sum(residual * residual)) < tolerance:
            break
        preconditioned = np.einsum("kab,kb->ka", inverse, residual)
        rho_next = float(np.sum(residual * preconditioned))
        direction = preconditioned + (rho_next / rho) * direction
        rho = rho_next
    return shift
