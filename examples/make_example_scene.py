"""Regenerate the bundled SfM example scene (needs scikit-image; the outputs are committed).

Eight 480x640 views on a 70-degree arc around a rendered "boxes" scene (a textured floor, a back
wall and boxes; :mod:`pmatch_sfm.synthetic.rendering`), textured only with scikit-image photos
of the benchmark split (rocket, chelsea, coffee: public domain / CC0), which no training set of this
project uses. Writes ``scene/images/view_NN.jpg`` (with the focal length in EXIF) and the true
cameras as a COLMAP text model in ``scene/ground_truth``.

    python examples/make_example_scene.py
"""

from pathlib import Path

import numpy as np
from skimage import data

from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
from pmatch_sfm.synthetic.rendering import sample_scene

HERE = Path(__file__).resolve().parent / "scene"
SEED = 3


def main() -> None:
    photos = [data.rocket(), data.chelsea(), data.coffee()]
    scene = sample_scene(photos, np.random.default_rng(SEED), "boxes")
    cameras = orbit_cameras(8, (480, 640), arc_deg=70, elevation_wobble_deg=8)
    image_dir, truth_dir = write_scene(render_views(scene, cameras), HERE)
    print(f"wrote {image_dir} and {truth_dir}")


if __name__ == "__main__":
    main()
