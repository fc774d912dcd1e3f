"""export-mvs on a ground-truth model of a rendered scene, with a ground-truth dense matcher."""

import cv2
import h5py
import numpy as np
import pycolmap
import pytest

from pmatch_sfm.matching.h5 import pair_key
from pmatch_sfm.model.spec import ModelSpec
from pmatch_sfm.sfm import export as export_module
from pmatch_sfm.sfm.export import ExportConfig, best_pairs, export_mvs, export_workspace
from pmatch_sfm.synthetic.colmap_scenes import model_with_points, write_scene
from pmatch_sfm.synthetic.rendering import correspondence


@pytest.fixture
def model_setup(tmp_path, scene_views):
    views = scene_views[:4]
    image_dir, _ = write_scene(views, tmp_path / "scene")
    names = sorted(p.name for p in image_dir.iterdir())
    model = model_with_points(views, names, 300, np.random.default_rng(0))
    (tmp_path / "model").mkdir()
    model.write(str(tmp_path / "model"))
    by_name = dict(zip(names, views, strict=True))

    def oracle_dense(path0, path1):
        v0, v1 = by_name[path0.name], by_name[path1.name]
        (w01, c01), (w10, c10) = correspondence(v0, v1), correspondence(v1, v0)
        return w01, c01.astype(np.float32), w10, c10.astype(np.float32)
    return tmp_path / "model", image_dir, oracle_dense


def test_workspace_ply_and_dense_correspondences_agree_with_the_model(model_setup, tmp_path):
    model_dir, image_dir, oracle_dense = model_setup
    summary = export_mvs(model_dir, image_dir, tmp_path / "mvs", oracle_dense, pairs_per_image=1)
    workspace = pycolmap.Reconstruction(str(tmp_path / "mvs" / "sparse"))
    assert all(c.model == pycolmap.CameraModelId.PINHOLE for c in workspace.cameras.values())
    assert all((tmp_path / "mvs" / "images" / im.name).is_file() for im in workspace.images.values())
    assert (tmp_path / "mvs" / "stereo" / "patch-match.cfg").is_file()
    header = (tmp_path / "mvs" / "sparse_points.ply").read_bytes()[:400].decode("ascii", "replace")
    assert header.startswith("ply") and f"element vertex {workspace.num_points3D()}" in header
    assert summary["dense_pairs"] >= 2
    checked = 0
    with h5py.File(tmp_path / "mvs" / "dense_correspondences.h5", "r") as f:
        for name0, name1, _ in best_pairs(workspace, 1):
            group = f[pair_key(name0, name1)]
            warp, certainty = group["warp0to1"][()], group["certainty0to1"][()]
            assert warp.shape == (240, 320, 2) and certainty.shape == (240, 320)
            image0, image1 = workspace.find_image_with_name(name0), workspace.find_image_with_name(name1)
            ids1 = {p.point3D_id: np.asarray(p.xy) for p in image1.points2D if p.has_point3D()}
            for point in image0.points2D:
                if point.has_point3D() and point.point3D_id in ids1:
                    # Points sampled at image 0's pixel centres: the warp there is exact.
                    col, row = (np.asarray(point.xy) - 0.5).round().astype(int)
                    on_centre = np.abs(np.asarray(point.xy) - 0.5 - [col, row]).max() < 1e-6
                    if on_centre and certainty[row, col] > 0.5:
                        assert np.linalg.norm(warp[row, col] - ids1[point.point3D_id]) < 0.1
                        checked += 1
    assert checked > 50


def test_missing_model_or_images_are_explained(model_setup, tmp_path):
    model_dir, image_dir, _ = model_setup
    with pytest.raises(FileNotFoundError, match="not a COLMAP model"):
        export_mvs(tmp_path, image_dir, tmp_path / "mvs", None)
    with pytest.raises(FileNotFoundError, match="model images are not under"):
        export_mvs(model_dir, tmp_path / "nowhere", tmp_path / "mvs", None)


def test_pmatch_dense_field_is_at_full_resolution(tmp_path, small_model):
    from pmatch_sfm.sfm.export import PMatchDense
    from tests.conftest import textured_image
    cv2.imwrite(str(tmp_path / "a.png"), textured_image(90, 130, seed=1))
    cv2.imwrite(str(tmp_path / "b.png"), textured_image(70, 100, seed=2))
    warp01, cert01, warp10, cert10 = PMatchDense(small_model)(tmp_path / "a.png", tmp_path / "b.png")
    assert warp01.shape == (90, 130, 2) and cert01.shape == (90, 130)
    assert warp10.shape == (70, 100, 2) and cert10.shape == (70, 100)
    assert ((cert01 >= 0) & (cert01 <= 1)).all()


def test_export_and_localize_commands_run_on_a_reconstruct_folder(scene_dir, tmp_path, small_model, capsys):
    from pmatch_sfm.cli import main
    from pmatch_sfm.sfm.reconstruct import reconstruct
    image_dir, _, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "run", matcher=oracle)
    assert main(["export-mvs", str(tmp_path / "run"), "-o", str(tmp_path / "mvs"), "--pairs-per-image", "0"]) == 0
    assert "workspace for 6 images" in capsys.readouterr().out
    assert (tmp_path / "mvs" / "sparse_points.ply").is_file()
    # Localization wiring with random weights: it runs end to end and reports what it could not do.
    small_model.save_checkpoint(tmp_path / "random.pth")
    queries = tmp_path / "queries"
    queries.mkdir()
    (queries / "q.jpg").write_bytes((image_dir / "view_01.jpg").read_bytes())
    code = main(["localize", "--model", str(tmp_path / "run" / "sparse" / "0"), "--images", str(image_dir),
                 "--queries", str(queries), "-o", str(tmp_path / "poses.txt"), "--top-k", "1",
                 "--num-matches", "300", "--weights", str(tmp_path / "random.pth")])
    assert code in (0, 1)
    assert "queries localized" in capsys.readouterr().out
    assert (tmp_path / "poses.json").is_file()
    (tmp_path / "not_a_model").mkdir()
    assert main(["localize", "--model", str(tmp_path / "not_a_model"), "--images", str(image_dir), "--queries",
                 str(queries), "-o", str(tmp_path / "p.txt"), "--weights", str(tmp_path / "random.pth")]) == 2
    assert "not a COLMAP model" in capsys.readouterr().err


def test_export_workspace_checks_the_source_first_and_loads_weights_only_for_dense_pairs(model_setup, tmp_path,
                                                                                         monkeypatch):
    model_dir, image_dir, oracle_dense = model_setup
    loaded = []
    monkeypatch.setattr(ModelSpec, "load", lambda spec: loaded.append(spec) or "model")
    monkeypatch.setattr(export_module, "PMatchDense", lambda model: oracle_dense)
    with pytest.raises(FileNotFoundError, match="not a COLMAP model"):
        export_workspace(tmp_path / "scene", tmp_path / "never", image_dir)
    assert not (tmp_path / "never").exists() and loaded == []
    summary = export_workspace(model_dir, tmp_path / "sparse_only", image_dir, ExportConfig(pairs_per_image=0))
    assert loaded == [] and "dense_pairs" not in summary and summary["images"] == 4
    summary = export_workspace(model_dir, tmp_path / "mvs", image_dir, ExportConfig(1, ModelSpec(weights="w")))
    assert loaded == [ModelSpec(weights="w")] and summary["dense_pairs"] > 0
    assert (tmp_path / "mvs" / "dense_correspondences.h5").is_file()
