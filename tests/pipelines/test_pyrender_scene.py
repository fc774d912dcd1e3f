"""The scene of another renderer, as the SfM suite reads it: images and true cameras agree."""

import numpy as np
import pycolmap

from pipelines.benchmark import PYRENDER_SCENE, pyrender_ground_truth


def test_the_committed_scene_has_a_camera_for_every_image_and_points_project_in_front(tmp_path):
    truth, params = pyrender_ground_truth(tmp_path / "truth")
    model = pycolmap.Reconstruction(str(truth))
    names = sorted(p.name for p in (PYRENDER_SCENE / "images").iterdir())
    assert len(names) == 12 and sorted(im.name for im in model.images.values()) == names
    assert [float(v) for v in params.split(",")] == [600.0, 600.0, 320.0, 240.0]
    target = np.array([0.0, 0.8, 0.7])  # the point every view looks at projects near the image centre
    for image in model.images.values():
        in_camera = image.cam_from_world() * target
        assert in_camera[2] > 0
        assert np.linalg.norm(model.cameras[image.camera_id].img_from_cam(in_camera[None])[0] - [320, 240]) < 1.0
