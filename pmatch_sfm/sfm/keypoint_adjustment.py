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


class _LinkOperator:
    """The links' residual map ``s -> s_j - J s_i`` and its transpose, on shifts stored as ``(2, K)``.

    Keypoint shifts are kept as two contiguous rows (x and y) and each link's ``J`` as four
    columns, so every product is a plain elementwise NumPy operation and every sum over links one
    ``bincount``: several times faster than stacked ``(M, 2, 2)`` products and scatters of
    ``(M, 2)`` rows.
    """

    def __init__(self, links: WarpLinks, size: int) -> None:
        self.source, self.target, self.size = links.source, links.target, size
        affine = links.affine.astype(np.float64)
        self.j00, self.j01 = np.ascontiguousarray(affine[:, 0, 0]), np.ascontiguousarray(affine[:, 0, 1])
        self.j10, self.j11 = np.ascontiguousarray(affine[:, 1, 0]), np.ascontiguousarray(affine[:, 1, 1])

    def apply_affine(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``J @ (x, y)`` of each link, for ``(M,)`` components."""
        return self.j00 * x + self.j01 * y, self.j10 * x + self.j11 * y

    def residuals(self, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(M,)`` x and y of ``s_j - J s_i`` for shifts ``(2, K)``."""
        jx, jy = self.apply_affine(shift[0][self.source], shift[1][self.source])
        return shift[0][self.target] - jx, shift[1][self.target] - jy

    def gather(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The transpose of :meth:`residuals`: ``(2, K)`` sums of link values ``(M,)`` per keypoint."""
        tx, ty = self.j00 * x + self.j10 * y, self.j01 * x + self.j11 * y  # J^T @ (x, y)
        return np.stack([np.bincount(self.target, weights=x, minlength=self.size)
                         - np.bincount(self.source, weights=tx, minlength=self.size),
                         np.bincount(self.target, weights=y, minlength=self.size)
                         - np.bincount(self.source, weights=ty, minlength=self.size)])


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
    operator = _LinkOperator(links, size)
    # Residual at zero shift: where the merged keypoints break each raw match.
    source_steps = centres[links.source] - links.source_points
    jx, jy = operator.apply_affine(source_steps[:, 0], source_steps[:, 1])
    target_steps = centres[links.target] - links.target_points
    offsets = np.stack([target_steps[:, 0] - jx, target_steps[:, 1] - jy])  # (2, M)
    match_weights = links.weights.astype(np.float64)
    support = (np.bincount(links.source, weights=match_weights, minlength=size)
               + np.bincount(links.target, weights=match_weights, minlength=size))
    prior = config.prior_weight * np.maximum(support, 1e-9)

    weights = match_weights
    shift = np.zeros((2, size))
    for round_ in range(config.rounds):
        if round_:
            rx, ry = operator.residuals(shift)
            residual = np.hypot(rx + offsets[0], ry + offsets[1])
            weights = match_weights * np.minimum(1.0, config.huber_px / np.maximum(residual, 1e-12))
        shift = _solve(operator, weights, offsets, prior, config.iterations)
    shift[:, np.hypot(shift[0], shift[1]) > config.max_shift] = 0.0
    return (centres + shift.T).astype(np.float32)


def _solve(operator: _LinkOperator, weights: np.ndarray, offsets: np.ndarray, prior: np.ndarray,
           iterations: int) -> np.ndarray:
    """Shifts ``(2, K)`` minimising ``sum w |s_j - J s_i + e|^2 + sum prior |s|^2`` (PCG).

    ``offsets`` are the ``(2, M)`` residuals ``e`` at zero shift, ``weights`` ``(M,)`` and
    ``prior`` ``(K,)``.
    """
    def normal(shift: np.ndarray) -> np.ndarray:
        rx, ry = operator.residuals(shift)
        return prior * shift + operator.gather(weights * rx, weights * ry)

    rhs = -operator.gather(weights * offsets[0], weights * offsets[1])
    # Block-Jacobi preconditioner: the 2 x 2 diagonal blocks of the normal matrix, inverted.
    # A link adds w I to its target's block and w J^T J to its source's.
    j00, j01, j10, j11 = operator.j00, operator.j01, operator.j10, operator.j11
    gram = [j00 * j00 + j10 * j10, j00 * j01 + j10 * j11, j01 * j01 + j11 * j11]  # J^T J: xx, xy, yy
    xx, xy, yy = (np.bincount(operator.source, weights=weights * g, minlength=operator.size) for g in gram)
    diagonal = prior + np.bincount(operator.target, weights=weights, minlength=operator.size)
    xx, yy = xx + diagonal, yy + diagonal
    determinant = xx * yy - xy * xy

    def precondition(residual: np.ndarray) -> np.ndarray:
        return np.stack([yy * residual[0] - xy * residual[1], xx * residual[1] - xy * residual[0]]) / determinant

    shift = np.zeros_like(rhs)
    residual = rhs.copy()
    tolerance = 1e-12 * float(np.sum(rhs * rhs))
    if tolerance == 0.0:  # every link already agrees (or has no weight): nothing moves
        return shift
    preconditioned = precondition(residual)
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
        preconditioned = precondition(residual)
        rho_next = float(np.sum(residual * preconditioned))
        direction = preconditioned + (rho_next / rho) * direction
        rho = rho_next
    return shift
