"""The suites' data: the scene of another renderer as the SfM suite reads it, and what is missing, named."""

import numpy as np
import pycolmap
import pytest

from pmatch_sfm.benchmarks.data import PYRENDER_SCENE, pyrender_ground_truth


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


def test_missing_data_is_named_with_what_to_install_before_any_work(tmp_path, monkeypatch):
    from pmatch_sfm.benchmarks import data
    from pmatch_sfm.benchmarks.config import BenchmarkConfig

    monkeypatch.setattr(data, "GRAF", (tmp_path / "graf1.png", tmp_path / "graf3.png", tmp_path / "H1to3p.xml"))
    monkeypatch.setattr(data, "EXAMPLE_SCENE", tmp_path / "scene")
    monkeypatch.setattr(data.importlib.util, "find_spec", lambda name: None)  # no scikit-image
    with pytest.raises(data.MissingBenchmarkData) as error:
        data.check_data(BenchmarkConfig(suites=("real", "sfm", "speed"), quick=True))
    message = str(error.value)
    assert 'scikit-image (pip install -e ".[bench]") for the real and speed suites' in message
    assert "apt-get install -y opencv-doc" in message and str(tmp_path / "scene") in message
    with pytest.raises(data.MissingBenchmarkData, match="opencv-doc"):
        data.graf_pair()
    with pytest.raises(FileNotFoundError, match="nowhere"):
        data.check_data(BenchmarkConfig(suites=("homography",), photos=str(tmp_path / "nowhere")))


def test_the_config_refuses_what_cannot_run():
    from pmatch_sfm.benchmarks.config import BenchmarkConfig

    for bad, message in ((dict(suites=("real", "poses")), "unknown suite.*'poses'"),
                         (dict(methods=("pmatch", "superpoint")), "unknown method 'superpoint'"),
                         (dict(methods=("sift", "sift")), "twice"), (dict(pose_pairs=0), "pose_pairs"),
                         (dict(megadepth=("root",)), "scene-info"), (dict(suites=()), "nothing to run")):
        with pytest.raises(ValueError, match=message):
            BenchmarkConfig(**bad)
