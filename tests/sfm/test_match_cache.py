"""The match cache of a run folder: replaced images and damaged files are noticed and redone."""

import shutil

import h5py
import numpy as np
import pytest

from pmatch_sfm.matching.dense import read_matches
from pmatch_sfm.matching.h5 import pair_key, stored_pairs
from pmatch_sfm.matching.types import MAX_AFFINE_CONDITION
from pmatch_sfm.sfm.pairs import exhaustive_pairs, write_pairs
from pmatch_sfm.sfm.reconstruct import PairingConfig, ReconstructConfig, reconstruct
from pmatch_sfm.synthetic.colmap_scenes import write_scene
from tests.sfm.conftest import Oracle


class Recording:
    """A pair matcher that records the pairs it is asked for."""

    def __init__(self, matcher):
        self.matcher, self.pairs = matcher, []

    def __call__(self, pairs):
        self.pairs += [tuple(p) for p in pairs]
        return self.matcher(pairs)


@pytest.fixture(scope="module")
def finished(tmp_path_factory, scene_views):
    """A finished run of the rendered scene: ``(scene folder, run folder, views by name)``."""
    root = tmp_path_factory.mktemp("finished")
    image_dir, _ = write_scene(scene_views, root / "scene")
    views = dict(zip(sorted(p.name for p in image_dir.iterdir()), scene_views, strict=True))
    reconstruct(image_dir, root / "out", matcher=Oracle(views))
    return root / "scene", root / "out", views


@pytest.fixture
def run_copy(finished, tmp_path):
    """``(image_dir, run folder, oracle)``: a copy of the finished run and its images to change."""
    scene, out, views = finished
    shutil.copytree(scene, tmp_path / "scene")
    shutil.copytree(out, tmp_path / "out")
    return tmp_path / "scene" / "images", tmp_path / "out", Oracle(views)


def test_a_replaced_image_rematches_exactly_its_pairs(run_copy):
    image_dir, out, oracle = run_copy
    # Another photo under the same name, of the same size.
    shutil.copyfile(image_dir / "view_01.jpg", image_dir / "view_00.jpg")
    recording = Recording(oracle)
    summary = reconstruct(image_dir, out, matcher=recording)
    names = sorted(p.name for p in image_dir.iterdir())
    assert sorted(recording.pairs) == [p for p in exhaustive_pairs(names) if "view_00.jpg" in p]
    assert summary.seconds["merging"] > 0 and summary.seconds["mapping"] > 0  # not "done earlier"


def _corrupt_data(path):
    """Zero the keypoints of one pair in place, as a bad disk block would."""
    with h5py.File(path, "r") as f:
        key = sorted(f)[0]
        offset, size = f[key]["keypoints0"].id.get_offset(), f[key]["keypoints0"].id.get_storage_size()
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(bytes(size))
    return {key}


def _corrupt_header(path):
    """Random bytes over one pair's object header: the group cannot be read at all."""
    with h5py.File(path, "r") as f:
        key = sorted(f)[3]
        offset = h5py.h5o.get_info(f[key]["scores"].id).addr
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8).tobytes())
    return {key}


def _truncate(path):
    """Cut the file in half, as a copy that stopped would: HDF5 opens nothing of it."""
    with h5py.File(path, "r") as f:
        keys = set(f)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    return keys


@pytest.mark.parametrize("damage", [_corrupt_data, _corrupt_header, _truncate])
def test_a_damaged_match_file_is_noticed_on_rerun_and_only_the_lost_pairs_are_matched_again(run_copy, damage):
    image_dir, out, oracle = run_copy
    names = sorted(p.name for p in image_dir.iterdir())
    pairs = exhaustive_pairs(names)
    reference = read_matches(out / "matches.h5", pairs)
    damaged = damage(out / "matches.h5")
    recording = Recording(oracle)
    summary = reconstruct(image_dir, out, matcher=recording)
    assert summary.registered_images == 6
    assert {pair_key(*p) for p in recording.pairs} == damaged  # what could still be read is kept
    valid, invalid = stored_pairs(out / "matches.h5")
    assert valid == {pair_key(*p) for p in pairs} and not invalid
    for got, want in zip(read_matches(out / "matches.h5", pairs), reference, strict=True):
        np.testing.assert_array_equal(got.keypoints0, want.keypoints0)
    if damage is not _corrupt_data:  # a file whose structure is damaged is set aside, under a name saying so
        assert (out / "matches.h5.corrupt").is_file()


def test_pairs_listed_the_other_way_round_reuse_the_stored_matches(run_copy, tmp_path):
    image_dir, out, oracle = run_copy
    names = sorted(p.name for p in image_dir.iterdir())
    stored = exhaustive_pairs(names)
    flipped = [(b, a) for a, b in stored]
    write_pairs(tmp_path / "flipped.txt", flipped)
    recording = Recording(oracle)
    config = ReconstructConfig(pairing=PairingConfig(pairs_file=str(tmp_path / "flipped.txt")))
    summary = reconstruct(image_dir, out, config, matcher=recording)
    assert recording.pairs == [] and summary.registered_images == 6
    for got, want in zip(read_matches(out / "matches.h5", flipped), read_matches(out / "matches.h5", stored),
                         strict=True):
        assert (got.name0, got.name1) == (want.name1, want.name0)
        np.testing.assert_array_equal(got.keypoints0, want.keypoints1)
        np.testing.assert_array_equal(got.keypoints1, want.keypoints0)
        singular_values = np.linalg.svd(want.affine, compute_uv=False)
        invertible = singular_values[:, 0] <= MAX_AFFINE_CONDITION * singular_values[:, 1]
        np.testing.assert_allclose(got.affine[invertible] @ want.affine[invertible],
                                   np.broadcast_to(np.eye(2), want.affine[invertible].shape), atol=1e-4)
