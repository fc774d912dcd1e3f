"""Sub-pixel refinement of sampled matches by photometric alignment at the images' resolution.

Not in the paper. PMatch's last refiner works at the matching resolution (512 or 768 px long side
with the shipped weights), and a small model trained on a CPU leaves errors of about a pixel
there. This step aligns, for every sampled match, a patch of image 1 to the patch of image 0
around the match, in the pixels of the images themselves:

* the image-1 patch is warped with the local affine map of the dense warp (its Jacobian at the
  match), so scale, rotation and foreshortening between the views are accounted for;
* intensities are compared after removing each patch's mean and dividing by its standard
  deviation (invariant to gain and bias), and only the translation of the image-1 point moves,
  by Gauss-Newton steps;
* a match takes its refined position only when the alignment ends within ``max_shift`` pixels,
  correlates better than at the start, and above ``min_correlation``; otherwise (texture-less
  or occluded patches, depth edges) it keeps the network's position.

Measured effect and the parameter sweep: ``python -m pipelines.benchmark_working_size --subpixel ...``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..configuration import colon_fields
from ..coordinates import size_wh
from ..model.result import MatchResult, SparseMatches
from .patches import (
    check_matched_images,
    row_chunks,
    sample_at_pixels,
    sample_normalized,
    smoothed_grey,
    square_offsets,
    template_products,
    templates_at,
)


@dataclass(frozen=True)
class SubpixelConfig:
    """Parameters of :func:`refine_matches` (pixels of the images given to it).

    Attributes:
        radius: half side of the square patch around each image-0 point (``2 * radius + 1``
            pixels a side).
        sigma: standard deviation of the Gaussian that smooths both images first (a wider
            basin of convergence, less sensitivity to noise); 0 for none.
        iterations: Gauss-Newton steps (each moves at most one pixel).
        converged_step: a match whose step is at most this many pixels stops iterating (its
            next steps would be as small); 0 stops only matches that no longer move.
        max_shift: refined positions farther than this from the network's are rejected.
        min_correlation: refined positions whose patch correlation (zero-mean normalised, in
            ``[-1, 1]``) is below this are rejected.
        jacobian_span: half width, in cells of the dense grid, of the central differences that
            give the local affine map of matches that carry none (after the propagation every
            match carries the one the propagation chose).
        discard_below: matches whose patches correlate below this at their final position are
            dropped (photometric verification); ``None`` keeps every match.
    """

    radius: int = 5
    sigma: float = 0.7
    iterations: int = 10
    converged_step: float = 1e-3
    max_shift: float = 3.0
    min_correlation: float = 0.5
    jacobian_span: int = 2
    discard_below: float | None = None

    @classmethod
    def parse(cls, text: str) -> SubpixelConfig:
        """The config of a spelling ``RADIUS[:SIGMA[:DISCARD_BELOW]]`` (e.g. ``5:0.7:0.8``).

        The radius and sigma are in pixels, the discard threshold a patch correlation; the other
        fields keep their defaults.
        """
        def build(fields: list[str]) -> SubpixelConfig:
            options: dict = {"radius": int(fields[0])}
            if len(fields) > 1 and fields[1]:
                options["sigma"] = float(fields[1])
            if len(fields) > 2:
                options["discard_below"] = float(fields[2])
            return cls(**options)
        return colon_fields(text, 3, build, "RADIUS, RADIUS:SIGMA, RADIUS:SIGMA:DISCARD_BELOW")

    def spelling(self) -> str:
        """The spelling that :meth:`parse` reads back into the parameters it sets."""
        spelling = f"{self.radius}:{self.sigma}"
        return spelling if self.discard_below is None else f"{spelling}:{self.discard_below}"

    def __post_init__(self) -> None:
        if self.radius < 1:
            raise ValueError(f"radius must be at least 1 pixel, got {self.radius}")
        if self.sigma < 0:
            raise ValueError(f"sigma must be 0 (no smoothing) or positive, got {self.sigma}")
        if self.iterations < 1:
            raise ValueError(f"iterations must be at least 1, got {self.iterations}")
        if not 0 <= self.converged_step < 1:
            raise ValueError(f"converged_step must be in [0, 1) pixels, got {self.converged_step}")
        if not self.max_shift > 0:
            raise ValueError(f"max_shift must be positive, got {self.max_shift}")
        if not -1 <= self.min_correlation < 1:
            raise ValueError(f"min_correlation must be in [-1, 1), got {self.min_correlation}")
        if self.jacobian_span < 1:
            raise ValueError(f"jacobian_span must be at least 1 cell, got {self.jacobian_span}")
        if self.discard_below is not None and not -1 <= self.discard_below < 1:
            raise ValueError(f"discard_below must be in [-1, 1) or None, got {self.discard_below}")


def intensity_and_gradients(image: np.ndarray, sigma: float) -> torch.Tensor:
    """``(3, H, W)`` float32: :func:`smoothed_grey` and its x and y derivatives per pixel."""
    grey = smoothed_grey(image, sigma)
    # Sobel / 8 is the derivative per pixel of a linear ramp.
    dx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8
    dy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8
    return torch.from_numpy(np.stack([grey, dx, dy]))


def warp_and_jacobian(result: MatchResult, span: int = 2) -> torch.Tensor:
    """The dense warp 0 -> 1 and its Jacobian on the working grid, ``(6, h, w)`` float32.

    Channels: the image-1 pixel ``(x, y)`` of each grid cell, then the Jacobian's columns
    ``(dx/dx0, dy/dx0, dx/dy0, dy/dy0)`` in original pixels of both images, by central
    differences over ``span`` cells on each side. Sample it at image-0 COLMAP pixels with
    :func:`.patches.sample_at_pixels` and ``size_hw=result.size0``.
    """
    _, target = result.pixels("0to1")
    target = target[0].permute(2, 0, 1).float()  # (2, h, w) image-1 pixels
    h, w = target.shape[-2:]
    padded = F.pad(target[None], (span,) * 4, mode="replicate")[0]
    # Grid cells are size0 / (h, w) original pixels apart.
    d_dx = (padded[:, span:-span, 2 * span:] - padded[:, span:-span, :-2 * span]) * w / (2 * span * result.size0[1])
    d_dy = (padded[:, 2 * span:, span:-span] - padded[:, :-2 * span, span:-span]) * h / (2 * span * result.size0[0])
    return torch.cat([target, d_dx, d_dy])


def affine_maps(columns: torch.Tensor) -> torch.Tensor:
    """``(N, 2, 2)`` matrices from the ``(4, N)`` Jacobian columns of :func:`warp_and_jacobian`."""
    return columns.T.reshape(-1, 2, 2).transpose(1, 2)


def local_affine(result: MatchResult, keypoints0: torch.Tensor, span: int = 2) -> torch.Tensor:
    """Jacobian of the dense warp 0 -> 1 at ``keypoints0``, ``(N, 2, 2)``.

    ``A[n] @ (dx, dy)`` is where a small step ``(dx, dy)`` from keypoint ``n`` in image 0 lands in
    image 1, both in original pixels. Central differences over ``span`` cells of the working grid
    on each side, bilinearly interpolated at the keypoints (COLMAP pixels of image 0, ``(N, 2)``).
    """
    field = warp_and_jacobian(result, span)[2:].to(keypoints0.device)
    return affine_maps(sample_at_pixels(field, keypoints0.float()[:, None], result.size0)[:, :, 0])


def matches_affine(result: MatchResult, matches: SparseMatches,
                   span: int = SubpixelConfig.jacobian_span) -> torch.Tensor:
    """``(N, 2, 2)`` local affine maps of ``matches``.

    Their own (``matches.affine``) where a step set them, else the dense warp's Jacobian at their
    image-0 keypoints (:func:`local_affine`).
    """
    return matches.affine if matches.affine is not None else local_affine(result, matches.keypoints0, span)


def refine_matches(image0: np.ndarray, image1: np.ndarray, matches: SparseMatches, result: MatchResult,
                   config: SubpixelConfig = SubpixelConfig()) -> SparseMatches:
    """``matches`` with image-1 keypoints moved to where their patches align best with image 0's.

    Args:
        image0: the ``(H, W, 3)`` RGB or ``(H, W)`` grey uint8/uint16 image 0 matched, of size
            ``result.size0``.
        image1: image 1 likewise, of size ``result.size1``.
        matches: sampled from ``result`` (:meth:`PMatch.sample`), COLMAP pixels of these images.
        result: the single-pair dense result, for the local affine maps of the matches that do
            not carry their own (:func:`matches_affine`).
        config: see :class:`SubpixelConfig`.

    Returns:
        New :class:`SparseMatches`: image-0 keypoints, scores and affine maps unchanged; image-1
        keypoints refined where the alignment was accepted, unchanged elsewhere; with
        ``config.discard_below``, only the matches that correlate at least that much.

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
        >>> refined = refine_matches(image0, image1, matches, result)
        >>> def median_error(m):  # distance to the true match, 8 px to the right
        ...     return float((m.keypoints1 - m.keypoints0 - torch.tensor([8.0, 0.0])).norm(dim=1).median())
        >>> len(refined) == len(matches) and median_error(refined) < median_error(matches)
        True
    """
    return refine_and_correlate(image0, image1, matches, result, config)[0]


def refine_and_correlate(image0: np.ndarray, image1: np.ndarray, matches: SparseMatches, result: MatchResult,
                         config: SubpixelConfig = SubpixelConfig()) -> tuple[SparseMatches, torch.Tensor]:
    """:func:`refine_matches`, and the correlation the refinement measured at each returned match.

    Args:
        image0: as for :func:`refine_matches`.
        image1: as for :func:`refine_matches`.
        matches: as for :func:`refine_matches`.
        result: as for :func:`refine_matches`.
        config: as for :func:`refine_matches`.

    Returns:
        The refined matches (those :func:`refine_matches` returns), and ``(N,)`` the zero-mean
        normalised correlation in ``[-1, 1]`` of each one's patches at its final image-1 point
        (patches of ``config.radius`` and ``config.sigma``, shaped by the match's affine map):
        what :func:`.patches.match_correlation` gives for them, up to float rounding.
    """
    check_matched_images(image0, image1, result)
    if len(matches) == 0:
        return matches, matches.scores.new_empty(0)
    keypoints0, keypoints1 = matches.keypoints0.float(), matches.keypoints1.float()
    channels0 = torch.from_numpy(smoothed_grey(image0, config.sigma))[None]  # no gradients needed
    channels1 = intensity_and_gradients(image1, config.sigma)
    affine = matches_affine(result, matches, config.jacobian_span).float()
    points1, start, end = keypoints1.clone(), keypoints1.new_empty(len(matches)), keypoints1.new_empty(len(matches))
    textured = torch.empty(len(matches), dtype=torch.bool)
    for rows in row_chunks(len(matches)):
        points1[rows], start[rows], end[rows], textured[rows] = align_patches(
            channels0, channels1, keypoints0[rows], keypoints1[rows], affine[rows], config)
    accept = ((end > start) & (end >= config.min_correlation) & textured
              & ((points1 - keypoints1).norm(dim=1) <= config.max_shift))
    refined = SparseMatches(matches.keypoints0, torch.where(accept[:, None], points1, keypoints1), matches.scores,
                            matches.affine)
    mean_products, patch_points = torch.where(accept, end, start), (2 * config.radius + 1) ** 2
    correlation = mean_products * patch_points / (patch_points - 1)
    if config.discard_below is None:
        return refined, correlation
    kept = mean_products >= config.discard_below
    return refined.select(kept), correlation[kept]


def align_patches(channels0: torch.Tensor, channels1: torch.Tensor, keypoints0: torch.Tensor, keypoints1: torch.Tensor,
                  affine: torch.Tensor, config: SubpixelConfig) -> tuple[torch.Tensor, ...]:
    """Gauss-Newton alignment of the image-1 patches of matches to their image-0 patches.

    Args:
        channels0: ``(1, H0, W0)`` smoothed grey image 0.
        channels1: ``(3, H1, W1)`` smoothed grey image 1 and its x and y derivatives
            (:func:`intensity_and_gradients`).
        keypoints0: ``(N, 2)`` COLMAP pixels of image 0, the patches' centres.
        keypoints1: ``(N, 2)`` their matches in image 1, where the alignment starts.
        affine: ``(N, 2, 2)`` local affine maps 0 -> 1 that shape the image-1 patches.
        config: radius, iterations and the stopping step.

    Returns:
        ``points1`` ``(N, 2)``: the aligned image-1 points; ``start`` and ``end`` ``(N,)``: the
        patches' correlation (``(P - 1) / P`` times the zero-mean normalised one) at
        ``keypoints1`` and at ``points1``; ``textured`` ``(N,)``: whether the image-0 patch has
        any contrast.
    """
    offsets0 = square_offsets(config.radius)  # (P, 2)
    # Image-1 points in grid_sample's normalised coordinates.
    scale = 2 / size_wh(tuple(channels1.shape[-2:]), keypoints1)
    shapes = affine * scale[:, None]

    def patch_grid(points: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
        """``(n, P, 2)`` normalised points of the image-1 patches at ``points``, shaped by ``shape``."""
        return (points * scale - 1)[:, None] + torch.einsum("nij,pj->npi", shape, offsets0)

    template, template_deviation = templates_at(channels0, keypoints0, offsets0)
    # The matches still moving, their patch shapes and their templates with a row of ones.
    points1, active, moving_shapes = keypoints1.clone(), torch.arange(len(keypoints0)), shapes
    templates_and_ones = torch.stack([template, torch.ones_like(template)], dim=1)  # (n, 2, P)
    for iteration in range(config.iterations):
        samples = sample_normalized(channels1, patch_grid(points1[active], moving_shapes))  # (3, n, P)
        correlation, step = gauss_newton_step(samples, templates_and_ones)
        if iteration == 0:
            start = correlation
        points1[active] += step
        moving = torch.nonzero(step.norm(dim=1) > config.converged_step)[:, 0]
        if len(moving) == 0:
            break
        if len(moving) < len(active):
            active, moving_shapes = active[moving], moving_shapes.index_select(0, moving)
            templates_and_ones = templates_and_ones.index_select(0, moving)
    end = template_products(sample_normalized(channels1[:1], patch_grid(points1, shapes))[0], template)
    return points1, start, end, template_deviation[:, 0] > 1e-4


def gauss_newton_step(samples: torch.Tensor, templates_and_ones: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Correlation and Gauss-Newton step of image-1 patches against their image-0 templates.

    The residual is the standardised image-1 patch minus the template; only the patch's
    translation moves. The sums over the patch that the step needs are taken by two batched
    matrix products.

    Args:
        samples: ``(3, n, P)`` the image-1 patches' intensities and their x and y gradients;
            the intensities are centred in place.
        templates_and_ones: ``(n, 2, P)`` the standardised image-0 templates, and ones.

    Returns:
        ``correlation`` ``(n,)``: ``(P - 1) / P`` times the zero-mean normalised correlation of
        each patch with its template; ``step`` ``(n, 2)``: the damped Gauss-Newton step of the
        image-1 point, in pixels, at most one long.
    """
    points = samples.shape[-1]
    samples[0] -= samples[0].mean(dim=1, keepdim=True)
    rows = samples.transpose(0, 1)  # (n, 3, P): centred intensity, x and y gradient
    # own[:, i, j] and other[:, i, k]: sums over the patch of row i times row j of the patch's
    # rows, and times the template (k = 0) or one (k = 1).
    own = torch.bmm(rows, rows.transpose(1, 2))
    other = torch.bmm(rows, templates_and_ones.transpose(1, 2))
    deviation = (own[:, 0, 0] / (points - 1)).sqrt().clamp_min(1e-6)
    gradient_sum = other[:, 1:, 1]
    # J: the gradients minus their mean, over the deviation. H = J^T J and rhs = J^T (patch -
    # template); the centred intensities and the templates sum to zero over the patch.
    hessian = ((own[:, 1:, 1:] - gradient_sum[:, :, None] * gradient_sum[:, None, :] / points)
               / deviation.square()[:, None, None])
    rhs = (own[:, 1:, 0] / deviation[:, None] - other[:, 1:, 0]) / deviation[:, None]
    xx, xy, yy = hessian[:, 0, 0], hessian[:, 0, 1], hessian[:, 1, 1]
    damping = 1e-3 * (xx + yy).clamp_min(1e-6)
    xx, yy = xx + damping, yy + damping
    step = -torch.stack([yy * rhs[:, 0] - xy * rhs[:, 1], xx * rhs[:, 1] - xy * rhs[:, 0]], dim=1)
    step = torch.nan_to_num(step / (xx * yy - xy * xy)[:, None], nan=0.0, posinf=0.0, neginf=0.0)
    return other[:, 0, 0] / (points * deviation), step / step.norm(dim=1, keepdim=True).clamp_min(1)
