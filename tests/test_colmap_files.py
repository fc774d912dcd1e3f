"""Damaged COLMAP model files are one clear error before pycolmap reads them."""

import shutil
import struct

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import pycolmap
import pytest

from pmatch_sfm.colmap_files import CAMERA_PARAMETER_COUNTS, DamagedModelError, check_model_files
from pmatch_sfm.sfm.mapping import read_model
from tests.conftest import write_rig_model

BINARY_FILES = ("rigs.bin", "cameras.bin", "frames.bin", "images.bin", "points3D.bin")
TEXT_FILES = ("rigs.txt", "cameras.txt", "frames.txt", "images.txt", "points3D.txt")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """``(binary, text)``: the same small model in both formats."""
    root = tmp_path_factory.mktemp("models")
    return write_rig_model(root / "binary"), write_rig_model(root / "text", text=True)


def damaged_copy(model, tmp_path, name, damage):
    folder = tmp_path / "damaged"
    shutil.copytree(model, folder)
    path = folder / name
    path.write_bytes(damage(path.read_bytes()))
    return folder, path


BINARY_DAMAGE = {
    "cut in half": lambda data: data[:len(data) // 2],
    "cut 3 bytes short": lambda data: data[:-3],
    "empty": lambda data: b"",
    "header of 10^12 records": lambda data: struct.pack("<Q", 10**12) + data[8:],
    "2 bytes too many": lambda data: data + b"\0\0",
}
TEXT_DAMAGE = {
    "cut in half": lambda data: data[:len(data) // 2],
    "cut 3 bytes short": lambda data: data[:-3],
    "last line dropped": lambda data: data[:data.rstrip(b"\n").rfind(b"\n") + 1],
}


def test_whole_models_pass_in_both_formats_and_without_rigs(models, tmp_path):
    for model in models:  # the text model's last image has an empty line of 2-D points
        check_model_files(model)
        assert (read_model(model).num_images(), read_model(model).num_points3D()) == (4, 30)
    legacy = tmp_path / "legacy"
    shutil.copytree(models[0], legacy, ignore=shutil.ignore_patterns("rigs.bin", "frames.bin"))
    check_model_files(legacy)


DAMAGED_FILES = ([(0, name, damage) for name in BINARY_FILES for damage in BINARY_DAMAGE]
                 + [(1, name, damage) for name in TEXT_FILES for damage in TEXT_DAMAGE])
"""(model: 0 binary, 1 text; file; damage) of every damaged-file case."""


@pytest.mark.parametrize(("model", "name", "damage"), DAMAGED_FILES)
def test_a_damaged_file_is_named(models, tmp_path, model, name, damage):
    cases = BINARY_DAMAGE if model == 0 else TEXT_DAMAGE
    folder, path = damaged_copy(models[model], tmp_path, name, cases[damage])
    with pytest.raises(DamagedModelError, match=f"{path} is truncated or damaged"):
        read_model(folder)


def test_an_unknown_camera_model_is_damage(models, tmp_path):
    folder, _ = damaged_copy(models[0], tmp_path, "cameras.bin",
                             lambda data: data[:12] + struct.pack("<i", 99) + data[16:])
    with pytest.raises(DamagedModelError, match="unknown camera model id 99"):
        check_model_files(folder)


def test_a_folder_without_a_model_is_not_found(models, tmp_path):
    shutil.copytree(models[0], tmp_path / "partial", ignore=shutil.ignore_patterns("points3D.bin"))
    with pytest.raises(FileNotFoundError, match="not a COLMAP model"):
        check_model_files(tmp_path / "partial")


def test_the_parameter_counts_are_pycolmaps():
    models = [m for m in pycolmap.CameraModelId.__members__.values() if m.value >= 0]
    counts = {m.value: len(pycolmap.Camera.create_from_model_id(1, m, 100.0, 10, 10).params) for m in models}
    assert counts == CAMERA_PARAMETER_COUNTS
