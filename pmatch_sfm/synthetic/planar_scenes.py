"""Training pairs drawn from the rendered 3-D scenes of :mod:`pmatch_sfm.synthetic.rendering`."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from ..coordinates import pixels_to_normalized
from ..images import rgb_to_tensor
from .rendering import SCENE_KINDS, Camera, View, correspondence, downscaled, render, sample_cameras, sample_scene


@dataclass(frozen=True)
class ScenePairConfig:
    """Which rendered scenes training pairs come from, and how the two cameras differ.

    Attributes:
        kinds: scene kinds drawn uniformly (:data:`pmatch_sfm.synthetic.rendering.SCENE_KINDS`).
        max_angle_deg: the cameras are up to this far apart as seen from the point they look at.
        max_zoom: one of the two cameras' focal length is multiplied by a log-uniform factor in
            ``[1, max_zoom]`` (1: no extra zoom beyond the distance and focal spread of
            :func:`~pmatch_sfm.synthetic.rendering.sample_cameras`).
    """

    kinds: tuple[str, ...] = ("room", "boxes", "planes")
    max_angle_deg: float = 40.0
    max_zoom: float = 1.0

    def __post_init__(self) -> None:
        unknown = sorted(set(self.kinds) - set(SCENE_KINDS))
        if not self.kinds or unknown:
            raise ValueError(f"scene kinds must be a non-empty subset of {SCENE_KINDS}, got {self.kinds}")
        if self.max_zoom < 1.0:
            raise ValueError(f"max_zoom must be at least 1, got {self.max_zoom}")


def zoomed(camera: Camera, factor: float) -> Camera:
    """The same camera with its focal length multiplied by ``factor`` (principal point kept)."""
    k = camera.K.copy()
    k[0, 0] *= factor
    k[1, 1] *= factor
    return replace(camera, K=k)


def plane_ids(view: View, planar: np.ndarray) -> np.ndarray:
    """``(H, W)`` int64 plane id of each pixel: its surface's index if that is planar, else -1 (unknown)."""
    return np.where((view.surface >= 0) & planar[np.maximum(view.surface, 0)], view.surface, -1)


def sample_scene_pair(photos: list[np.ndarray], rng: np.random.Generator, size: tuple[int, int],
                      config: ScenePairConfig = ScenePairConfig(), min_covisible: float = 0.15,
                      attempts: int = 8) -> dict[str, torch.Tensor]:
    """A training pair from a random scene, in the layout of :func:`homography_pairs.sample_pair`.

    Tries up to ``attempts`` camera pairs for one whose co-visible fraction is at least
    ``min_covisible`` (keeps the last one otherwise); candidates are screened on untextured
    renderings at 1/8 of the resolution, and only the chosen pair is rendered in full. Pixels on
    curved surfaces get plane id -1 (the homography loss leaves them out).
    """
    # The default kinds draw exactly as sample_scene's own default does (same random stream).
    kind = None if config.kinds == ScenePairConfig.kinds else str(rng.choice(list(config.kinds)))
    scene = sample_scene(photos, rng, kind)
    for _ in range(attempts):
        cam0, cam1 = sample_cameras(rng, scene, size, max_angle_deg=config.max_angle_deg)
        if config.max_zoom > 1.0:
            factor = float(np.exp(rng.uniform(0.0, np.log(config.max_zoom))))
            cam0, cam1 = (zoomed(cam0, factor), cam1) if rng.random() < 0.5 else (cam0, zoomed(cam1, factor))
        small = [render(scene.surfaces, downscaled(c, 8), textured=False) for c in (cam0, cam1)]
        if correspondence(*small)[1].mean() >= min_covisible:
            break
    view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
    pix01, valid0 = correspondence(view0, view1)
    pix10, valid1 = correspondence(view1, view0)
    planar = np.array([surface.planar for surface in scene.surfaces])

    def warp(pixels: np.ndarray) -> torch.Tensor:
        return pixels_to_normalized(torch.from_numpy(pixels), size).float()

    def image(view: View) -> torch.Tensor:
        return rgb_to_tensor(view.image)
    return {"image0": image(view0), "image1": image(view1), "warp0to1": warp(pix01), "warp1to0": warp(pix10),
            "valid0": torch.from_numpy(valid0), "valid1": torch.from_numpy(valid1),
            "plane0": torch.from_numpy(plane_ids(view0, planar)), "plane1": torch.from_numpy(plane_ids(view1, planar))}
