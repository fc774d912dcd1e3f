"""Keep, in every region of image 0, the sampled matches whose patches agree best.

Not in the paper. The certainty of the shipped weights hardly tells right from wrong among the
matches the sampling keeps, while the normalised correlation of a match's two patches ranks them
much better (``python -m scripts.experiments.certainty_ranking``): near depth edges the wrong
matches are background pixels that took the foreground's motion, and their patches disagree.
Dropping matches below a fixed correlation (the sub-pixel step's ``discard_below``) also thins out
whole regions, and on pairs whose views differ in illumination or viewpoint correct matches
correlate less too, so a fixed threshold can drop them wholesale. Selection keeps the number and
the spread of the matches instead:

* the sampling draws ``oversample`` times as many matches as asked for; propagation and
  sub-pixel refinement run on all of them;
* image 0 is cut into ``bins x bins`` cells, and within each cell the matches are ranked by their
  patch correlation;
* the matches kept are those ranked highest relative to their cell's count: first the best match
  of every cell, then the best half, and so on, until the number asked for is reached. Every
  cell keeps its share of the matches, so the spatial balance of the sampling stays. The
  correlation ranks matches of the same region; across regions it only decides which cells keep
  one more match where the count runs out between two ranks. No fixed threshold is involved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..configuration import colon_fields
from ..model.result import MatchResult, SparseMatches
from ..model.sampling import grid_cells
from .patches import check_matched_images, match_correlation
from .subpixel import matches_affine


@dataclass(frozen=True)
class SelectionConfig:
    """Parameters of :func:`select_matches`.

    Attributes:
        oversample: matches sampled per match kept (at least 1).
        bins: cells per side of image 0 within which matches are ranked.
        radius: half side of the compared patches, in image pixels (``2 * radius + 1`` a side).
        sigma: standard deviation of the Gaussian that smooths both images first; 0 for none.
    """

    oversample: float = 2.0
    bins: int = 8
    radius: int = 5
    sigma: float = 0.7

    @classmethod
    def parse(cls, text: str) -> SelectionConfig:
        """The config of a spelling ``OVERSAMPLE[:BINS]`` (e.g. ``2:8``); the other fields keep their defaults.

        ``OVERSAMPLE`` is the number of matches sampled per match kept, ``BINS`` the cells per side
        of image 0 within which they are ranked.
        """
        def build(fields: list[str]) -> SelectionConfig:
            options: dict = {"oversample": float(fields[0])}
            if len(fields) > 1:
                options["bins"] = int(fields[1])
            return cls(**options)
        return colon_fields(text, 2, build, "OVERSAMPLE or OVERSAMPLE:BINS (e.g. 2:8)")

    def spelling(self) -> str:
        """The spelling that :meth:`parse` reads back into the parameters it sets."""
        return f"{self.oversample:g}:{self.bins}"

    def __post_init__(self) -> None:
        if not self.oversample >= 1:
            raise ValueError(f"oversample must be at least 1, got {self.oversample}")
        if self.bins < 1:
            raise ValueError(f"bins must be at least 1, got {self.bins}")
        if self.radius < 1:
            raise ValueError(f"radius must be at least 1 pixel, got {self.radius}")
        if self.sigma < 0:
            raise ValueError(f"sigma must be 0 (no smoothing) or positive, got {self.sigma}")

    def candidates(self, num: int) -> int:
        """How many matches to sample so that ``num`` are kept."""
        return math.ceil(num * self.oversample)


def cell_ranks(keypoints0: torch.Tensor, scores: torch.Tensor, size_hw: tuple[int, int], bins: int) -> torch.Tensor:
    """``(N,)`` rank of each match within its cell of image 0, as a fraction of the cell's count.

    Args:
        keypoints0: ``(N, 2)`` COLMAP pixels of image 0.
        scores: ``(N,)`` the ranking score, highest first.
        size_hw: ``(H, W)`` of image 0.
        bins: cells per image side.

    Returns:
        ``0`` for the best match of every cell, ``k / n`` for the ``k``-th best (from 0) of a
        cell of ``n`` matches.
    """
    cell = grid_cells(keypoints0, size_hw, bins)
    order = torch.argsort(scores, descending=True, stable=True)
    order = order[torch.argsort(cell[order], stable=True)]  # grouped by cell, best first in each
    counts = torch.bincount(cell, minlength=bins * bins)
    starts = torch.cumsum(counts, 0) - counts
    grouped = cell[order]
    ranks = torch.empty(len(cell), dtype=torch.float32, device=cell.device)
    ranks[order] = (torch.arange(len(cell), device=cell.device) - starts[grouped]).float() / counts[grouped].float()
    return ranks


def select_matches(image0: np.ndarray, image1: np.ndarray, matches: SparseMatches, result: MatchResult, num: int,
                   config: SelectionConfig = SelectionConfig(),
                   correlation: torch.Tensor | None = None) -> SparseMatches:
    """The ``num`` matches whose patches correlate best within their cells of image 0.

    Args:
        image0: the ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8/uint16 image 0 matched, of size
            ``result.size0``.
        image1: image 1 likewise, of size ``result.size1``.
        matches: sampled (``config.candidates(num)`` of them), propagated and refined, in COLMAP
            pixels of these images.
        result: the single-pair dense result, for the affine maps of matches that carry none.
        num: matches to keep; all of them when there are not more.
        config: see :class:`SelectionConfig`.
        correlation: ``(N,)`` the correlation of each match's patches of ``config.radius`` and
            ``config.sigma``, where a step already measured it
            (:func:`.subpixel.refine_and_correlate`); computed here when ``None``.

    Returns:
        ``matches`` itself when there are not more than ``num``; otherwise the kept
        :class:`SparseMatches`, ordered by their rank in their cell (the best of every cell
        first; between cells, equal ranks go to the higher correlation).
    """
    if num < 1:
        raise ValueError(f"num must be at least 1, got {num}")
    check_matched_images(image0, image1, result)
    if correlation is not None and correlation.shape != (len(matches),):
        raise ValueError(f"correlation must have one value per match, shape ({len(matches)},), "
                         f"got {tuple(correlation.shape)}")
    if len(matches) <= num:
        return matches
    if correlation is None:
        correlation = match_correlation(image0, image1, matches.keypoints0, matches.keypoints1,
                                        matches_affine(result, matches), config.radius, config.sigma)
    ranks = cell_ranks(matches.keypoints0.float(), correlation, result.size0, config.bins)
    by_correlation = torch.argsort(correlation, descending=True, stable=True)
    keep = by_correlation[torch.argsort(ranks[by_correlation], stable=True)][:num]
    return matches.select(keep)
