"""Image discovery and the image formats users bring."""

import cv2
import numpy as np
import pycolmap
import pytest

from pmatch_sfm.matching.dense import DenseMatchingConfig, PMatchPairMatcher
from pmatch_sfm.sfm.database import camera_batches, import_image_set
from pmatch_sfm.sfm.image_set import CameraConfig, discover_images
from pmatch_sfm.synthetic.colmap_scenes import with_exif
from tests.conftest import textured_image
from tests.crafted_images import claims_of_every_format, png_claiming


@pytest.fixture
def mixed_folder(tmp_path):
    """Images of every awkward kind, in nested folders with non-ASCII names."""
    root = tmp_path / "images"
    (root / "a").mkdir(parents=True)
    (root / "b" / "ünïcode").mkdir(parents=True)
    rgb = textured_image(96, 128, seed=0)
    cv2.imwrite(str(root / "a" / "same.png"), rgb[..., ::-1])
    cv2.imwrite(str(root / "b" / "same.png"), rgb[..., ::-1])  # same file name in another folder
    cv2.imwrite(str(root / "b" / "ünïcode" / "grey.png"), rgb[..., 0])
    cv2.imwrite(str(root / "rgba.png"), np.dstack([rgb[..., ::-1], np.full(rgb.shape[:2], 255, np.uint8)]))
    cv2.imwrite(str(root / "deep.tif"), (rgb[..., ::-1].astype(np.uint16) * 257))
    ok, jpeg = cv2.imencode(".jpg", rgb[..., ::-1])
    (root / "rotated.jpg").write_bytes(with_exif(jpeg.tobytes(), orientation=6))
    cv2.imwrite(str(root / "huge.jpg"), cv2.resize(rgb[..., ::-1], (4000, 3000)))
    cv2.imwrite(str(root / "tiny.png"), rgb[:8, :8])
    (root / "broken.jpg").write_bytes(jpeg.tobytes()[:200])
    (root / "notes.txt").write_text("not an image")
    return root


def test_discovery_keeps_nested_names_and_reports_bad_files(mixed_folder):
    images = discover_images(mixed_folder)
    assert images.names == ["a/same.png", "b/same.png", "b/ünïcode/grey.png", "deep.tif", "huge.jpg", "rgba.png",
                            "rotated.jpg"]
    assert set(images.skipped) == {"broken.jpg", "tiny.png"}
    assert "too small" in images.skipped["tiny.png"]
    assert images.sizes["huge.jpg"] == (3000, 4000)
    # EXIF orientation is ignored by OpenCV's unchanged decoding and by COLMAP alike: same size.
    assert images.sizes["rotated.jpg"] == (96, 128)


def test_huge_header_claims_are_skipped_without_decoding_and_the_rest_is_read(tmp_path, monkeypatch):
    root = tmp_path / "images"
    root.mkdir()
    cv2.imwrite(str(root / "ok.png"), textured_image(96, 128))
    for name, data in claims_of_every_format(50000, 50000).items():
        (root / name).write_bytes(data)
    decoded = []
    imdecode = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda data, flags: decoded.append(data.size) or imdecode(data, flags))
    images = discover_images(root)
    assert images.names == ["ok.png"] and decoded == [(root / "ok.png").stat().st_size]
    assert set(images.skipped.values()) == {"50000x50000 pixels is over the limit of 50 MP (--max-image-pixels)"}
    assert len(images.skipped) == len(claims_of_every_format(1, 1))


def test_a_lowered_pixel_limit_skips_real_images_over_it(tmp_path):
    root = tmp_path / "images"
    root.mkdir()
    cv2.imwrite(str(root / "small.png"), textured_image(96, 128))
    cv2.imwrite(str(root / "large.jpg"), textured_image(200, 300))
    images = discover_images(root, max_pixels=50_000)
    assert images.names == ["small.png"] and images.sizes["small.png"] == (96, 128)
    assert images.skipped == {"large.jpg": "300x200 pixels is over the limit of 0.05 MP (--max-image-pixels)"}


def test_decoding_errors_are_skip_reasons(tmp_path):
    root = tmp_path / "images"
    root.mkdir()
    (root / "huge.png").write_bytes(png_claiming(50000, 50000))  # OpenCV raises (its own limit)
    images = discover_images(root, max_pixels=None)
    assert images.names == [] and images.skipped["huge.png"].startswith("could not decode it as an image (OpenCV: ")


def test_colmap_reads_every_image_at_the_size_we_match_it(mixed_folder, tmp_path):
    images = discover_images(mixed_folder)
    ids = import_image_set(tmp_path / "database.db", images, CameraConfig(mode="per-image"))
    assert sorted(ids) == images.names


@pytest.fixture
def two_cameras(tmp_path):
    """Three 96x128 JPEGs with the same EXIF focal length, one with another, two 80x120 PNGs without."""
    root = tmp_path / "cameras"
    root.mkdir()
    for index, focal in enumerate([28, 28, 28, 50]):
        ok, jpeg = cv2.imencode(".jpg", textured_image(96, 128, seed=index))
        (root / f"exif_{index}.jpg").write_bytes(with_exif(jpeg.tobytes(), focal_35mm=focal))
    for index in range(2):
        cv2.imwrite(str(root / f"plain_{index}.png"), textured_image(80, 120, seed=10 + index))
    return root


def _cameras_of(database) -> dict[str, tuple[int, float]]:
    """Image name -> (camera id, focal length) in a database."""
    with pycolmap.Database.open(str(database)) as db:
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        return {i.name: (i.camera_id, float(cameras[i.camera_id].params[0])) for i in db.read_all_images()}


def test_auto_cameras_are_shared_by_images_of_one_size_and_focal_length(two_cameras, tmp_path):
    images = discover_images(two_cameras)
    assert [names for _, names in camera_batches(images, CameraConfig())] == [
        ["exif_0.jpg", "exif_1.jpg", "exif_2.jpg"], ["exif_3.jpg"], ["plain_0.png", "plain_1.png"]]
    import_image_set(tmp_path / "auto.db", images, CameraConfig())
    cameras = _cameras_of(tmp_path / "auto.db")
    assert len({camera for camera, _ in cameras.values()}) == 3
    assert cameras["exif_0.jpg"] == cameras["exif_2.jpg"] and cameras["plain_0.png"] == cameras["plain_1.png"]
    assert cameras["exif_3.jpg"][1] > 1.5 * cameras["exif_0.jpg"][1]  # 50 mm against 28 mm, from EXIF
    import_image_set(tmp_path / "per-image.db", images, CameraConfig(mode="per-image"))
    assert len({camera for camera, _ in _cameras_of(tmp_path / "per-image.db").values()}) == 6


def test_every_format_can_be_matched_and_keypoints_land_in_original_pixels(mixed_folder, small_model):
    images = discover_images(mixed_folder)
    matcher = PMatchPairMatcher(small_model, mixed_folder,
                                DenseMatchingConfig(num_matches=200, threshold=0.0, working_size=64, max_load_side=256))
    names = images.names
    results = matcher([(names[i], names[(i + 1) % len(names)]) for i in range(len(names))])
    for result in results:
        for name, points in ((result.name0, result.keypoints0), (result.name1, result.keypoints1)):
            h, w = images.sizes[name]
            assert len(points) > 0
            assert (points >= 0).all() and (points[:, 0] <= w).all() and (points[:, 1] <= h).all()
    huge = next(r for r in results if r.name0 == "huge.jpg")
    assert huge.keypoints0[:, 0].max() > 1000  # scaled back from the 256 px copy to 4000 px


def test_bad_camera_settings_are_explained():
    from pmatch_sfm.sfm.database import reader_options
    with pytest.raises(ValueError, match="camera mode"):
        CameraConfig(mode="per-camera")
    with pytest.raises(ValueError, match="unknown camera model"):
        reader_options(CameraConfig(model="FISHEYE_9000"))
    with pytest.raises(ValueError, match="takes 4 parameters"):
        reader_options(CameraConfig(model="PINHOLE", params="500,320,240"))
    with pytest.raises(ValueError, match="comma-separated numbers"):
        reader_options(CameraConfig(model="PINHOLE", params="a,b,c,d"))


def test_global_descriptors_are_cached_and_rank_a_view_above_an_unrelated_image(tmp_path, small_model, monkeypatch):
    from pmatch_sfm.sfm import retrieval
    rgb = textured_image(96, 128, seed=0)
    cv2.imwrite(str(tmp_path / "a.png"), rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "b.png"), np.ascontiguousarray(rgb[..., ::-1][:, 4:]))  # a shifted crop
    cv2.imwrite(str(tmp_path / "c.png"), textured_image(96, 128, seed=9)[..., ::-1])
    names = ["a.png", "b.png", "c.png"]
    first = retrieval.global_descriptors(small_model, tmp_path, names, tmp_path / "cache.h5")
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), 1.0, rtol=1e-5)
    assert first[0] @ first[1] > first[0] @ first[2]
    monkeypatch.setattr(retrieval, "image_descriptor", lambda *a: pytest.fail("recomputed a cached descriptor"))
    np.testing.assert_array_equal(retrieval.global_descriptors(small_model, tmp_path, names, tmp_path / "cache.h5"),
                                  first)


def test_run_folders_inside_the_image_folder_are_not_searched(tmp_path):
    root = tmp_path / "images"
    for folder in (root / "a", root / "old_run" / "pictures", root / "b" / "nested_run"):
        folder.mkdir(parents=True)
    for path in (root / "a" / "1.png", root / "2.png", root / "old_run" / "pictures" / "top_view.png",
                 root / "b" / "nested_run" / "3.png"):
        cv2.imwrite(str(path), textured_image(96, 128, seed=len(str(path))))
    (root / "old_run" / "stages.json").write_text("{}")
    (root / "b" / "nested_run" / "stages.json").write_text("{}")
    assert discover_images(root).names == ["2.png", "a/1.png"]


def test_names_with_spaces_are_reconstructed(tmp_path, scene_views):
    from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct
    from pmatch_sfm.synthetic.colmap_scenes import write_scene
    from tests.sfm.conftest import Oracle
    image_dir, _ = write_scene(scene_views, tmp_path / "my scene")
    for path in image_dir.iterdir():
        path.rename(path.with_name(path.name.replace("_", " ")))
    names = sorted(p.name for p in image_dir.iterdir())
    summary = reconstruct(image_dir, tmp_path / "out", matcher=Oracle(dict(zip(names, scene_views, strict=True))))
    assert summary.registered_images == 6 and summary.skipped_images == {}
    assert (tmp_path / "out" / "pairs.txt").read_text().splitlines()[0] == "view 00.jpg\tview 01.jpg"
    with pytest.raises(ValueError, match="cannot hold names with spaces"):  # COLMAP's own pairs files
        reconstruct(image_dir, tmp_path / "sift", ReconstructConfig(matcher="sift"))
