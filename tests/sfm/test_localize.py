"""Localization of held-out views of a rendered scene against a ground-truth model."""

import json

import numpy as np
import pycolmap
import pytest

from pmatch_sfm.matching.dense import DenseMatchingConfig
from pmatch_sfm.model.spec import ModelSpec
from pmatch_sfm.sfm import localize as localize_module
from pmatch_sfm.sfm.cameras import format_camera, read_intrinsics
from pmatch_sfm.sfm.localize import LocalizeConfig, localize, localize_queries, register_queries
from pmatch_sfm.sfm.poses import evaluate_poses, read_poses, write_poses
from pmatch_sfm.synthetic.colmap_scenes import model_with_points, write_scene
from tests.sfm.conftest import Oracle
from tests.sfm.test_cli_failures import one_line_error
from tests.sfm.test_inputs_untouched import checksums


@pytest.fixture
def localization_setup(tmp_path, scene_views):
    """Model of views 0, 2, 4 (exact points); queries 1, 3, 5 with their true poses."""
    model_views, query_views = scene_views[0::2], scene_views[1::2]
    image_dir, _ = write_scene(model_views, tmp_path / "model_scene", prefix="db")
    query_dir, query_truth = write_scene(query_views, tmp_path / "query_scene", prefix="query")
    names = sorted(p.name for p in image_dir.iterdir())
    model = model_with_points(model_views, names, 400, np.random.default_rng(0))
    (tmp_path / "model").mkdir()
    model.write(str(tmp_path / "model"))
    views = {str(image_dir / n): v for n, v in zip(names, model_views, strict=True)}
    queries = sorted(query_dir.iterdir())
    views |= {str(q): v for q, v in zip(queries, query_views, strict=True)}
    intrinsics = tmp_path / "intrinsics.txt"
    intrinsics.write_text("".join(f"{q.name} PINHOLE 320 240 {v.camera.K[0, 0]} {v.camera.K[1, 1]} 160 120\n"
                                  for q, v in zip(queries, query_views, strict=True)))
    truth = {q.name: (v.camera.R, v.camera.t) for q, v in zip(queries, query_views, strict=True)}
    return tmp_path / "model", image_dir, queries, Oracle(views), read_intrinsics(intrinsics), truth


def constant_descriptors(paths):
    return np.ones((len(paths), 4))


def test_held_out_views_are_localized_at_their_true_poses(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, intrinsics, truth = localization_setup
    results = localize(model_dir, image_dir, queries, tmp_path / "poses.txt", oracle, constant_descriptors,
                       LocalizeConfig(top_k=3), intrinsics=intrinsics)
    assert all(r.failure is None for r in results)
    metrics = evaluate_poses(read_poses(tmp_path / "poses.txt"), truth, thresholds=((0.05, 0.5),))
    assert metrics["recall@0.05m,0.5deg"] == 100.0
    assert metrics["median_rotation_error_deg"] < 0.1
    log = json.loads((tmp_path / "poses.json").read_text())
    assert [entry["name"] for entry in log] == [q.name for q in queries]
    assert all(entry["inliers"] >= 12 and len(entry["retrieved"]) == 3 for entry in log)
    # --register: the queries join a copy of the model with their observations.
    grown = register_queries(model_dir, results, tmp_path / "registered")
    assert grown.num_reg_images() == 6
    query_image = grown.find_image_with_name(queries[0].name)
    assert query_image.num_points3D > 12


def test_covisibility_clustering_gives_the_same_poses(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, intrinsics, truth = localization_setup
    localize(model_dir, image_dir, queries, tmp_path / "poses.txt", oracle, constant_descriptors,
             LocalizeConfig(top_k=3, covisibility_clustering=True), intrinsics=intrinsics)
    metrics = evaluate_poses(read_poses(tmp_path / "poses.txt"), truth, thresholds=((0.05, 0.5),))
    assert metrics["recall@0.05m,0.5deg"] == 100.0


def test_query_without_overlap_is_reported_never_given_a_pose(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, intrinsics, truth = localization_setup

    def nothing_matches(pairs):
        from pmatch_sfm.matching.types import PairMatches
        empty = np.zeros((0, 2), np.float32)
        return [PairMatches(a, b, empty, empty, np.zeros(0, np.float32)) for a, b in pairs]
    results = localize(model_dir, image_dir, queries[:1], tmp_path / "poses.txt", nothing_matches,
                       constant_descriptors, intrinsics=intrinsics)
    assert results[0].qvec is None and "no match" in results[0].failure
    assert (tmp_path / "poses.txt").read_text() == ""
    metrics = evaluate_poses({}, truth)
    assert metrics["localized"] == 0 and metrics["recall@5m,10deg"] == 0.0


def test_bad_inputs_are_explained(tmp_path, localization_setup):
    model_dir, image_dir, queries, oracle, intrinsics, _ = localization_setup
    with pytest.raises(FileNotFoundError, match="not a COLMAP model"):
        localize(tmp_path, image_dir, queries, tmp_path / "p.txt", oracle, constant_descriptors)
    with pytest.raises(FileNotFoundError, match="model images are not under"):
        localize(model_dir, tmp_path, queries, tmp_path / "p.txt", oracle, constant_descriptors)
    bad = tmp_path / "bad.txt"
    bad.write_text("q.jpg PINHOLE 320 240 300 300 160\n")
    with pytest.raises(ValueError, match="bad.txt:1: PINHOLE takes 4 parameters"):
        read_intrinsics(bad)
    bad.write_text("q.jpg FANCY 320 240 300\n")
    with pytest.raises(ValueError, match="bad.txt:1"):
        read_intrinsics(bad)
    with pytest.raises(ValueError, match="no intrinsics for query"):
        localize(model_dir, image_dir, queries, tmp_path / "p.txt", oracle, constant_descriptors,
                 intrinsics={"other.jpg": pycolmap.Camera()})


def test_poses_file_round_trip(tmp_path):
    from pmatch_sfm.sfm.localize import QueryResult
    result = QueryResult("a.jpg", qvec=[0.9238795, 0.0, 0.3826834, 0.0], tvec=[1.0, 2.0, 3.0])
    poses = read_poses(write_poses(tmp_path / "p.txt", [result, QueryResult("failed.jpg")]))
    assert list(poses) == ["a.jpg"]
    rotation, t = poses["a.jpg"]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
    assert abs(np.rad2deg(np.arccos((np.trace(rotation) - 1) / 2)) - 45.0) < 1e-4
    np.testing.assert_allclose(t, [1, 2, 3])


def test_random_correspondences_get_no_pose_and_the_log_says_why(localization_setup, tmp_path):
    """What an unrelated photo or a noise image gives: matches that tie to model points at random."""
    from pmatch_sfm.matching.types import PairMatches
    model_dir, image_dir, queries, _, intrinsics, _ = localization_setup

    def random_matcher(pairs):
        rng = np.random.default_rng(0)
        out = []
        for a, b in pairs:
            query_points, model_points = (rng.random((2, 5000, 2)) * [320, 240]).astype(np.float32)
            out.append(PairMatches(a, b, query_points, model_points, rng.random(5000).astype(np.float32)))
        return out
    results = localize(model_dir, image_dir, queries, tmp_path / "poses.txt", random_matcher, constant_descriptors,
                       LocalizeConfig(top_k=3), intrinsics=intrinsics)
    assert all(r.qvec is None for r in results)
    assert (tmp_path / "poses.txt").read_text() == ""
    log = json.loads((tmp_path / "poses.json").read_text())
    assert all(entry["correspondences"] > 500 and entry["inliers"] >= 12 for entry in log)  # RANSAC found a pose
    assert all(entry["failure"].startswith("only") for entry in log)  # ... which the evidence does not support


def test_each_acceptance_threshold_rejects_on_its_own(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, intrinsics, _ = localization_setup
    strict = {"min_inliers": (10_000, "inliers (at least 10000"), "min_inlier_ratio": (0.99, "are inliers"),
              "min_coverage": (0.95, "of the image grid"), "max_reprojection_error": (0.01, "reprojection error")}
    for name, (value, said) in strict.items():
        results = localize(model_dir, image_dir, queries[:1], tmp_path / "poses.txt", oracle, constant_descriptors,
                           LocalizeConfig(top_k=3, **{name: value}), intrinsics=intrinsics)
        assert results[0].qvec is None and said in results[0].failure, name


def test_localize_queries_checks_first_then_retrieves_matches_registers_and_evaluates(localization_setup, tmp_path,
                                                                                      monkeypatch):
    model_dir, image_dir, queries, oracle, _, truth = localization_setup
    loaded, matching, caches = [], [], []
    monkeypatch.setattr(ModelSpec, "load", lambda spec: loaded.append(spec) or "model")
    monkeypatch.setattr(localize_module, "PMatchPairMatcher",
                        lambda model, root, config: matching.append(config) or oracle)
    monkeypatch.setattr(localize_module, "global_descriptors",
                        lambda model, root, names, cache: caches.append(cache) or np.ones((len(names), 4)))
    truth_file = tmp_path / "truth.txt"
    truth_file.write_text("".join(
        " ".join([name, *(f"{v:.12g}" for v in (q[3], q[0], q[1], q[2], *t))]) + "\n"
        for name, (r, t) in truth.items() for q in [pycolmap.Rotation3d(r).quat]))
    (tmp_path / "file").write_text("")
    output, registered = tmp_path / "out" / "poses.txt", tmp_path / "registered"
    options = {"intrinsics": tmp_path / "intrinsics.txt", "ground_truth": truth_file, "thresholds": ((0.05, 0.5),)}
    with pytest.raises(ValueError, match="--register"):
        localize_queries(model_dir, image_dir, queries[0].parent, output, register=tmp_path / "file", **options)
    assert loaded == []  # the arguments are checked before the weights load
    seen = []
    config = LocalizeConfig(top_k=3, matching=DenseMatchingConfig(num_matches=500), model=ModelSpec(weights="w"))
    run = localize_queries(model_dir, image_dir, queries[0].parent, output, config, register=registered,
                           on_localized=lambda results: seen.append((len(results), any(registered.iterdir()))),
                           **options)
    assert loaded == [ModelSpec(weights="w")] and matching[0].num_matches == 500
    assert caches == [tmp_path / "out" / "poses_descriptors.h5"] * 2  # model images, then queries
    assert seen == [(3, False)]  # reported before the registration
    assert run.localized == 3 and [r.name for r in run.results] == [q.name for q in queries]
    assert run.poses == output and run.log == output.with_suffix(".json") and run.log.is_file()
    assert run.registered == registered and pycolmap.Reconstruction(str(registered)).num_reg_images() == 6
    assert run.metrics["recall@0.05m,0.5deg"] == 100.0 and run.metrics["localized"] == 3


def without_exif(paths, folder):
    """Copies of ``paths`` in ``folder`` re-encoded by OpenCV, which writes no EXIF."""
    import cv2
    folder.mkdir()
    for path in paths:
        cv2.imwrite(str(folder / path.name), cv2.imread(str(path)))
    return sorted(folder.iterdir())


def test_without_a_known_focal_length_it_is_estimated_with_the_pose(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, _, truth = localization_setup
    stripped = without_exif(queries, tmp_path / "stripped")
    oracle.views |= {str(s): oracle.views[str(q)] for s, q in zip(stripped, queries, strict=True)}
    assert pycolmap.infer_camera_from_image(str(stripped[0])).params[0] == 384  # the guess: 1.2 * 320, 20% off
    results = localize(model_dir, image_dir, stripped, tmp_path / "poses.txt", oracle, constant_descriptors,
                       LocalizeConfig(top_k=3))
    metrics = evaluate_poses(read_poses(tmp_path / "poses.txt"), truth, thresholds=((0.05, 0.5),))
    assert metrics["recall@0.05m,0.5deg"] == 100.0
    log = json.loads((tmp_path / "poses.json").read_text())
    assert [entry["intrinsics"] for entry in log] == ["estimated"] * 3 == [r.intrinsics for r in results]
    for entry in log:  # the estimated camera is logged: SIMPLE_RADIAL 320 240 f cx cy k, the true f being 320
        model, width, height, focal, *_ = entry["camera"].split()
        assert (model, width, height) == ("SIMPLE_RADIAL", "320", "240") and abs(float(focal) - 320) < 3


def test_exif_focal_lengths_are_recognised_and_given_intrinsics_held_fixed(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, intrinsics, _ = localization_setup
    assert localize_module.query_camera(queries[0], queries[0].name, None, None)[1] == "exif"
    shared = read_intrinsics(tmp_path / "intrinsics.txt")[queries[0].name]
    assert localize_module.query_camera(queries[0], queries[0].name, None, shared)[1] == "given"
    results = localize(model_dir, image_dir, queries[:1], tmp_path / "poses.txt", oracle, constant_descriptors,
                       LocalizeConfig(top_k=3), intrinsics=intrinsics)
    assert results[0].intrinsics == "given" and results[0].qvec is not None
    assert format_camera(results[0].camera) == format_camera(intrinsics[queries[0].name])


def test_summary_line_says_how_many_queries_had_estimated_intrinsics(tmp_path):
    from pmatch_sfm.cli.summaries import localization_line
    from pmatch_sfm.sfm.localize import QueryResult
    pose = {"qvec": [1.0, 0.0, 0.0, 0.0], "tvec": [0.0, 0.0, 0.0]}
    results = [QueryResult("a.jpg", intrinsics="estimated", **pose), QueryResult("b.jpg", intrinsics="exif", **pose),
               QueryResult("c.jpg", intrinsics="estimated")]
    line = localization_line(results, tmp_path / "poses.txt")
    assert line.startswith("2/3 queries localized (2 with estimated intrinsics: no focal length given or in EXIF)")
    assert "estimated" not in localization_line(results[1:2], tmp_path / "poses.txt")


@pytest.fixture
def no_weights(monkeypatch):
    """Fails a test that gets as far as loading the weights."""
    def load(spec):
        raise AssertionError("the weights were loaded before the arguments were checked")
    monkeypatch.setattr(ModelSpec, "load", load)


def localize_cli(model_dir, image_dir, query_dir, output, *options):
    from pmatch_sfm.cli import main
    try:
        return main(["localize", "--model", str(model_dir), "--images", str(image_dir), "--queries", str(query_dir),
                     "-o", str(output), *map(str, options)])
    except SystemExit as stop:  # argparse's usage errors
        return stop.code


@pytest.mark.parametrize(("option", "where"), [
    ("--register", "{model}"), ("--register", "{model}/grown"), ("--register", "{images}"),
    ("--register", "{link}"), ("-o", "{model}/poses.txt"), ("-o", "{images}/poses.txt"),
    ("-o", "{queries}/sub/poses.txt"), ("--register", "{queries}/grown")])
def test_outputs_never_write_into_an_input_folder(localization_setup, tmp_path, no_weights, capsys, option, where):
    model_dir, image_dir, queries, *_ = localization_setup
    (tmp_path / "link").symlink_to(model_dir)
    path = where.format(model=model_dir, images=image_dir, queries=queries[0].parent, link=tmp_path / "link")
    before = sorted(p.name for p in model_dir.iterdir())
    output, register = (path, []) if option == "-o" else (tmp_path / "out" / "poses.txt", [option, path])
    code = localize_cli(model_dir, image_dir, queries[0].parent, output, *register)
    assert code == 2 and f"{option} {path}" in one_line_error(capsys)
    assert sorted(p.name for p in model_dir.iterdir()) == before
    assert not (queries[0].parent / "sub").exists() and not (tmp_path / "out").exists()


def test_the_poses_file_never_replaces_the_ground_truth_or_the_intrinsics(localization_setup, tmp_path, no_weights,
                                                                         capsys):
    model_dir, image_dir, queries, *_ = localization_setup
    for name in ("truth.txt", "truth.json"):
        (tmp_path / name).write_text("")
    for output, given in ((tmp_path / "truth.txt", ["--ground-truth", tmp_path / "truth.txt"]),
                          (tmp_path / "truth.txt", ["--ground-truth", tmp_path / "truth.json"]),  # the log's name
                          (tmp_path / "intrinsics.txt", ["--intrinsics", tmp_path / "intrinsics.txt"])):
        before = checksums(tmp_path)
        assert localize_cli(model_dir, image_dir, queries[0].parent, output, *given) == 2
        assert "would replace" in one_line_error(capsys)
        assert checksums(tmp_path) == before
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "poses.txt").symlink_to(image_dir / "notes.txt")  # writing would follow the link
    assert localize_cli(model_dir, image_dir, queries[0].parent, tmp_path / "out" / "poses.txt") == 2
    assert "is a symbolic link to" in one_line_error(capsys)
    assert not (image_dir / "notes.txt").exists()


@pytest.mark.parametrize(("camera", "said"), [
    ("PINHOLE 320 240 nan 320 160 120", "camera parameters must be finite and focal lengths positive"),
    ("PINHOLE 320 240 -300 320 160 120", "camera parameters must be finite and focal lengths positive"),
    ("PINHOLE 320 240 320 320 inf 120", "camera parameters must be finite and focal lengths positive"),
    ("PINHOLE 640 480 640 640 320 240", "the camera of query query_00.jpg is 640x480 but the image is 320x240"),
    ("PINHOLE 320", "expected 'MODEL WIDTH HEIGHT params...', got 'PINHOLE 320'"),
    ("PINHOLE 320 2x0 320 320 160 120", "expected 'MODEL WIDTH HEIGHT params...' with an integer size"),
    ("FANCY 320 240 320", "unknown camera model 'FANCY'; use one of COLMAP's: SIMPLE_PINHOLE, PINHOLE")])
def test_a_bad_camera_is_refused_before_the_weights_load(localization_setup, tmp_path, no_weights, capsys, camera,
                                                         said):
    model_dir, image_dir, queries, *_ = localization_setup
    assert localize_cli(model_dir, image_dir, queries[0].parent, tmp_path / "poses.txt", "--camera", camera) == 2
    assert f"--camera: {said}" in one_line_error(capsys)


def test_intrinsics_of_another_size_or_missing_are_refused_before_the_weights_load(localization_setup, tmp_path,
                                                                                   no_weights, capsys):
    model_dir, image_dir, queries, *_ = localization_setup
    lines = (tmp_path / "intrinsics.txt").read_text().splitlines()
    file = tmp_path / "bad.txt"
    file.write_text("\n".join([lines[0], lines[1].replace("320 240", "640 480", 1)]))
    assert localize_cli(model_dir, image_dir, queries[0].parent, tmp_path / "poses.txt", "--intrinsics", file) == 2
    assert "--intrinsics: the camera of query query_01.jpg is 640x480 but the image is 320x240" in \
        one_line_error(capsys)
    file.write_text(lines[0])
    assert localize_cli(model_dir, image_dir, queries[0].parent, tmp_path / "poses.txt", "--intrinsics", file) == 2
    assert "no intrinsics for query query_01.jpg" in one_line_error(capsys)


@pytest.mark.parametrize("options", [("--match-radius", "inf"), ("--match-radius", "nan"), ("--match-radius", "0"),
                                     ("--top-k", "0"), ("--num-matches", "0"), ("--thresholds", "nan,2"),
                                     ("--thresholds", "0.25,-2"), ("--thresholds", "")])
def test_numeric_options_out_of_range_are_refused_before_any_work(localization_setup, tmp_path, no_weights, capsys,
                                                                  options):
    model_dir, image_dir, queries, *_ = localization_setup
    assert localize_cli(model_dir, image_dir, queries[0].parent, tmp_path / "out" / "poses.txt", *options) == 2
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("field", ["match_radius", "ransac_max_error", "max_reprojection_error", "min_inlier_ratio",
                                   "min_coverage"])
def test_config_refuses_nan_thresholds(field):
    with pytest.raises(ValueError, match=field):
        LocalizeConfig(**{field: float("nan")})


def test_query_named_as_a_model_image_is_told_to_rename_or_move_it(localization_setup, tmp_path):
    model_dir, image_dir, queries, oracle, *_ = localization_setup
    clash = image_dir / "db_00.jpg"
    with pytest.raises(ValueError, match="put them in a subfolder of --queries"):
        localize(model_dir, image_dir, [clash], tmp_path / "poses.txt", oracle, constant_descriptors,
                 query_root=image_dir)
