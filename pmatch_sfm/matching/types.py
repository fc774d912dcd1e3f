"""What a pair matcher produces: image pairs by name and their raw matches."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Pair = tuple[str, str]
"""Two image names (relative to the image root), in matching order."""

MAX_AFFINE_CONDITION = 100.0
"""Largest ratio of singular values of a local affine map inverted in full by :meth:`PairMatches.reversed`."""


@dataclass(frozen=True)
class PairMatches:
    """Raw matches of one pair: ``keypoints0 (N, 2)``, ``keypoints1 (N, 2)``, ``scores (N,)``.

    ``affine (N, 2, 2)``, when the matcher knows it, is the local affine map of its warp from
    image 0 to image 1 at each match: ``affine[n] @ (dx, dy)`` is how far the match in image 1
    moves when ``keypoints0[n]`` moves by ``(dx, dy)`` (both in the pixels of the keypoints).
    """

    name0: str
    name1: str
    keypoints0: np.ndarray
    keypoints1: np.ndarray
    scores: np.ndarray
    affine: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.scores)
        if self.keypoints0.shape != (n, 2) or self.keypoints1.shape != (n, 2):
            raise ValueError(f"pair {self.name0} - {self.name1}: keypoints {self.keypoints0.shape} and "
                             f"{self.keypoints1.shape} do not match {n} scores")
        if self.affine is not None and self.affine.shape != (n, 2, 2):
            raise ValueError(f"pair {self.name0} - {self.name1}: affine maps {self.affine.shape} do not "
                             f"match {n} scores; expected ({n}, 2, 2)")
        if self.name0 == self.name1:
            raise ValueError(f"pair {self.name0} - {self.name1} matches an image with itself")

    def reversed(self) -> PairMatches:
        """The same matches as the pair ``name1 - name0``.

        Keypoints swapped, affine maps inverted. A map whose singular values differ by more than
        :data:`MAX_AFFINE_CONDITION` (a warp that folds or collapses there) is inverted along its
        strong direction only (a pseudo-inverse), so that no inverted map gains more than that
        factor over the original's inverse scale.
        """
        affine = None
        if self.affine is not None:
            affine = np.linalg.pinv(self.affine.astype(np.float64), rcond=1 / MAX_AFFINE_CONDITION).astype(np.float32)
        return PairMatches(self.name1, self.name0, self.keypoints1, self.keypoints0, self.scores, affine)
