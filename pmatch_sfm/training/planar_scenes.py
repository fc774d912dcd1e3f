"""Training pairs drawn from the rendered piecewise-planar scenes of :mod:`pmatch_sfm.rendering`."""

from __future__ import annotations

import numpy as np
import torch

from ..coordinates import pixels_to_normalized
from ..images import rgb_to_tensor
from ..rendering import View, correspondence, downscaled, render, sample_cameras, sample_scene


def sample_scene_pair(photos: list[np.ndarray], rng: np.random.Generator, size: tuple[int, int],
                      min_covisible: float = 0.15, attempts: int = 8) -> dict[str, torch.Tensor]:
    """A training pair from a random scene, in the layout of :func:`homography_pairs.sample_pair`.

    Tries up to ``attempts`` camera pairs for one whose co-visible fraction is at least
    ``min_covisible`` (keeps the last one otherwise); candidates are screened on untextured
    renderings at 1/8 of the resolution, and only the chosen pair is rendered in full.
    """
    scene = sample_scene(photos, rng)
    for _ in range(attempts):
        cam0, cam1 = sample_cameras(rng, scene, size)
        small = [render(scene.rectangles, downscaled(c, 8), textured=False) for c in (cam0, cam1)]
        if correspondence(*small)[1].mean() >= min_covisible:
            break
    view0, view1 = render(scene.rectangles, cam0), render(scene.rectangles, cam1)
    pix01, valid0 = correspondence(view0, view1)
    pix10, valid1 = correspondence(view1, view0)

    def warp(pixels: np.ndarray) -> torch.Tensor:
        return pixels_to_normalized(torch.from_numpy(pixels), size).float()

    def image(view: View) -> torch.Tensor:
        return rgb_to_tensor(view.image)
    return {"image0": image(view0), "image1": image(view1), "warp0to1": warp(pix01), "warp1to0": warp(pix10),
            "valid0": torch.from_numpy(valid0), "valid1": torch.from_numpy(valid1),
            "plane0": torch.from_numpy(np.maximum(view0.plane, 0)),
            "plane1": torch.from_numpy(np.maximum(view1.plane, 0))}
