"""End to end on a rendered scene with a ground-truth matcher; resume, shards and failures."""

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pycolmap
import pytest

from pmatch_sfm.cli import main
from pmatch_sfm.matching.dense import match_pairs, merge_match_files, shard_of
from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.sfm.mapping import MappingConfig
from pmatch_sfm.sfm.pairs import exhaustive_pairs
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, ReconstructionError, reconstruct
from pmatch_sfm.sfm.tracks import MergeConfig
from tests.conftest import textured_image
from tests.sfm.conftest import Oracle


def database_contents(path):
    """Keypoints per image name and matches per name pair, and the two-view configurations."""
    with pycolmap.Database.open(str(path)) as db:
        names = {image.image_id: image.name for image in db.read_all_images()}
        keypoints = {names[i]: db.read_keypoints(i) for i in names}
        pair_ids, matches = db.read_all_matches()
        pairs = {tuple(sorted(names[i] for i in pycolmap.pair_id_to_image_pair(p))): m
                 for p, m in zip(pair_ids, matches, strict=True)}
        configs = [g.config for g in db.read_two_view_geometries()[1]]
    return keypoints, pairs, configs


def test_oracle_scene_registers_every_image_at_the_true_poses(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    summary = reconstruct(image_dir, tmp_path / "out", ground_truth=truth, matcher=oracle)
    assert summary.registered_images == 6 and summary.unregistered == []
    assert summary.total.mean_track_length > 3.0
    assert summary.total.mean_reprojection_error < 1.0
    gt = summary.ground_truth
    assert gt["median_rotation_error_deg"] < 0.1
    assert gt["auc@5"] > 90
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["points"] == summary.total.points
    for picture in summary.pictures:
        assert cv2.imread(picture) is not None
    # Database: keypoints in COLMAP pixels (inside the images up to noise), matches index them, real geometries.
    keypoints, pairs, configs = database_contents(tmp_path / "out" / "database.db")
    assert len(pairs) == 15
    for (a, b), m in pairs.items():
        assert m.max(0)[0] < len(keypoints[a]) and m.max(0)[1] < len(keypoints[b])
    assert all(((k > -1) & (k < [321, 241])).all() for k in keypoints.values())  # oracle noise: 0.3 px
    undefined = pycolmap.TwoViewGeometryConfiguration.UNDEFINED
    assert configs and all(c != undefined for c in configs)


class Crash(RuntimeError):
    pass


def test_interrupted_run_resumes_without_redoing_pairs_and_gives_the_same_database(scene_dir, tmp_path):
    image_dir, _, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "reference", matcher=oracle)
    reference = database_contents(tmp_path / "reference" / "database.db")

    def crashing(pairs):
        if oracle.calls >= 22:  # 15 pairs for the reference, then 7 of the second run
            raise Crash
        return oracle(pairs)
    with pytest.raises(Crash):
        reconstruct(image_dir, tmp_path / "run", matcher=crashing)
    before = oracle.calls
    reconstruct(image_dir, tmp_path / "run", matcher=oracle)
    assert oracle.calls - before == 15 - 7  # only the pairs not stored
    keypoints, pairs, _ = database_contents(tmp_path / "run" / "database.db")
    assert keypoints.keys() == reference[0].keys()
    for name in keypoints:
        np.testing.assert_array_equal(keypoints[name], reference[0][name])
    for key in pairs:
        np.testing.assert_array_equal(pairs[key], reference[1][key])
    # A finished run reruns nothing.
    calls = oracle.calls
    reconstruct(image_dir, tmp_path / "run", matcher=oracle)
    assert oracle.calls == calls


def test_corrupt_match_file_is_set_aside_and_recomputed(scene_dir, tmp_path):
    image_dir, _, oracle = scene_dir
    out = tmp_path / "out"
    out.mkdir()
    (out / "matches.h5").write_bytes(b"not hdf5 at all")
    summary = reconstruct(image_dir, out, matcher=oracle)
    assert summary.registered_images == 6
    assert (out / "matches.h5.corrupt").read_bytes() == b"not hdf5 at all"


def test_sharded_matching_gives_the_same_database(scene_dir, tmp_path):
    image_dir, _, oracle = scene_dir
    reconstruct(image_dir, tmp_path / "whole", matcher=oracle)
    names = sorted(p.name for p in image_dir.iterdir())
    pairs = exhaustive_pairs(names)
    sizes = {n: (240, 320) for n in names}
    shards = [match_pairs(shard_of(pairs, r, 3), tmp_path / "sharded" / f"matches.rank{r}.h5", oracle, sizes=sizes)
              for r in range(3)]
    merge_match_files(shards, tmp_path / "sharded" / "matches.h5")
    reconstruct(image_dir, tmp_path / "sharded", matcher=oracle)
    whole = database_contents(tmp_path / "whole" / "database.db")
    sharded = database_contents(tmp_path / "sharded" / "database.db")
    for name in whole[0]:
        np.testing.assert_array_equal(whole[0][name], sharded[0][name])
    assert whole[1].keys() == sharded[1].keys()


def test_changed_merge_setting_reruns_only_what_depends_on_it(scene_dir, tmp_path):
    image_dir, _, oracle = scene_dir
    first = reconstruct(image_dir, tmp_path / "out", matcher=oracle)
    calls = oracle.calls
    coarser = dataclasses.replace(ReconstructConfig(), merge=MergeConfig(cell_size=4, radius=4))
    second = reconstruct(image_dir, tmp_path / "out", coarser, matcher=oracle)
    assert oracle.calls == calls  # matches reused
    assert second.seconds["merging"] > 0 and second.seconds["matching"] == 0
    assert second.total.mean_track_length != first.total.mean_track_length


def test_fewer_than_two_images_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "only.png"), np.zeros((64, 64, 3), np.uint8))
    (tmp_path / "images" / "broken.jpg").write_bytes(b"\xff\xd8 truncated")
    with pytest.raises(ReconstructionError, match="1 usable image"):
        reconstruct(tmp_path / "images", tmp_path / "out")
    assert main(["reconstruct", str(tmp_path / "images"), "-o", str(tmp_path / "out")]) == 1
    assert "at least 2" in capsys.readouterr().err


def test_images_that_do_not_overlap_end_with_a_message(tmp_path, capsys):
    from tests.conftest import textured_image
    (tmp_path / "images").mkdir()
    for seed in range(3):
        cv2.imwrite(str(tmp_path / "images" / f"{seed}.png"), textured_image(96, 128, seed=seed))

    def random_matcher(pairs):
        rng = np.random.default_rng(0)
        return [PairMatches(a, b, rng.uniform(0, 96, (300, 2)).astype(np.float32),
                            rng.uniform(0, 96, (300, 2)).astype(np.float32), np.ones(300, np.float32))
                for a, b in pairs]
    with pytest.raises(ReconstructionError, match="geometric verification|no model"):
        reconstruct(tmp_path / "images", tmp_path / "out", matcher=random_matcher)


def test_missing_image_folder_exits_with_an_error(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nope"), "-o", str(tmp_path / "out")]) == 2
    assert "image folder not found" in capsys.readouterr().err


def test_sift_baseline_runs_through_the_same_stages(scene_dir, tmp_path):
    image_dir, truth, _ = scene_dir
    shutil.copytree(image_dir, tmp_path / "images")
    summary = reconstruct(tmp_path / "images", tmp_path / "sift", ReconstructConfig(matcher="sift"), ground_truth=truth)
    assert summary.matcher == "sift"
    assert summary.registered_images >= 2
    assert summary.seconds["database"] > 0


@pytest.mark.parametrize("mapper", ["global", "hierarchical"])
def test_global_and_hierarchical_mappers_register_the_oracle_scene(scene_dir, tmp_path, mapper):
    image_dir, truth, oracle = scene_dir
    config = dataclasses.replace(ReconstructConfig(), mapping=MappingConfig(mapper=mapper))
    summary = reconstruct(image_dir, tmp_path / "out", config, ground_truth=truth, matcher=oracle)
    assert summary.registered_images == 6
    assert summary.ground_truth["median_rotation_error_deg"] < 0.2


def test_retrieval_pairing_with_the_pmatch_encoder(scene_dir, tmp_path):
    from pmatch_sfm.sfm.reconstruct import PairingConfig
    image_dir, _, oracle = scene_dir
    config = dataclasses.replace(ReconstructConfig(), pairing=PairingConfig(method="retrieval", top_k=2))
    summary = reconstruct(image_dir, tmp_path / "out", config, matcher=oracle)
    pairs = (tmp_path / "out" / "pairs.txt").read_text().splitlines()
    assert 6 <= len(pairs) <= 12 and summary.pairs == len(pairs)
    assert (tmp_path / "out" / "global_descriptors.h5").is_file()
    assert summary.registered_images >= 4


def test_matches_of_earlier_settings_are_reused_when_the_settings_come_back(scene_dir, tmp_path):
    from pmatch_sfm.matching.dense import KEPT_SETTINGS, DenseMatchingConfig
    image_dir, _, oracle = scene_dir
    out = tmp_path / "out"
    reconstruct(image_dir, out, matcher=oracle)
    calls = oracle.calls
    changed = dataclasses.replace(ReconstructConfig(), matching=DenseMatchingConfig(num_matches=1000))
    reconstruct(image_dir, out, changed, matcher=oracle)
    assert oracle.calls - calls == 15  # every pair again, for the new settings
    calls = oracle.calls
    reconstruct(image_dir, out, matcher=oracle)  # back to the defaults: nothing is matched
    assert oracle.calls == calls
    assert not list(out.glob("*.old*"))
    names = sorted(p.name for p in image_dir.iterdir())
    for fingerprint in "abcd":
        match_pairs(exhaustive_pairs(names)[:1], out / "matches.h5", oracle, sizes={n: (240, 320) for n in names},
                    fingerprint=fingerprint)
    assert len(list(out.glob("matches*.h5"))) == KEPT_SETTINGS + 1  # the disk use is bounded


def test_output_folder_inside_the_image_folder_is_not_read_as_images(scene_dir, tmp_path):
    image_dir, _, oracle = scene_dir
    reconstruct(image_dir, image_dir / "run", matcher=oracle)  # writes pictures/*.jpg inside
    summary = reconstruct(image_dir, image_dir / "run", matcher=oracle)
    assert summary.images == 6


def test_screening_drops_a_pair_without_geometry_before_it_is_matched(scene_dir, tmp_path):
    from pmatch_sfm.matching.screening import ScreeningConfig

    image_dir, truth, oracle = scene_dir
    names = sorted(p.name for p in image_dir.iterdir())
    unrelated = (names[0], names[5])
    matched = []

    def matcher(pairs):
        matched.extend(pairs)
        out = oracle(pairs)
        rng = np.random.default_rng(0)
        return [PairMatches(m.name0, m.name1, rng.uniform(0, [320, 240], m.keypoints0.shape).astype(np.float32),
                            rng.uniform(0, [320, 240], m.keypoints1.shape).astype(np.float32), m.scores)
                if (m.name0, m.name1) == unrelated else m for m in out]
    config = dataclasses.replace(ReconstructConfig(), pairing=dataclasses.replace(
        ReconstructConfig().pairing, screening=ScreeningConfig()))
    summary = reconstruct(image_dir, tmp_path / "run", config, ground_truth=truth, matcher=matcher)
    assert summary.screening == {"candidate_pairs": 15, "dropped": {"too few epipolar inliers": 1}}
    assert summary.pairs == 14 and summary.registered_images == 6
    assert matched.count(unrelated) == 1  # screened once, never matched in full
    verdicts = json.loads((tmp_path / "run" / "screening.json").read_text())["pairs"]
    assert [v[4] for v in verdicts].count(False) == 1
    assert "\t".join(unrelated) not in (tmp_path / "run" / "screened_pairs.txt").read_text()
    _, pairs, _ = database_contents(tmp_path / "run" / "database.db")
    assert tuple(sorted(unrelated)) not in pairs
    matched.clear()
    reconstruct(image_dir, tmp_path / "run", config, ground_truth=truth, matcher=matcher)
    assert matched == []  # screening and matching done earlier


class TwoScenes:
    """The oracle matches within each of two scenes, and ``num`` random matches across them.

    PMatch, asked for 5,000 matches, gave pairs of two scenes 3 to 218 matches of low certainty;
    random points in two views still put a few dozen near some epipolar line.
    """

    def __init__(self, first: Oracle, second: Oracle, num: int = 200):
        self.first, self.second, self.num = first, second, num

    def __call__(self, pairs):
        out = []
        for a, b in pairs:
            for oracle in (self.first, self.second):
                if a in oracle.views and b in oracle.views:
                    out += oracle([(a, b)])
                    break
            else:
                rng = np.random.default_rng(len(out))
                k0, k1 = (rng.random((self.num, 2)) * [320, 240] for _ in range(2))
                out.append(PairMatches(a, b, k0.astype(np.float32), k1.astype(np.float32),
                                       np.ones(self.num, np.float32)))
        return out


def test_two_scenes_in_one_folder_give_two_models_and_the_summary_counts_both(scene_views, tmp_path, capsys,
                                                                             monkeypatch):
    from pmatch_sfm.sfm.reconstruct import stages as reconstruct_stages
    from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
    from pmatch_sfm.synthetic.rendering import sample_scene

    other = render_views(sample_scene([textured_image(256, 256, seed=s) for s in range(10, 14)],
                                      np.random.default_rng(8), "planes"),
                         orbit_cameras(3, (240, 320), arc_deg=40, elevation_wobble_deg=8))
    images = tmp_path / "images"
    for prefix, views in (("a", scene_views[:3]), ("b", other)):
        folder, _ = write_scene(views, tmp_path / prefix, prefix=prefix)
        shutil.copytree(folder, images, dirs_exist_ok=True)
    names = sorted(p.name for p in images.iterdir())
    matcher = TwoScenes(Oracle(dict(zip(names[:3], scene_views[:3], strict=True))),
                        Oracle(dict(zip(names[3:], other, strict=True))))
    monkeypatch.setattr(reconstruct_stages, "LazyPMatch", lambda model, root, config: matcher)
    assert main(["reconstruct", str(images), "-o", str(tmp_path / "run"), "--mapping-budget", "off"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["verified_pairs"] == 6  # the 9 pairs across the scenes are not verified
    assert [m["registered_images"] for m in summary["models"]] == [3, 3]
    assert summary["registered_images"] == 6 and summary["unregistered"] == []
    assert summary["points"] == sum(m["points"] for m in summary["models"])
    assert "6/6 images registered in 2 models (3 + 3; the largest is sparse/0)" in capsys.readouterr().out


def test_settings_out_of_range_are_refused_by_the_config():
    for bad in ({"max_image_pixels": -5}, {"ransac_max_error": float("inf")}, {"min_inliers": 7},
                {"min_inlier_share": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ReconstructConfig(**bad)
    assert ReconstructConfig(matcher="sift").verification_min_inliers() == 15
    assert ReconstructConfig().verification_min_inliers() == 100
    from pmatch_sfm.matching.dense import DenseMatchingConfig
    from pmatch_sfm.sfm.reconstruct import MAX_SHARE_INLIERS
    huge = ReconstructConfig(matching=DenseMatchingConfig(num_matches=10**7))
    assert huge.verification_min_inliers() == MAX_SHARE_INLIERS
