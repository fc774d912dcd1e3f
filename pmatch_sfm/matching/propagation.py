"""Sampled matches take the dense warp of a neighbouring pixel when its patch fits better.

Not in the paper. Near depth edges the dense warp of the shipped weights bleeds across the edge:
pixels of the background next to a foreground object take the foreground's motion, in both
directions alike, so the forward-backward check keeps them. The right motion is usually that of
a pixel a few pixels away, on the same side of the edge. As in PatchMatch's propagation step,
every sampled match is compared with the candidates its neighbours propose:

* the neighbours lie on rings around the match's image-0 point (``distances`` x
  ``directions``);
* a neighbour's candidate is its own match carried back to the image-0 point by the local
  affine map of the warp at the neighbour, so the candidate follows the neighbour's surface
  (zoom, rotation and foreshortening included);
* each candidate is scored by the zero-mean normalised correlation of the image-0 patch with the
  image-1 patch warped by that same affine map; the best candidate replaces the match when it
  correlates ``margin`` better, and at least ``min_correlation``;
* optionally (``finalists``), to save time, all candidates are first scored on a sparse patch
  (every ``screening_step``-th pixel) and only each match's ``finalists`` best on the whole
  patch; off by default, because it cost pose accuracy where it was measured
  (``docs/benchmarks.md``).

A patch centred on one side of an edge is mostly that side, so the motion of that side fits it
best. Texture-less patches correlate with nothing, so they keep the network's match.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..configuration import colon_fields
from ..model.result import MatchResult, SparseMatches
from .patches import (
    check_matched_images,
    patch_correlation,
    row_chunks,
    sample_at_pixels,
    smoothed_grey,
    square_offsets,
    templates_at,
)
from .subpixel import affine_maps, warp_and_jacobian

SAME_SURFACE_PX = 1.0
"""Candidates closer than this to the match they would replace are not scored."""

CORRELATION_ROUNDING = 1e-4
"""Float32 rounding allowed above the highest patch correlation, ``(P - 1) / P`` (identical patches
exceed it by at most 5e-7)."""

NEIGHBOURS_AT_ONCE = 2**20
"""Neighbour points whose warps are looked up in one call (40 rings of 10,000 matches: one call)."""


@dataclass(frozen=True)
class PropagationConfig:
    """Parameters of :func:`propagate_matches` (pixels of the images given to it).

    Attributes:
        distances: radii of the rings of neighbours around each image-0 point.
        directions: neighbours per ring, evenly spread in angle.
        radius: half side of the compared patches (``2 * radius + 1`` pixels a side).
        sigma: standard deviation of the Gaussian that smooths both images first; 0 for none.
        margin: correlation, in ``[0, 2)``, by which a candidate must beat the match it replaces.
        min_correlation: a candidate must correlate at least this much, in ``[-1, 1)``: where the
            views differ too much in illumination, blur or scale for patches to compare, the
            network's match stays.
        jacobian_span: half width, in cells of the dense grid, of the central differences that
            give the local affine maps.
        finalists: candidates per match scored on the whole patch, the best of a first score on
            a sparse patch (``None``, the default: every candidate is scored on the whole patch).
        screening_step: spacing, in pixels, of the sparse patch's points (2: 36 of the 121
            points of the default patch).
    """

    distances: tuple[float, ...] = (4.0, 8.0, 12.0, 16.0, 24.0)
    directions: int = 8
    radius: int = 5
    sigma: float = 0.7
    margin: float = 0.05
    min_correlation: float = 0.8
    jacobian_span: int = 2
    finalists: int | None = None
    screening_step: int = 2

    @classmethod
    def parse(cls, text: str) -> PropagationConfig:
        """The config of a spelling ``DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]]``.

        ``DISTANCES`` is a comma-separated list of ring radii in pixels, ``MARGIN`` and
        ``MIN_CORRELATION`` patch correlations, ``FINALISTS`` a count or ``all`` (e.g.
        ``4,8,12,16,24:0.05:0.8:2``); the other fields keep their defaults.
        """
        def build(fields: list[str]) -> PropagationConfig:
            options: dict = {"distances": tuple(float(d) for d in fields[0].split(","))}
            for name, value in zip(("margin", "min_correlation"), fields[1:3], strict=False):
                options[name] = float(value)
            if len(fields) == 4:
                options["finalists"] = None if fields[3] == "all" else int(fields[3])
            return cls(**options)
        return colon_fields(text, 4, build, "DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]] (e.g. 4,8,12:0.05:0.8:2)")

    def spelling(self) -> str:
        """The spelling that :meth:`parse` reads back into the parameters it sets."""
        spelling = ",".join(f"{d:g}" for d in self.distances) + f":{self.margin:g}:{self.min_correlation:g}"
        if self.finalists != PropagationConfig.finalists:
            spelling += f":{'all' if self.finalists is None else self.finalists}"
        return spelling

    def __post_init__(self) -> None:
        if not self.distances or not all(d > 0 for d in self.distances):
            raise ValueError(f"distances must be one or more positive radii, got {self.distances}")
        if self.directions < 1:
            raise ValueError(f"directions must be at least 1, got {self.directions}")
        if self.radius < 1:
            raise ValueError(f"radius must be at least 1 pixel, got {self.radius}")
        if self.sigma < 0:
            raise ValueError(f"sigma must be 0 (no smoothing) or positive, got {self.sigma}")
        if not 0 <= self.margin < 2:
            raise ValueError(f"margin must be in [0, 2), got {self.margin}")
        if not -1 <= self.min_correlation < 1:
            raise ValueError(f"min_correlation must be in [-1, 1), got {self.min_correlation}")
        if self.jacobian_span < 1:
            raise ValueError(f"jacobian_span must be at least 1 cell, got {self.jacobian_span}")
        if self.finalists is not None and self.finalists < 1:
            raise ValueError(f"finalists must be at least 1 or None (score every candidate), got {self.finalists}")
        if not 1 <= self.screening_step <= 2 * self.radius:
            raise ValueError(f"screening_step must be in [1, {2 * self.radius}] pixels (the patch's side), "
                             f"got {self.screening_step}")


def neighbour_offsets(config: PropagationConfig) -> torch.Tensor:
    """``(K, 2)`` float32 ``(x, y)`` offsets of the neighbours, ring by ring."""
    angles = torch.arange(config.directions, dtype=torch.float64) * (2 * np.pi / config.directions)
    unit = torch.stack([angles.cos(), angles.sin()], dim=1)
    return torch.cat([distance * unit for distance in config.distances]).float()


def _inside(points: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    """``(N,)`` whether COLMAP pixels ``(N, 2)`` lie inside an image of ``size_hw``."""
    return ((points >= 0) & (points <= points.new_tensor([size_hw[1], size_hw[0]]))).all(dim=-1)


def propagate_matches(image0: np.ndarray, image1: np.ndarray, matches: SparseMatches, result: MatchResult,
                      config: PropagationConfig = PropagationConfig()) -> SparseMatches:
    """``matches`` whose image-1 keypoints moved to a neighbour's candidate where it fits better.

    Args:
        image0: the ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8/uint16 image 0 matched, of size
            ``result.size0``.
        image1: image 1 likewise, of size ``result.size1``.
        matches: sampled from ``result`` (:meth:`PMatch.sample`), COLMAP pixels of these images.
        result: the single-pair dense result; its 0 -> 1 warp gives the neighbours' candidates.
        config: see :class:`PropagationConfig`.

    Returns:
        New :class:`SparseMatches` of the same length: image-0 keypoints and scores unchanged,
        image-1 keypoints replaced where a candidate won, and ``affine`` set for every match: the
        winning neighbour's map where a candidate won (the dense warp's Jacobian at the image-0
        keypoint is the bled motion's there), the match's own elsewhere.

    Example:
        >>> import numpy as np
        >>> import torch
        >>> from pmatch_sfm import PMatch
        >>> model = PMatch.from_pretrained()
        >>> rng = np.random.default_rng(0)
        >>> texture = (np.kron(rng.random((17, 23, 3)), np.ones((8, 8, 1))) * 255).astype(np.uint8)
        >>> image0, image1 = texture[:120, 8:168], texture[:120, :160]  # image 1: image 0 moved 8 px right
        >>> result = model.match(image0, image1, working_size=160, upsample_size=0)
        >>> matches = model.sample(result, 500)
        >>> propagated = propagate_matches(image0, image1, matches, result)
        >>> def median_error(m):  # distance to the true match, 8 px to the right
        ...     return float((m.keypoints1 - m.keypoints0 - torch.tensor([8.0, 0.0])).norm(dim=1).median())
        >>> torch.equal(propagated.keypoints0, matches.keypoints0) and median_error(propagated) <= median_error(matches)
        True
    """
    if result.batch_size != 1:
        raise ValueError(f"propagation needs a single pair, got a batch of {result.batch_size}; "
                         "use result[i] to pick one")
    check_matched_images(image0, image1, result)
    if len(matches) == 0:
        return matches
    keypoints0, keypoints1 = matches.keypoints0.float(), matches.keypoints1.float()
    grey0 = torch.from_numpy(smoothed_grey(image0, config.sigma))[None]
    grey1 = torch.from_numpy(smoothed_grey(image1, config.sigma))[None]
    field = warp_and_jacobian(result, config.jacobian_span).to(keypoints0.device)  # (6, h, w)

    def warp_at(points0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The warp ``(N, 2)`` and its affine map ``(N, 2, 2)`` at image-0 points ``(N, 2)``."""
        values = sample_at_pixels(field, points0[:, None], result.size0)[:, :, 0]
        return values[:2].T, affine_maps(values[2:])

    own_affine = matches.affine.float() if matches.affine is not None else warp_at(keypoints0)[1]
    patch = square_offsets(config.radius)
    templates, _ = templates_at(grey0, keypoints0, patch)
    # The score to beat: the match's own correlation plus the margin, and at least min_correlation.
    to_beat = (patch_correlation(grey1, templates, keypoints1, own_affine, patch)
               + config.margin).clamp_min(config.min_correlation)
    # A mean product of standardised patches is at most (P - 1) / P: no candidate can beat a
    # score above that (plus rounding), so those matches are not searched at all.
    searched = torch.nonzero(to_beat < (len(patch) - 1) / len(patch) + CORRELATION_ROUNDING)[:, 0]
    rows, points, affine = neighbour_candidates(keypoints0[searched], keypoints1[searched], warp_at, result, config)
    rows = searched[rows]
    if config.finalists is not None:
        sparse = square_offsets(config.radius, config.screening_step)
        sparse_templates, _ = templates_at(grey0, keypoints0, sparse)
        first = patch_correlation(grey1, sparse_templates, points, affine, sparse, rows)
        kept = best_per_row(rows, first, config.finalists)
        rows, points, affine = rows[kept], points[kept], affine[kept]
    score = patch_correlation(grey1, templates, points, affine, patch, rows)
    winners = best_per_row(rows, score, 1)
    rows, points, affine, score = rows[winners], points[winners], affine[winners], score[winners]
    better = score > to_beat[rows]
    rows, points, affine = rows[better], points[better], affine[better]
    best_points, best_affine = keypoints1.clone(), own_affine.clone()
    best_points[rows], best_affine[rows] = points, affine
    return SparseMatches(matches.keypoints0, best_points, matches.scores, best_affine)


def neighbour_candidates(keypoints0: torch.Tensor, keypoints1: torch.Tensor,
                         warp_at: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]], result: MatchResult,
                         config: PropagationConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every neighbour's candidate worth scoring, for all matches.

    Args:
        keypoints0: ``(N, 2)`` image-0 points of the matches.
        keypoints1: ``(N, 2)`` their image-1 points.
        warp_at: the dense warp and its affine map at image-0 points.
        result: the dense result (image sizes).
        config: the neighbours' rings.

    Returns:
        ``rows`` ``(M,)``: the match each candidate is for; ``points`` ``(M, 2)``: its image-1
        point; ``affine`` ``(M, 2, 2)``: the neighbour's map; ring by ring, then by match.
        Candidates of neighbours outside image 0, landing outside image 1 or within
        :data:`SAME_SURFACE_PX` of the match are left out.
    """
    offsets = neighbour_offsets(config)[:, None]  # (K, 1, 2)
    # Rings at once, in groups of at most NEIGHBOURS_AT_ONCE points, which bounds the memory.
    per_group = max(1, NEIGHBOURS_AT_ONCE // max(1, len(keypoints0)))
    found = []
    for group in row_chunks(len(offsets), per_group):
        neighbours = (keypoints0 + offsets[group]).reshape(-1, 2)  # offset by offset
        warped, affine = warp_at(neighbours)
        steps = offsets[group].expand(-1, len(keypoints0), -1).reshape(-1, 2)
        candidates = warped - (affine @ steps[:, :, None])[:, :, 0]
        own = keypoints1.repeat(len(offsets[group]), 1)
        # A candidate within a pixel of the match is the same surface: the sub-pixel step's business.
        keep = torch.nonzero(((candidates - own).square().sum(dim=1) > SAME_SURFACE_PX**2)
                             & _inside(neighbours, result.size0) & _inside(candidates, result.size1))[:, 0]
        found.append((keep % len(keypoints0), candidates[keep], affine[keep]))
    return tuple(torch.cat(parts) for parts in zip(*found, strict=True))


def best_per_row(rows: torch.Tensor, scores: torch.Tensor, keep: int) -> torch.Tensor:
    """Indices of the ``keep`` highest ``scores`` of each value of ``rows`` (fewer where it has fewer).

    Args:
        rows: ``(M,)`` int64 group of each entry.
        scores: ``(M,)`` float scores.
        keep: entries kept per group, at least 1.

    Returns:
        ``(K,)`` int64 indices into ``rows``, in increasing order; ties go to the earlier entry.
    """
    groups = int(rows.max()) + 1 if len(rows) else 0
    positions = torch.arange(len(rows), device=rows.device)
    left, chosen = scores.clone(), torch.zeros(len(rows), dtype=torch.bool, device=rows.device)
    for _ in range(keep):
        best = scores.new_full((groups,), -torch.inf).scatter_reduce(0, rows, left, "amax")
        # The first entry of each group that reaches its best score.
        at_best = (left == best[rows]) & (left > -torch.inf)
        first = positions.new_full((groups,), len(rows)).scatter_reduce(0, rows[at_best], positions[at_best], "amin")
        first = first[first < len(rows)]
        chosen[first] = True
        left[first] = -torch.inf
    return positions[chosen]
