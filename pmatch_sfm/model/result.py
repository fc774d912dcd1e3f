"""Dense matching results and sparse matches, with conversions to original-image pixels."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..coordinates import normalized_grid, normalized_to_pixels


@dataclass(frozen=True)
class MatchResult:
    """Dense output of :meth:`PMatch.match` for a batch of ``B`` pairs.

    The dense fields live on the *working* grid of each source image (its resized copy);
    convert with :meth:`pixels` to original-image pixel coordinates.

    Attributes:
        warp0to1: ``(B, h0, w0, 2)`` normalised coordinates in image 1 of each pixel centre of
            image 0's working grid.
        certainty0to1: ``(B, h0, w0)`` in ``[0, 1]``; 0 where the warp leaves image 1.
        warp1to0, certainty1to0: the reverse direction on image 1's working grid, or ``None``
            when matching was not symmetric.
        size0, size1: ``(H, W)`` of the ORIGINAL images 0 and 1.
    """

    warp0to1: torch.Tensor
    certainty0to1: torch.Tensor
    warp1to0: torch.Tensor | None
    certainty1to0: torch.Tensor | None
    size0: tuple[int, int]
    size1: tuple[int, int]

    @property
    def batch_size(self) -> int:
        """Number of pairs."""
        return self.warp0to1.shape[0]

    @property
    def symmetric(self) -> bool:
        """Whether the result holds both directions."""
        return self.warp1to0 is not None

    def __getitem__(self, index: int) -> MatchResult:
        """The result of pair ``index`` (negative counts from the end) as a batch of one."""
        if not -self.batch_size <= index < self.batch_size:
            raise IndexError(f"pair {index} of a batch of {self.batch_size}")
        index %= self.batch_size

        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[index:index + 1]
        return MatchResult(pick(self.warp0to1), pick(self.certainty0to1), pick(self.warp1to0),
                           pick(self.certainty1to0), self.size0, self.size1)

    def pixels(self, direction: str = "0to1") -> tuple[torch.Tensor, torch.Tensor]:
        """Dense correspondences in original-image pixels (COLMAP convention).

        Args:
            direction: ``"0to1"`` or ``"1to0"``.

        Returns:
            ``(source, target)``: ``source (h, w, 2)`` pixel centres of the source working grid
            in original source pixels, ``target (B, h, w, 2)`` their matches in original target
            pixels.
        """
        if direction == "0to1":
            warp, src_size, dst_size = self.warp0to1, self.size0, self.size1
        elif direction == "1to0":
            if self.warp1to0 is None:
                raise ValueError("this result is not symmetric: match with symmetric=True for 1to0")
            warp, src_size, dst_size = self.warp1to0, self.size1, self.size0
        else:
            raise ValueError(f"direction must be '0to1' or '1to0', got {direction!r}")
        h, w = warp.shape[1:3]
        grid = normalized_grid(h, w, device=warp.device, dtype=warp.dtype)
        return normalized_to_pixels(grid, src_size), normalized_to_pixels(warp, dst_size)


@dataclass(frozen=True)
class SparseMatches:
    """Matches sampled from a :class:`MatchResult`, in original-image pixels (COLMAP convention).

    Attributes:
        keypoints0: ``(N, 2)`` float32 ``(x, y)`` in image 0.
        keypoints1: ``(N, 2)`` float32 ``(x, y)`` in image 1.
        scores: ``(N,)`` certainty of each match in ``[0, 1]``.
        affine: ``(N, 2, 2)`` local affine map of each match (``affine[n] @ (dx, dy)`` is where a
            small step from keypoint ``n`` in image 0 lands in image 1, original pixels of both),
            set by a step that decided it (the propagation: the winning neighbour's map where a
            match moved, the dense warp's Jacobian at the match elsewhere); ``None``: the dense
            warp's Jacobian at ``keypoints0`` is the match's map.
    """

    keypoints0: torch.Tensor
    keypoints1: torch.Tensor
    scores: torch.Tensor
    affine: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.scores.shape[0]

    def select(self, keep: torch.Tensor) -> SparseMatches:
        """The matches where the ``(N,)`` boolean ``keep`` is true (or at the indices ``keep``)."""
        return SparseMatches(self.keypoints0[keep], self.keypoints1[keep], self.scores[keep],
                             None if self.affine is None else self.affine[keep])
