"""A small rendered scene with ground truth, and a ground-truth matcher for it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.synthetic.colmap_scenes import oracle_matches, orbit_cameras, render_views, write_scene
from pmatch_sfm.synthetic.rendering import View, sample_scene
from tests.conftest import textured_image


class Oracle:
    """Ground-truth matches of a rendered scene (0.3 px noise, 10% outliers); counts its calls."""

    def __init__(self, views: dict[str, View], num: int = 1200):
        self.views, self.num, self.calls = views, num, 0

    def __call__(self, pairs):
        out = []
        for a, b in pairs:
            self.calls += 1
            seed = sorted(self.views).index(a) * 100 + sorted(self.views).index(b)
            k0, k1, s, affine = oracle_matches(self.views[a], self.views[b], self.num,
                                               np.random.default_rng(seed), outlier_fraction=0.1)
            out.append(PairMatches(a, b, k0, k1, s, affine))
        return out


@pytest.fixture(scope="session")
def scene_views() -> list[View]:
    photos = [textured_image(256, 256, seed=s) for s in range(4)]
    scene = sample_scene(photos, np.random.default_rng(3), "boxes")
    return render_views(scene, orbit_cameras(6, (240, 320), arc_deg=60, elevation_wobble_deg=8))


@pytest.fixture
def scene_dir(tmp_path: Path, scene_views: list[View]) -> tuple[Path, Path, Oracle]:
    """``(image_dir, ground_truth_dir, oracle)`` of the scene written under ``tmp_path``."""
    image_dir, truth = write_scene(scene_views, tmp_path / "scene")
    names = sorted(p.name for p in image_dir.iterdir())
    return image_dir, truth, Oracle(dict(zip(names, scene_views, strict=True)))
